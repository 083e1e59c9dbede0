"""A fixed-rate loop on the monotonic clock with deadline accounting and an overrun watchdog (part of layer 7).

Tick k is due at ``t_k = t_0 + k * period``. The loop sleeps until ``t_k - spin_s`` (``time.sleep``; the OS wakes
it late by up to a scheduler quantum) and spins on ``time.perf_counter()`` the last ``spin_s``. It never tries to
catch up with a burst: if tick k ends after ``t_{k+1}``, the ticks whose deadlines already passed are counted as
missed and skipped, and the next tick is the first deadline still ahead (a late command is worse than none).

Accounting per tick: the start error ``start_k - t_k`` (period error, p50 / p99), whether the tick's work ended after
the next deadline (an overrun), and the number of consecutive overruns. Each overrun is also classified by where its
time went: ``lost = (end_k - t_k) - cpu_k``, with cpu_k the thread's CPU time in the callback
(CLOCK_THREAD_CPUTIME_ID). lost > period / 2 means the thread was due but not running for most of a period:
preempted by another task, or (under SCHED_FIFO on a VM) its virtual CPU was descheduled by the host. The rest are
overruns of the loop's own work. Both count as missed; ``LoopStats.missed_own_fraction`` is the share the loop's
code is answerable for. ``cfg.watchdog.max_consecutive_overruns``
overruns in a row call ``on_overruns`` once per streak and record a ``loop_overrun`` verdict (BRAKE in the reaction
table, runtime/motion/reactions.py: the session's ``on_overruns`` carries it out on the controller).

The tick callback gets ``(k, t_k)`` and returns False to stop the loop.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from runtime.contracts import SafetyLog
from runtime.motion.reactions import Verdict

TickFn = Callable[[int, float], bool | None]


@dataclass
class LoopStats:
    period_s: float
    ticks: int = 0
    missed: int = 0  # deadlines skipped because an earlier tick ran long
    overruns: int = 0  # ticks whose work ended after the next deadline
    max_consecutive_overruns: int = 0
    start_errors_s: list[float] = field(default_factory=list)
    work_s: list[float] = field(default_factory=list)
    elapsed_s: float = 0.0
    preempted_overruns: int = 0  # overruns during which the thread was off the CPU for > period / 2
    preempted_missed: int = 0  # deadlines skipped after those

    @property
    def achieved_hz(self) -> float:
        return self.ticks / self.elapsed_s if self.elapsed_s > 0 else 0.0

    @property
    def missed_fraction(self) -> float:
        due = self.ticks + self.missed
        return (self.missed + self.overruns) / due if due else 0.0

    @property
    def missed_own_fraction(self) -> float:
        """Missed deadlines the loop's own work caused (preemption and host stalls left out)."""
        due = self.ticks + self.missed
        own = (self.missed - self.preempted_missed) + (self.overruns - self.preempted_overruns)
        return own / due if due else 0.0

    def percentiles_us(self, values: list[float]) -> tuple[float, float]:
        if not values:
            return float("nan"), float("nan")
        a = np.asarray(values) * 1e6
        return float(np.percentile(a, 50)), float(np.percentile(a, 99))

    def summary(self) -> str:
        p50, p99 = self.percentiles_us(self.start_errors_s)
        w50, w99 = self.percentiles_us(self.work_s)
        return (
            f"{self.ticks} ticks at {self.achieved_hz:.1f} Hz (target {1.0 / self.period_s:.0f} Hz), "
            f"missed {self.missed}, overruns {self.overruns} ({100.0 * self.missed_fraction:.2f} %; "
            f"{100.0 * self.missed_own_fraction:.2f} % with the thread on the CPU), "
            f"start error p50 {p50:.0f} us p99 {p99:.0f} us, work p50 {w50:.0f} us p99 {w99:.0f} us"
        )


class RealTimeLoop:
    def __init__(
        self,
        rate_hz: float,
        tick: TickFn,
        *,
        max_consecutive_overruns: int = 10,
        on_overruns: Callable[[str], None] | None = None,
        log: SafetyLog | None = None,
        spin_s: float = 0.0003,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        if not rate_hz > 0:
            raise ValueError(f"loop rate must be positive, got {rate_hz}")
        self.period = 1.0 / float(rate_hz)
        self._tick = tick
        self.max_consecutive_overruns = int(max_consecutive_overruns)
        self._on_overruns = on_overruns
        self.log = log if log is not None else SafetyLog()
        self.spin_s = float(spin_s)
        self._clock = clock  # perf_counter: monotonic, highest resolution
        self._stop = False
        self.stats = LoopStats(self.period)

    def stop(self) -> None:
        self._stop = True

    def _wait_until(self, deadline: float) -> None:
        clock = self._clock
        remaining = deadline - clock() - self.spin_s
        if remaining > 0:
            time.sleep(remaining)
        while clock() < deadline:
            pass

    def run(self, duration_s: float | None = None, max_ticks: int | None = None) -> LoopStats:
        """Run until the callback returns False, ``stop()``, ``duration_s`` or ``max_ticks``."""
        st = self.stats = LoopStats(self.period)
        clock = self._clock
        thread_time = time.thread_time
        period = self.period
        t0 = clock() + period
        k = 0
        consecutive = 0
        fired = False
        self._stop = False
        while not self._stop:
            t_k = t0 + k * period
            if duration_s is not None and t_k - t0 >= duration_s:
                break
            if max_ticks is not None and st.ticks >= max_ticks:
                break
            self._wait_until(t_k)
            start = clock()
            cpu0 = thread_time()
            st.start_errors_s.append(start - t_k)
            keep_going = self._tick(k, t_k)
            end = clock()
            cpu = thread_time() - cpu0
            st.work_s.append(end - start)
            st.ticks += 1
            st.elapsed_s = end - t0  # live: the status line reads the achieved rate while the loop runs
            next_due = t_k + period
            if end > next_due:
                st.overruns += 1
                consecutive += 1
                st.max_consecutive_overruns = max(st.max_consecutive_overruns, consecutive)
                if consecutive >= self.max_consecutive_overruns and not fired:
                    fired = True
                    reason = f"{consecutive} control ticks in a row overran the {period * 1e3:.2f} ms period"
                    self.log.add(Verdict("loop_overrun", reason).event(end))
                    if self._on_overruns is not None:
                        self._on_overruns(reason)
                # skip the deadlines already passed
                skip = int((end - next_due) // period)
                st.missed += skip
                if (end - t_k) - cpu > 0.5 * period:
                    st.preempted_overruns += 1
                    st.preempted_missed += skip
                k += 1 + skip
            else:
                consecutive = 0
                fired = False
                k += 1
            if keep_going is False:
                break
        st.elapsed_s = clock() - t0 if st.ticks else 0.0
        return st
