"""From the model's gripper value g (1 open, 0 closed; after ensembling any value in [0, 1]) to a gripper opening.

Per policy step:
1. binarize with hysteresis: from closed, open only when g >= threshold + hysteresis; from open, close only when
   g < threshold - hysteresis; the very first value uses the plain threshold (g >= threshold -> open);
2. sticky repeats (the reference's SimplerEnv deployment, 10-15 repeats on the Google robot): after the state
   changes it is held for `sticky_repeats` further policy steps whatever the model says, so one noisy step cannot
   make the gripper chatter;
3. map to the gripper's own range: open -> open_opening, closed -> closed_opening (normalized 0..1 openings that
   the gripper driver converts to its stroke).
A non-finite g is ignored (the state is kept) and reported in the decision.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from runtime.config.schema import GripperMapping


@dataclass(frozen=True)
class GripperDecision:
    is_open: bool
    opening: float  # normalized opening for the gripper driver
    changed: bool  # the state changed at this step
    held_by_sticky: bool  # the model asked for a change that the sticky hold refused
    ignored_non_finite: bool = False


class GripperMapper:
    def __init__(self, mapping: GripperMapping | None = None) -> None:
        self.mapping = mapping or GripperMapping()
        self._open: bool | None = None
        self._sticky_left = 0

    @property
    def is_open(self) -> bool | None:
        return self._open

    def _wanted(self, g: float) -> bool:
        m = self.mapping
        if self._open is None:
            return g >= m.threshold
        if self._open:
            return not (g < m.threshold - m.hysteresis)
        return g >= m.threshold + m.hysteresis

    def step(self, g: float) -> GripperDecision:
        """One policy step's gripper value -> the decision (call exactly once per policy step)."""
        m = self.mapping
        if not math.isfinite(g):
            state = True if self._open is None else self._open  # nothing known yet: open is the safe default
            self._open = state
            return GripperDecision(state, self._opening(state), False, False, ignored_non_finite=True)
        wanted = self._wanted(float(g))
        held = False
        changed = False
        if self._open is None:
            self._open = wanted
        elif wanted != self._open:
            if self._sticky_left > 0:
                held = True
            else:
                self._open = wanted
                changed = True
                self._sticky_left = m.sticky_repeats + 1  # counts this step too
        if self._sticky_left > 0:
            self._sticky_left -= 1
        return GripperDecision(self._open, self._opening(self._open), changed, held)

    def _opening(self, is_open: bool) -> float:
        return self.mapping.open_opening if is_open else self.mapping.closed_opening

    def reset(self) -> None:
        self._open = None
        self._sticky_left = 0
