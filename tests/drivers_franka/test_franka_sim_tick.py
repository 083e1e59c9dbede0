"""franky-sim's 1 kHz tick as FrankaSimServer runs it: commands in, one physics step, state out, and no yield of the
CPU in between (franky-sim's own `run_once` ends with `time.sleep(0)` when unpaced; on a machine whose cores are all
busy each such yield cost the simulator up to a scheduler slice)."""

from __future__ import annotations

import time

import pytest

from sim_mocks.franka_sim.server import FrankaSimServer


@pytest.fixture
def server():
    s = FrankaSimServer(seed=0, camera=False)
    s.start()
    yield s
    s.close()


def test_a_tick_steps_the_physics_one_millisecond_without_sleeping(server, monkeypatch):
    sleeps: list[float] = []
    real_sleep = time.sleep
    monkeypatch.setattr(time, "sleep", lambda s: (sleeps.append(s), real_sleep(s)))
    data = server.data
    t0 = data.time
    for _ in range(100):
        server.tick()
    assert data.time - t0 == pytest.approx(0.1, abs=1e-9)
    assert sleeps == []
