"""DART's noise-injected demonstrations (runtime/sim_time/dart.py, cogact-demos --dart): the runtime executes the
expert's chunk shifted by the burst's perturbation, the episode records the expert's clean rows; the perturbation is
seeded, constant within a burst and zero between bursts; bad settings are refused before anything runs."""

from __future__ import annotations

import numpy as np
import pytest

from runtime.app import LaunchError
from runtime.contracts import ActionChunk, Observation
from runtime.sim_time.dart import BurstNoise, DartNoise, NoisyExpertClient
from runtime.sim_time.demos import main
from runtime.sim_time.episode_writer import EpisodeCollector
from runtime.sim_time.session import SimTimeOptions, SimTimeRun
from tests.runtime_session.expert_label_spy import spy_on_expert_chunks

PERIOD = 0.2


class _Expert:
    """A policy client whose chunk has row i's x = 10 + i, a rotation column of 0.1 and an open gripper."""

    timeout = 0.5

    def __init__(self) -> None:
        self.calls = 0

    def infer(self, obs: Observation, timeout: float | None = None) -> ActionChunk:
        self.calls += 1
        c = np.full((16, 7), 0.1, dtype=np.float32)
        c[:, 0] = 10.0 + np.arange(16)
        c[:, 6] = 1.0
        return ActionChunk(t_obs=obs.t_obs, actions=c, model_id="scripted")

    def meta(self) -> dict:
        return {"model_id": "scripted"}

    def close(self) -> None:
        self.closed = True


def test_the_runtime_gets_the_shifted_chunk_and_the_sink_the_clean_one():
    expert, got = _Expert(), []
    always = DartNoise(sigma_m=0.01, p_start=1.0, p_stop=1e-9)  # a burst from the first request on
    client = NoisyExpertClient(expert, always, seed=3, sink=lambda t, a: got.append((t, a)))
    obs = Observation(np.zeros((4, 4, 3), np.uint8), 2.5, "put the red block on the blue plate")
    chunk = client.infer(obs)
    clean = got[0][1]
    assert got[0][0] == 2.5 and expert.calls == 1 and client.labelled == 1  # one expert plan per request
    assert clean[0, 0] == 10.0 and clean[5, 0] == 15.0  # the clean chunk, as planned
    shift = chunk.actions[:, :3] - clean[:, :3]
    assert np.linalg.norm(shift[0]) > 0 and np.allclose(shift, shift[0], atol=1e-6)  # one shift on every row
    assert np.array_equal(chunk.actions[:, 3:], clean[:, 3:])  # rotation and gripper as planned
    assert chunk.t_obs == 2.5 and chunk.model_id == "scripted"
    assert client.timeout == 0.5 and client.meta()["dart"]["sigma_m"] == 0.01
    client.close()
    assert expert.closed


def test_the_burst_is_seeded_constant_within_and_zero_between():
    noise = DartNoise(sigma_m=0.01, p_start=0.25, p_stop=0.4)
    first, second = BurstNoise(noise, 11), BurstNoise(noise, 11)
    a = np.array([first.step() for _ in range(2000)])
    assert np.array_equal(a, np.array([second.step() for _ in range(2000)]))  # the same seed, the same stream
    assert not np.array_equal(a, np.array([BurstNoise(noise, 12).step() for _ in range(2000)]))
    on = np.any(a != 0, axis=1)
    assert first.perturbed == int(on.sum()) and first.requests == 2000
    # the chain's stationary share of perturbed requests is p_start / (p_start + p_stop) = 0.385
    assert 0.33 < on.mean() < 0.44
    starts = np.flatnonzero(on[1:] & ~on[:-1]) + 1
    assert len(starts) > 100
    for s in starts:  # constant within each burst
        end = s + int(np.argmin(on[s:])) if not on[s:].all() else len(on)
        assert np.all(a[s:end] == a[s])
    assert 0.006 < a[on].std() < 0.014  # per-axis sigma of the shifts
    zero = BurstNoise(DartNoise(sigma_m=0.0), 1)
    assert not np.any([zero.step() for _ in range(50)])  # sigma 0: the expert's own chunks


@pytest.mark.parametrize("kwargs, message", [
    ({"sigma_m": -0.01}, "sigma must be a finite number >= 0"),
    ({"sigma_m": float("nan")}, "sigma must be a finite number >= 0"),
    ({"p_start": 1.5}, "p_start must be a probability"),
    ({"p_stop": -0.1}, "p_stop must be a probability"),
    ({"p_stop": 0.0}, "p_stop must be > 0"),
])
def test_bad_noise_settings_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        DartNoise(**kwargs)


def test_a_dart_episode_records_clean_expert_rows_off_the_applied_path():
    col = EpisodeCollector("put the red block on the blue plate", label_period_s=PERIOD)
    chunks = spy_on_expert_chunks(col)
    noise = DartNoise(sigma_m=0.01, p_start=0.5, p_stop=0.3)
    opts = SimTimeOptions(robot="franka_sim", instruction=col.instruction, seed=21, duration_s=4.0, latency_s=0.05,
                          policy="scripted", width=64, height=64, recorder=col, dart=noise)
    with SimTimeRun(opts) as run:
        run.run()
        assert run.parts.worker.failures == 0
        process = run.dart_client.process
    assert len(col) >= 10 and process.perturbed >= 1 and process.requests >= len(col) - 1
    rows = np.concatenate(list(chunks.values()))
    differs = 0
    for a, applied in zip(col.actions, col.applied):
        assert np.isclose(rows, a, atol=1e-7).all(axis=1).any()  # a row the expert planned, unshifted
        differs += not np.allclose(a[:3], applied[:3], atol=1e-4)
    assert differs >= 3  # the runtime applied the shifted chunks at the perturbed steps


def test_dart_perturbs_only_the_scripted_expert_into_a_labelled_recorder():
    noise = DartNoise()
    with pytest.raises(LaunchError, match="DART noise perturbs the scripted expert"):
        SimTimeRun(SimTimeOptions(robot="franka_sim", policy="small-model:policy/weights/cogact_small_sim.pt",
                                  dart=noise, recorder=EpisodeCollector("x", label_period_s=PERIOD)))
    with pytest.raises(LaunchError, match="a recorder that takes its clean labels"):
        SimTimeRun(SimTimeOptions(robot="franka_sim", policy="scripted", dart=noise, recorder=EpisodeCollector("x")))


@pytest.mark.parametrize("argv, message", [
    (["--dart", "-1"], "--dart -1.0: DART noise sigma must be a finite number >= 0"),
    (["--dart", "1", "--learner", "small-model:policy/weights/cogact_small_sim.pt"], "--dart and --learner"),
])
def test_cogact_demos_refuses_bad_dart_settings(argv, message, capsys, tmp_path):
    assert main(["--out", str(tmp_path / "d"), *argv]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def test_cogact_demos_keeps_a_successful_dart_episode_with_its_noise(tmp_path):
    from runtime.sim_time.demos import _episode

    job = {"index": 0, "seed": 300, "instruction": "put the red block on the blue plate", "robot": "franka_sim",
           "max_seconds": 30.0, "latency_s": 0.04, "size": 64, "randomize": True, "learner": None, "dart_cm": 1.0}
    res = _episode(job)
    row, ep = res["row"], res["episode"]
    assert row["success"] and ep is not None and len(ep) == row["steps"]  # the noisy expert still does the task
    perturbed, requests = row["dart_perturbed_requests"]
    assert 0 < perturbed < requests
    assert ep.meta["dart"]["sigma_m"] == pytest.approx(0.01) and "DART" in ep.meta["source"]
    assert ep.images.shape[1:] == (64, 64, 3) and np.isfinite(ep.actions).all()
