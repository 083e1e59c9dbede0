"""The baseline of the driver benchmarks: the same absolute-deadline loop with no driver in it.

`baseline_loop(period, n)` waits for t0 + k * period (sleep, then spin for the last 1.5 ms) n times and returns the
achieved intervals: what the OS scheduler alone gives at that period, so a driver's period and jitter can be read
as a ratio to it in the same run.
"""

from __future__ import annotations

import time

import numpy as np

SPIN_S = 0.0015  # the last stretch before a deadline is spun, not slept (sleep overshoots by up to ~1 ms)


def wait_until(due: float) -> None:
    """Return at perf_counter() >= due."""
    while (left := due - time.perf_counter()) > 0:
        time.sleep(left if left > SPIN_S else 0)


def baseline_loop(period: float, n: int) -> np.ndarray:
    """Intervals (s) of n deadline waits at `period`, nothing else in the loop."""
    t0 = time.perf_counter()
    stamps = []
    for k in range(n):
        wait_until(t0 + k * period)
        stamps.append(time.perf_counter())
    return np.diff(stamps)
