"""The wall clock a session runs on by default (hardware): the ``Clock`` (runtime/contracts/clock.py) over
time.monotonic, Event.wait, daemon threads and runtime/motion/rt_loop.py's RealTimeLoop."""

from __future__ import annotations

import threading
import time
from typing import Any, Callable

from runtime.motion.rt_loop import RealTimeLoop


class MonotonicClock:
    """Wall time: time.monotonic (what drivers stamp JointState.t with on hardware)."""

    def now(self) -> float:
        return time.monotonic()

    def wait(self, event: threading.Event, timeout: float) -> bool:
        return event.wait(timeout)

    def start_thread(self, target: Callable[[], None], name: str) -> threading.Thread:
        th = threading.Thread(target=target, name=name, daemon=True)
        th.start()
        return th

    def join(self, thread: threading.Thread, timeout: float | None = None) -> None:
        thread.join(timeout)

    def make_loop(self, rate_hz: float, tick: Callable[[int, float], bool | None], **kw: Any) -> Any:
        return RealTimeLoop(rate_hz, tick, **kw)


MONOTONIC = MonotonicClock()
