"""A recorded action names the chunk it came from (runtime/session.py, policy step): the policy worker adds chunks
from its own thread, so a chunk can land between the step's look at the window and its ensembling. The action
record's t_obs (and the latency measured for the chunk) must then be the newest chunk that was combined, the one
`cogact-report` replays the ensemble from (runtime/report/ensemble_weights.py)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from runtime.config import load_robot_config
from runtime.contracts import ActionChunk
from runtime.ensemble.adaptive import AdaptiveEnsembler
from runtime.policy_worker import PolicyState
from runtime.session import ControlSession

PERIOD = 0.2


class ChunkLandsMidStep(AdaptiveEnsembler):
    """An ensembler whose window receives `pending` at the moment action_at reads it, as the worker's thread can."""

    def __init__(self) -> None:
        super().__init__(2, PERIOD, 0.1)
        self.pending: ActionChunk | None = None
        read = self.window.rows_at

        def rows_at(t: float):
            if self.pending is not None:
                self.window.add(self.pending)
                self.pending = None
            return read(t)

        self.window.rows_at = rows_at


class Recorder:
    def __init__(self) -> None:
        self.actions: list[tuple[float, np.ndarray, float]] = []

    def action(self, t: float, action: np.ndarray, t_obs: float) -> None:
        self.actions.append((t, np.array(action), t_obs))

    def target(self, t: float, pose: np.ndarray) -> None:
        pass


def chunk(t_obs: float, value: float) -> ActionChunk:
    actions = np.full((16, 7), value, dtype=np.float32)
    actions[:, 6] = 1.0
    return ActionChunk(t_obs=t_obs, actions=actions, request_id=int(t_obs * 10), t_received=t_obs + 0.05)


def session(ens: AdaptiveEnsembler, recorder: Recorder) -> ControlSession:
    applied: list[np.ndarray] = []
    parts = SimpleNamespace(
        cfg=load_robot_config("franka_sim").config, estop_latch=None, agent=None, recorder=recorder, ensembler=ens,
        worker=SimpleNamespace(status=lambda now: SimpleNamespace(verdict=None, state=PolicyState.OK)),
        motion=SimpleNamespace(apply_action=lambda a, now: applied.append(a),
                               target=SimpleNamespace(R=np.eye(3), p=np.zeros(3))),
        gripper_mapper=SimpleNamespace(step=lambda x: SimpleNamespace(changed=False, is_open=True, opening=1.0)),
        gripper=SimpleNamespace(request=lambda opening, force: None))
    return ControlSession(parts)


def test_a_chunk_that_lands_during_the_step_is_the_one_the_action_names():
    ens, rec = ChunkLandsMidStep(), Recorder()
    s = session(ens, rec)
    ens.add(chunk(10.0, 0.01))
    assert s._policy_step(10.1, None)
    ens.pending = chunk(10.2, 0.03)  # arrives while the step at 10.3 ensembles
    assert s._policy_step(10.3, None)
    t, action, t_obs = rec.actions[-1]
    assert [r.chunk.t_obs for r in ens.last_rows] == [10.0, 10.2]  # the action combined both chunks
    assert t_obs == 10.2 and s._latest_chunk.t_obs == 10.2
    assert 0.01 < action[0] < 0.03


def test_a_step_without_a_new_chunk_names_the_newest_it_combined():
    ens, rec = ChunkLandsMidStep(), Recorder()
    s = session(ens, rec)
    ens.add(chunk(10.0, 0.01))
    assert s._policy_step(10.1, None) and s._policy_step(10.3, None)
    assert [a[2] for a in rec.actions] == [10.0, 10.0]
    assert not s._policy_step(14.0, None)  # no held chunk has a row for t: no action, nothing recorded
    assert len(rec.actions) == 2 and s._latest_chunk.t_obs == 10.0
