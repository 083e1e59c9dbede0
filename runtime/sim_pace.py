"""How fast a simulator's clock runs against this machine's monotonic one, from the sim states it publishes.

A real arm never falls behind the wall clock; a simulator on a busy machine does (franky-sim steps its 1 kHz
physics and libfranka protocol in Python and slows down when the policy, the camera renderer and the control loop
leave it too little CPU). Then the stack, which runs on the wall clock, drives a world in slow motion: the arm
trails its commands, the camera shows it late, and a policy trained in lock-step simulated time sees a closed loop
it never learned. The ratio says so in the run's summary ("simulator at 0.98x real time").

Each sim state carries the simulator's clock (`extra["sim_time"]`, s) and the monotonic time of the snapshot it
was taken from (SimState.t): pace = (sim_time_b - sim_time_a) / (t_b - t_a) between the first state seen and the
newest.
"""

from __future__ import annotations

from sim_mocks.sim_state import SimState


class SimPace:
    """The simulator's pace over the states `add`ed (see the module doc); `ratio()` is None until two states a
    second apart carry a sim_time, so a simulator that does not publish its clock gives None."""

    MIN_SPAN_S = 1.0

    def __init__(self) -> None:
        self._first: tuple[float, float] | None = None
        self._last: tuple[float, float] | None = None

    def add(self, state: SimState) -> None:
        sim_time = state.extra.get("sim_time")
        if not isinstance(sim_time, (int, float)):
            return
        point = (float(state.t), float(sim_time))
        if self._first is None:
            self._first = point
        self._last = point

    def ratio(self) -> float | None:
        if self._first is None or self._last is None or self._last[0] - self._first[0] < self.MIN_SPAN_S:
            return None
        return (self._last[1] - self._first[1]) / (self._last[0] - self._first[0])
