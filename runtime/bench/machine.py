"""The machine line every `cogact-bench` suite prints before and after it runs: CPUs, load average, threads.

Timings on a shared machine depend on what else runs; the load average (1, 5 and 15 minutes, os.getloadavg) before
and after a suite says how loaded the machine was while the figures were taken. Ratios against a baseline measured
in the same run are the figures to compare; absolute times only between runs at a similar load.
"""

from __future__ import annotations

import os
import platform


def load_average() -> tuple[float, float, float]:
    """(1, 5, 15)-minute load averages; NaN where the OS has none."""
    try:
        return os.getloadavg()
    except (AttributeError, OSError):
        return (float("nan"),) * 3


def machine_line(when: str) -> str:
    """One line: `machine (when): N CPUs (M usable), load average a / b / c, <cpu>, python X`."""
    one, five, fifteen = load_average()
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    cpu = platform.processor() or platform.machine()
    return (f"machine ({when}): {os.cpu_count()} CPUs ({usable} usable), load average {one:.2f} / {five:.2f} / "
            f"{fifteen:.2f} (1 / 5 / 15 min), {cpu}, python {platform.python_version()}")
