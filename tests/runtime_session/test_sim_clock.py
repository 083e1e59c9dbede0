"""SimClock: one member runs at a time, time jumps to the earliest wake-up, ties go to the member that joined
first, time stands still while a member computes, an event set by one member wakes another early, join waits in
simulated time. And the monotonic clock keeps the runtime's real-time behaviour."""

from __future__ import annotations

import threading
import time

import pytest

from runtime.contracts.clock import Clock
from runtime.monotonic_clock import MONOTONIC, MonotonicClock
from runtime.motion.rt_loop import RealTimeLoop
from runtime.sim_time.clock import SimClock
from runtime.sim_time.loop import LockstepLoop


def test_members_interleave_by_simulated_time_and_join_order():
    clock = SimClock()
    log: list[tuple[str, float]] = []

    def worker(name: str, times: list[float]) -> None:
        for t in times:
            clock.sleep_until(t)
            log.append((name, clock.now()))

    with clock.member("main"):
        a = clock.start_thread(lambda: worker("a", [0.3, 0.5, 0.5]), "a")
        b = clock.start_thread(lambda: worker("b", [0.1, 0.5, 0.7]), "b")
        clock.sleep_until(0.5)
        log.append(("main", clock.now()))
        clock.join(a)
        clock.join(b)
        end = clock.now()
    assert log == [("b", 0.1), ("a", 0.3), ("main", 0.5), ("a", 0.5), ("a", 0.5), ("b", 0.5), ("b", 0.7)]
    assert end == 0.7


def test_time_stands_still_while_a_member_computes():
    clock = SimClock(t0=2.0)
    with clock.member():
        t0 = clock.now()
        time.sleep(0.05)  # wall time passes, simulated time does not
        assert clock.now() == t0
        clock.sleep(0.25)
        assert clock.now() == pytest.approx(2.25)


def test_wait_ends_early_when_another_member_sets_the_event_and_join_waits():
    clock = SimClock()
    stop = threading.Event()
    woke: list[tuple[bool, float]] = []

    def waiter() -> None:
        woke.append((clock.wait(stop, 10.0), clock.now()))

    with clock.member():
        th = clock.start_thread(waiter, "waiter")
        clock.sleep(1.0)
        stop.set()
        clock.join(th, timeout=5.0)
        assert not th.is_alive()
        assert clock.now() == 1.0
    assert woke == [(True, 1.0)]


def test_waiting_outside_membership_is_refused():
    with pytest.raises(RuntimeError, match="without being its running member"):
        SimClock().sleep(0.1)


def test_lockstep_loop_ticks_at_exact_simulated_times_with_hooks_first():
    clock = SimClock()
    seen: list[tuple[str, float]] = []
    clock.tick_hooks.append(lambda t: seen.append(("hook", t)))

    def tick(k: int, t_k: float) -> bool:
        seen.append(("tick", clock.now()))
        return k < 2

    with clock.member():
        loop = clock.make_loop(100.0, tick, max_consecutive_overruns=3, on_overruns=None, log=None)
        assert isinstance(loop, LockstepLoop)
        st = loop.run()
    assert seen == [("hook", 0.0), ("tick", 0.0), ("hook", 0.01), ("tick", 0.01), ("hook", 0.02), ("tick", 0.02)]
    assert st.ticks == 3 and st.missed == 0 and st.overruns == 0
    assert st.elapsed_s == pytest.approx(0.03)


def test_monotonic_clock_is_the_runtimes_old_behaviour():
    assert isinstance(MONOTONIC, Clock) and isinstance(MONOTONIC, MonotonicClock)
    assert abs(MONOTONIC.now() - time.monotonic()) < 0.01
    ev = threading.Event()
    t = time.monotonic()
    assert MONOTONIC.wait(ev, 0.02) is False and time.monotonic() - t >= 0.015
    assert isinstance(MONOTONIC.make_loop(200.0, lambda k, t: False), RealTimeLoop)
    th = MONOTONIC.start_thread(lambda: None, "x")
    MONOTONIC.join(th, 1.0)
    assert th.daemon and not th.is_alive()
