"""DAgger's relabelling (runtime/sim_time/expert_labels.py, cogact-demos --learner): the learner's chunk is what the
runtime executes, the expert's chunk for the same observation is what the episode records, row by the ensembler's
alignment; a whole episode on simulated time records only expert rows; the command refuses a learner it cannot use."""

from __future__ import annotations

import numpy as np
import pytest

from runtime.app import LaunchError
from runtime.contracts import ActionChunk, Observation
from runtime.sim_time.demos import main
from runtime.sim_time.episode_writer import EpisodeCollector
from runtime.sim_time.expert_labels import ExpertLabelClient
from runtime.sim_time.session import SimTimeOptions, SimTimeRun
from tests.runtime_session.expert_label_spy import spy_on_expert_chunks

PERIOD = 0.2


def _chunk(value: float) -> np.ndarray:
    c = np.full((16, 7), value, dtype=np.float32)
    c[:, 0] += np.arange(16, dtype=np.float32)  # row i has x = value + i: the row read is visible
    c[:, 6] = 1.0
    return c


class _Learner:
    def __init__(self) -> None:
        self.calls = 0
        self.timeout = 0.5

    def infer(self, obs: Observation, timeout: float | None = None) -> ActionChunk:
        self.calls += 1
        return ActionChunk(t_obs=obs.t_obs, actions=_chunk(100.0), model_id="learner")

    def meta(self) -> dict:
        return {"model_id": "learner"}

    def close(self) -> None:
        self.closed = True


class _Expert:
    def __init__(self) -> None:
        self.seen: list[float] = []

    def predict_at(self, image, instruction, unnorm_key, t_obs):
        self.seen.append(t_obs)
        return _chunk(10.0 * len(self.seen)), None


def test_the_learner_answers_and_the_expert_labels_the_same_observation():
    learner, expert, got = _Learner(), _Expert(), []
    client = ExpertLabelClient(learner, expert, lambda t, a: got.append((t, a)))
    chunk = client.infer(Observation(np.zeros((4, 4, 3), np.uint8), 1.25, "put the red block on the blue plate"))
    assert chunk.model_id == "learner" and chunk.actions[0, 0] == 100.0  # the runtime executes the learner's
    assert expert.seen == [1.25] and learner.calls == 1 and client.labelled == 1  # one expert plan per request
    assert got[0][0] == 1.25 and got[0][1][0, 0] == 10.0
    assert client.timeout == 0.5 and client.meta()["model_id"] == "learner"
    client.close()
    assert learner.closed


def test_a_step_is_labelled_with_the_expert_row_for_its_time():
    col = EpisodeCollector("task", label_period_s=PERIOD)
    img = np.zeros((2, 2, 3), np.uint8)
    col.frame(1.0, 0, img)
    col.action(1.05, np.zeros(7), 1.0)  # no expert chunk for this observation yet: not recorded
    assert len(col) == 0
    col.expert_chunk(1.0, _chunk(10.0))
    applied = np.full(7, 0.5)
    col.action(1.05, applied, 1.0)  # round(0.05 / 0.2) = row 0
    col.action(1.25, applied, 1.0)  # row 1
    col.action(9.0, applied, 1.0)  # far past the chunk: its last row
    assert [a[0] for a in col.actions] == [10.0, 11.0, 25.0]
    assert all(np.array_equal(a, applied.astype(np.float32)) for a in col.applied)
    ep = col.episode()
    assert ep.actions.shape == (3, 7) and ep.images.shape == (3, 2, 2, 3)
    plain = EpisodeCollector("task")  # without label_period_s: what the runtime applied, as before
    plain.frame(1.0, 0, img)
    plain.action(1.05, applied, 1.0)
    assert plain.actions[0][0] == 0.5


def test_a_dagger_episode_records_the_expert_rows_on_the_learners_states(tmp_path):
    from policy.small_backbone import build_small_policy, save_small_policy

    path = save_small_policy(build_small_policy(0), tmp_path / "small.pt")  # untrained: it wanders
    col = EpisodeCollector("put the red block on the blue plate", label_period_s=PERIOD)
    chunks = spy_on_expert_chunks(col)
    opts = SimTimeOptions(robot="realman_sim", instruction=col.instruction, seed=4, duration_s=2.0, latency_s=0.1,
                          policy=f"small-model:{path}", width=64, height=64, recorder=col, expert_labels=True)
    with SimTimeRun(opts) as run:
        run.run()
        assert run.parts.worker.failures == 0
    assert len(col) >= 5 and len(chunks) >= len(col) - 1
    rows = np.concatenate(list(chunks.values()))
    for a, applied in zip(col.actions, col.applied):
        assert np.isclose(rows, a, atol=1e-7).all(axis=1).any()  # a row the expert planned
        assert not np.allclose(a[:6], applied[:6])  # not the learner's action the runtime applied


def test_expert_labels_need_a_learned_policy_and_a_labelled_recorder():
    with pytest.raises(LaunchError, match="expert labels need a learned policy"):
        SimTimeRun(SimTimeOptions(robot="realman_sim", policy="scripted", expert_labels=True,
                                  recorder=EpisodeCollector("x", label_period_s=PERIOD)))  # before anything is built
    with pytest.raises(LaunchError, match="a recorder that takes them"):  # a collector that records applied actions
        SimTimeRun(SimTimeOptions(robot="realman_sim", policy="small-model:policy/weights/cogact_small_sim.pt",
                                  expert_labels=True, recorder=EpisodeCollector("x")))


@pytest.mark.parametrize("learner, message", [
    ("scripted", "name a learned policy"),
    ("small-model:/nonexistent/model.pt", "does not exist"),
    ("carrier-pigeon", "expected scripted"),
])
def test_cogact_demos_refuses_a_learner_it_cannot_use(learner, message, capsys, tmp_path):
    assert main(["--out", str(tmp_path / "d"), "--learner", learner]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def test_cogact_demos_keeps_a_failed_dagger_episode(tmp_path):
    from policy.small_backbone import build_small_policy, save_small_policy
    from runtime.sim_time.demos import _episode

    path = save_small_policy(build_small_policy(0), tmp_path / "small.pt")
    job = {"index": 0, "seed": 7, "instruction": "put the red block on the blue plate", "robot": "franka_sim",
           "max_seconds": 2.0, "latency_s": 0.05, "size": 64, "randomize": True, "learner": f"small-model:{path}"}
    res = _episode(job)
    row, ep = res["row"], res["episode"]
    assert not row["success"] and ep is not None and len(ep) == row["steps"] >= 5  # kept: the labels are the expert's
    assert ep.meta["learner_success"] is False and "DAgger" in ep.meta["source"]
    assert ep.images.shape[1:] == (64, 64, 3) and np.isfinite(ep.actions).all()
