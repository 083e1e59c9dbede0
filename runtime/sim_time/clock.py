"""SimClock: simulated time shared by cooperating threads, one of them running at a time (a baton).

The threads of a simulated-time session (the control loop's and the policy worker's) are *members* of the clock.
Exactly one member holds the baton and runs; the others wait in `sleep_until(t)` (or `wait`, or `join`). When the
running member waits, the clock hands the baton to the waiting member with the earliest wake-up time (ties: the
member that joined first, so the control loop before the policy worker) and jumps the time to it. Time therefore
never advances while a member computes: a model that takes 80 ms of wall time to infer takes 0 s of simulated time,
and the session adds the latency it wants explicitly (runtime/sim_time/latency.py). With one runner at a time and a
fixed hand-over order the interleaving of the threads is a function of simulated time alone, so a run is
deterministic (the same command stream twice), however loaded the machine is.

A thread that is not a member (zenoh's, a PolicyServer's) may read `now()` and run freely; it must not wait on the
clock. A member that blocks on something else (a zenoh query, a lock held by a waiting member) keeps the baton:
time stands still until it returns, which is exactly what "simulated time" means for a round trip.

Hardware semantics kept: `wait(event, timeout)` returns early when `event` is set by another member (the policy
worker's stop); `join(thread)` waits in simulated time for a member thread to end.
"""

from __future__ import annotations

import itertools
import threading
from dataclasses import dataclass, field
from typing import Any, Callable

from runtime.sim_time.loop import LockstepLoop

INF = float("inf")


@dataclass(eq=False)
class _Member:
    name: str
    order: int
    wake: float = 0.0  # when waiting: the simulated time to resume at
    event: threading.Event | None = None  # when waiting: resume early once this is set
    until: Callable[[], bool] | None = None  # when waiting without a time: resume once this holds
    waiting: bool = True
    done: bool = False
    baton: threading.Event = field(default_factory=threading.Event)


class SimClock:
    """Simulated seconds from `t0`; see the module docstring. `hooks`: called at each lock-step tick (the loop)."""

    def __init__(self, t0: float = 0.0) -> None:
        self._t = float(t0)
        self._lock = threading.Lock()
        self._members: dict[int, _Member] = {}  # thread ident -> member
        self._pending: list[_Member] = []  # started threads that have not run yet (no ident before they start)
        self._order = itertools.count()
        self._running: _Member | None = None
        self._threads: dict[threading.Thread, _Member] = {}
        self.tick_hooks: list[Callable[[float], None]] = []

    # ------------------------------------------------------------------------------------------------ time
    def now(self) -> float:
        return self._t

    __call__ = now

    # ------------------------------------------------------------------------------------------------ membership
    def _me(self) -> _Member:
        m = self._members.get(threading.get_ident())
        if m is None or m is not self._running:
            raise RuntimeError(f"{threading.current_thread().name} waits on the SimClock without being its running "
                               "member (enter `with clock.member():` or start it with clock.start_thread)")
        return m

    def member(self, name: str = "main") -> "_Membership":
        """`with clock.member():` the calling thread joins, runs when it holds the baton, and leaves at the end."""
        return _Membership(self, name)

    def _join_current(self, name: str) -> _Member:
        m = _Member(name, next(self._order), wake=self._t)
        with self._lock:
            self._members[threading.get_ident()] = m
            self._dispatch()
        m.baton.wait()
        return m

    def _leave_current(self) -> None:
        with self._lock:
            m = self._members.pop(threading.get_ident(), None)
            if m is not None:
                m.done = True
                if self._running is m:
                    self._running = None
                self._dispatch()

    # ------------------------------------------------------------------------------------------------ waiting
    def _block(self, m: _Member) -> None:
        """The running member m gives up the baton (its wake condition is set) and waits to get it back."""
        with self._lock:
            m.waiting = True
            m.baton.clear()
            self._running = None
            self._dispatch()
        m.baton.wait()

    def sleep_until(self, t: float) -> None:
        m = self._me()
        m.wake, m.event, m.until = max(float(t), self._t), None, None
        self._block(m)

    def sleep(self, seconds: float) -> None:
        self.sleep_until(self._t + max(0.0, float(seconds)))

    def wait(self, event: threading.Event, timeout: float) -> bool:
        """Up to `timeout` simulated seconds, or until another member sets `event`."""
        if event.is_set():
            return True
        m = self._me()
        m.wake, m.event, m.until = self._t + max(0.0, float(timeout)), event, None
        self._block(m)
        return event.is_set()

    def start_thread(self, target: Callable[[], None], name: str) -> threading.Thread:
        """A member thread: it first runs when the caller next waits (at the current time, after earlier members)."""
        m = _Member(name, next(self._order), wake=self._t)
        with self._lock:
            self._pending.append(m)

        def run() -> None:
            with self._lock:
                self._pending.remove(m)
                self._members[threading.get_ident()] = m
                self._dispatch()
            m.baton.wait()
            try:
                target()
            finally:
                self._leave_current()

        th = threading.Thread(target=run, name=name, daemon=True)
        self._threads[th] = m
        th.start()
        return th

    def join(self, thread: threading.Thread, timeout: float | None = None) -> None:
        """Wait (simulated time runs on for the others) until a member thread has ended. `timeout` is wall seconds:
        a thread stuck outside the clock beyond it is left behind, as threading's join does."""
        other = self._threads.get(thread)
        if other is None:
            raise RuntimeError(f"{thread.name} was not started by this SimClock (start it with clock.start_thread)")
        if other.done:
            thread.join(timeout)
            return
        m = self._me()
        m.wake, m.event, m.until = INF, None, lambda: other.done
        with self._lock:
            m.waiting = True
            m.baton.clear()
            self._running = None
            self._dispatch()
        if not m.baton.wait(timeout):
            with self._lock:  # take the baton back: the thread did not end in time
                m.waiting = False
                self._running = m
                m.baton.set()
        thread.join(timeout)

    # ------------------------------------------------------------------------------------------------ hand-over
    def _dispatch(self) -> None:
        """Under the lock: if nobody runs and no started thread is still arriving, hand the baton to the next."""
        if self._running is not None or self._pending:
            return
        waiting = [m for m in self._members.values() if m.waiting]
        if not waiting:
            return
        ready = [m for m in waiting if (m.until is not None and m.until()) or (m.event is not None and m.event.is_set())]
        if ready:
            nxt = min(ready, key=lambda m: m.order)
        else:
            timed = [m for m in waiting if m.wake < INF]
            if not timed:
                return  # everybody waits on a condition nobody can make true (or the last member left)
            nxt = min(timed, key=lambda m: (m.wake, m.order))
            self._t = max(self._t, nxt.wake)
        nxt.waiting = False
        self._running = nxt
        nxt.baton.set()

    # ------------------------------------------------------------------------------------------------ the loop
    def make_loop(self, rate_hz: float, tick: Callable[[int, float], bool | None], **kw: Any):
        return LockstepLoop(self, rate_hz, tick, hooks=self.tick_hooks, **kw)


class _Membership:
    def __init__(self, clock: SimClock, name: str) -> None:
        self.clock, self.name = clock, name

    def __enter__(self) -> SimClock:
        self.clock._join_current(self.name)
        return self.clock

    def __exit__(self, *exc: object) -> None:
        self.clock._leave_current()

