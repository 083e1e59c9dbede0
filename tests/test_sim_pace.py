"""SimPace: the simulator's clock against the monotonic one, from the sim states it publishes (runtime/sim_pace.py)."""

from __future__ import annotations

import numpy as np
import pytest

from runtime.sim_pace import SimPace
from sim_mocks.sim_state import SimState


def _state(t: float, sim_time: float | None) -> SimState:
    extra = {} if sim_time is None else {"sim_time": sim_time}
    return SimState(t=t, objects={}, tcp=np.eye(4), gripper=1.0, q=np.zeros(7), extra=extra)


def test_a_simulator_at_a_third_of_real_time_reads_one_third():
    pace = SimPace()
    for k in range(31):  # 3 s of states at 10 Hz, the simulator's clock advancing 1 s
        pace.add(_state(100.0 + 0.1 * k, 5.0 + 0.1 * k / 3))
    assert pace.ratio() == pytest.approx(1 / 3)


def test_no_ratio_before_a_second_of_states_or_from_a_simulator_that_does_not_publish_its_clock():
    pace = SimPace()
    assert pace.ratio() is None
    pace.add(_state(10.0, 0.0))
    pace.add(_state(10.5, 0.5))
    assert pace.ratio() is None  # half a second: too short to say
    pace.add(_state(11.0, 1.0))
    assert pace.ratio() == pytest.approx(1.0)

    silent = SimPace()
    for k in range(30):
        silent.add(_state(10.0 + 0.1 * k, None))
    assert silent.ratio() is None
