"""Per-stage timing of the motion core: preallocated ring buffers of ``perf_counter_ns`` durations.

The four stages of a control tick and the whole tick (``TICK_STAGES``) are written together by ``record_tick``, once
per tick (five stores into ``array.array`` buffers, cheaper than numpy item stores: this runs inside the tick it
measures); the others (``frames``, ``target`` per policy step, ``stop_check`` on the ticks that run it) one at a time
by ``record``.
"""

from __future__ import annotations

from array import array

import numpy as np

STAGES = ("frames", "target", "ik", "filter", "ruckig", "stop_check", "guard", "tick")
TICK_STAGES = ("ik", "filter", "ruckig", "guard", "tick")


class StageTimer:
    def __init__(self, capacity: int = 1 << 14) -> None:
        self.capacity = int(capacity)
        self._buf: dict[str, array] = {s: array("q", bytes(8 * self.capacity)) for s in STAGES}
        self._n = {s: 0 for s in STAGES if s not in TICK_STAGES}
        self._ticks = 0  # the count of every stage in TICK_STAGES
        self._ik, self._filter, self._ruckig, self._guard, self._tick = (self._buf[s] for s in TICK_STAGES)

    def record(self, stage: str, ns: int) -> None:
        """One duration of a stage outside the tick's own (``frames``, ``target``, ``stop_check``)."""
        if stage in TICK_STAGES:
            raise ValueError(f"stage {stage!r} is recorded with the whole tick, by record_tick")
        n = self._n[stage]
        self._buf[stage][n % self.capacity] = ns
        self._n[stage] = n + 1

    def record_tick(self, t0: int, t_ik: int, t_filter: int, t_ruckig: int, t_end: int) -> None:
        """One control tick from its stage boundaries (``perf_counter_ns``): ik = t_ik - t0, filter = t_filter - t_ik,
        ruckig = t_ruckig - t_filter, guard = t_end - t_ruckig, tick = t_end - t0."""
        i = self._ticks % self.capacity
        self._ik[i] = t_ik - t0
        self._filter[i] = t_filter - t_ik
        self._ruckig[i] = t_ruckig - t_filter
        self._guard[i] = t_end - t_ruckig
        self._tick[i] = t_end - t0
        self._ticks += 1

    def count(self, stage: str) -> int:
        """How many durations of the stage were recorded (the buffer keeps the last ``capacity``)."""
        return self._ticks if stage in TICK_STAGES else self._n[stage]

    def samples_us(self, stage: str) -> np.ndarray:
        n = min(self.count(stage), self.capacity)
        return np.frombuffer(self._buf[stage], dtype=np.int64, count=n) / 1e3

    def clear(self) -> None:
        for s in self._n:
            self._n[s] = 0
        self._ticks = 0

    def summary_us(self) -> dict[str, tuple[float, float, int]]:
        """stage -> (median, p99, count) in microseconds."""
        out = {}
        for s in STAGES:
            a = self.samples_us(s)
            if a.size:
                out[s] = (float(np.median(a)), float(np.percentile(a, 99)), self.count(s))
        return out
