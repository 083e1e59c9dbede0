"""The clock a session runs on: the monotonic wall clock (hardware, the default) or simulated time.

    clock.now() -> float                      seconds on this clock (JointState.t, CameraFrame.t, t_obs, ...)
    clock.wait(event, timeout) -> bool        block up to `timeout` seconds of this clock, or until `event` is set
    clock.start_thread(target, name)          a helper thread that runs on this clock (the policy worker's)
    clock.join(thread, timeout)               wait for such a thread to end
    clock.make_loop(rate_hz, tick, **kw)      the fixed-rate control loop that runs on this clock

runtime/monotonic_clock.py's MonotonicClock (the default) is exactly what the runtime did before clocks were
injectable: time.monotonic, Event.wait, daemon threads and runtime/motion/rt_loop.py's RealTimeLoop.
runtime/sim_time/clock.py's SimClock is the simulated one: time advances only when every thread on it waits, so the
simulator steps in lock-step with the control ticks and a run is deterministic.
"""

from __future__ import annotations

import threading
from typing import Any, Callable, Protocol, runtime_checkable


@runtime_checkable
class Clock(Protocol):
    def now(self) -> float: ...

    def wait(self, event: threading.Event, timeout: float) -> bool: ...

    def start_thread(self, target: Callable[[], None], name: str) -> threading.Thread: ...

    def join(self, thread: threading.Thread, timeout: float | None = None) -> None: ...

    def make_loop(self, rate_hz: float, tick: Callable[[int, float], bool | None], **kw: Any) -> Any: ...
