"""Per-stage timing of the motion core: preallocated ring buffers of ``perf_counter_ns`` durations.

The four stages of a control tick and the whole tick (``TICK_STAGES``) are written together by ``record_tick``, once
per tick (five stores into ``array.array`` buffers, cheaper than numpy item stores: this runs inside the tick it
measures); the others (``frames``, ``target`` per policy step, ``stop_check`` on the ticks that run it) one at a time
by ``record``.

The controller does not read the clock itself: it wraps its code in ``with`` blocks that do.

* ``TickLaps`` (``StageTimer.tick_laps()``): ``with laps:`` around the tick and ``with laps.ik:`` / ``laps.filter`` /
  ``laps.ruckig`` around the stages' code, in that order. Each block stamps its stage's *end*; a stage's time runs
  from the end of the one before (the tick's start for ``ik``), and ``guard``'s from ``ruckig``'s end to the tick's,
  so the four tile the tick, which is what ``record_tick`` wants (code between two blocks counts to the later stage).
  A stage that does not run on a tick is ``skip()``ped: it ends where it starts.
* ``StepLaps`` (``StageTimer.step_laps()``): the same for a policy step's ``frames`` and ``target``; a step that ends
  before its last stage (a rejected action) is not recorded.
* ``Timed`` (``StageTimer.timed(stage)``): ``with timed:`` records the block's own duration (``stop_check``).

The price of the blocks: CPython calls ``__enter__`` / ``__exit__`` through its generic call path, about 0.15 us more
than a bare ``perf_counter_ns()`` in a loop of its own and about 0.4 us inside the tick (cold caches between numpy and
the solvers); the tick's five blocks cost about 2 us, 2 % of the tick (measured against the inline clock reads they
replaced, on both sim arms).
"""

from __future__ import annotations

from array import array
from time import perf_counter_ns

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

    def tick_laps(self) -> "TickLaps":
        """The ``with`` blocks of a control tick (one set per controller, reused every tick)."""
        return TickLaps(self)

    def step_laps(self) -> "StepLaps":
        """The ``with`` blocks of a policy step."""
        return StepLaps(self)

    def timed(self, stage: str) -> "Timed":
        """A ``with`` block for a stage outside the tick's four (``stop_check``)."""
        if stage in TICK_STAGES:
            raise ValueError(f"stage {stage!r} is timed with the whole tick, by tick_laps")
        return Timed(self, stage)


class Lap:
    """The end of one stage in a run of consecutive stages: ``with lap:`` stamps it when the block exits."""

    __slots__ = ("ns",)

    def __init__(self) -> None:
        self.ns = 0

    def __enter__(self) -> None:
        return None

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        self.ns = perf_counter_ns()

    def skip(self) -> None:
        """The stage does not run this time: it ends now (and takes no time)."""
        self.ns = perf_counter_ns()


class TickLaps:
    """One control tick's ``ik``, ``filter``, ``ruckig``, ``guard`` and ``tick`` for ``StageTimer.record_tick``:
    ``with laps:`` around the tick starts it and, if the tick returns, records it (its end is the guard's end)."""

    __slots__ = ("ik", "filter", "ruckig", "_t0", "_record")

    def __init__(self, timer: StageTimer) -> None:
        self.ik, self.filter, self.ruckig = Lap(), Lap(), Lap()
        self._t0 = 0
        self._record = timer.record_tick

    def __enter__(self) -> None:
        self._t0 = perf_counter_ns()

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            self._record(self._t0, self.ik.ns, self.filter.ns, self.ruckig.ns, perf_counter_ns())


class StepLaps:
    """One policy step's ``frames`` (from the step's start) and ``target``: recorded when the step ends with its
    target stage run (a rejected action, or an exception, leaves no sample)."""

    __slots__ = ("frames", "target", "_t0", "_record")

    def __init__(self, timer: StageTimer) -> None:
        self.frames, self.target = Lap(), Lap()
        self._t0 = 0
        self._record = timer.record

    def __enter__(self) -> None:
        self._t0 = perf_counter_ns()

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None and self.target.ns > self._t0:  # a stamp of this step, not of an earlier one
            self._record("frames", self.frames.ns - self._t0)
            self._record("target", self.target.ns - self.frames.ns)


class Timed:
    """``with timed:`` around a stage timed on its own: the block's duration is recorded if it completes."""

    __slots__ = ("_stage", "_t0", "_record")

    def __init__(self, timer: StageTimer, stage: str) -> None:
        self._stage = stage
        self._t0 = 0
        self._record = timer.record

    def __enter__(self) -> None:
        self._t0 = perf_counter_ns()

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            self._record(self._stage, perf_counter_ns() - self._t0)
