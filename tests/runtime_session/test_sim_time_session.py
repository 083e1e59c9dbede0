"""A session on simulated time (runtime/sim_time): the real ControlSession, PolicyWorker, ensembler and motion core
with the scripted expert, lock-step with the in-process MuJoCo arm.

- deterministic: the same seed and latency give the identical joint command stream twice; another latency
  gives another stream (the latency is really simulated);
- the latency: every chunk arrives exactly `latency` simulated seconds after its request, the first motion comes
  after the first chunk's arrival, and chunks are aligned by time as on hardware (t_obs is the frame's time);
- a latency over the request timeout fails like a slow server (PolicyTimeout, then the watchdog's hold / brake);
- the task gets done (one full episode of the expert, in simulated time, in a few wall seconds).
"""

from __future__ import annotations

import numpy as np
import pytest

from runtime.contracts.exit_codes import ExitCode
from runtime.limits import RobotLimits
from runtime.policy_worker import PolicyState
from runtime.sim_time.session import SimTimeOptions, SimTimeRun


class ChunkSpy:
    """Wraps the session's latency client; records (request time, chunk) on the SimClock."""

    def __init__(self, run: SimTimeRun) -> None:
        self.client = run.parts.worker.client
        self.clock = run.clock
        self.seen: list[tuple[float, object]] = []
        inner = self.client.infer

        def infer(obs, timeout=None):
            t_req = self.clock.now()
            chunk = inner(obs, timeout)
            self.seen.append((t_req, chunk))
            return chunk

        self.client.infer = infer


def run_once(latency_s: float, duration_s: float = 2.0, robot: str = "realman_sim", seed: int = 3):
    with SimTimeRun(SimTimeOptions(robot=robot, seed=seed, duration_s=duration_s, latency_s=latency_s,
                                   policy="scripted")) as run:
        run.build()
        spy = ChunkSpy(run)
        res = run.run()
        q = np.array([c.q for c in run.driver.commands])
        return res, spy.seen, q, run


def test_same_seed_and_latency_give_the_identical_command_stream():
    a, chunks_a, qa, _ = run_once(0.06)
    b, chunks_b, qb, _ = run_once(0.06)
    assert a.ticks == b.ticks >= 200  # 2 s at 100 Hz, then the brake to a stop
    assert np.abs(qa[-1] - qa[0]).max() > 0.01  # the arm moved
    assert a.digest == b.digest
    assert np.array_equal(qa, qb)
    assert [(t, c.t_obs, c.t_received) for t, c in chunks_a] == [(t, c.t_obs, c.t_received) for t, c in chunks_b]
    c, _, qc, _ = run_once(0.14)
    assert c.digest != a.digest and not np.array_equal(qc, qa)


def test_chunks_arrive_latency_after_the_request_and_are_aligned_by_time():
    latency = 0.27  # longer than the 0.2 s policy period: the next request follows each reply at once
    res, seen, _, run = run_once(latency, duration_s=2.0)
    assert len(seen) >= 6
    for t_req, chunk in seen:
        assert chunk.t_received == pytest.approx(t_req + latency, abs=1e-12)
        assert 0.0 <= t_req - chunk.t_obs < 0.0101  # the frame is of the last tick's state
    req = [t for t, _ in seen]
    assert np.diff(req) == pytest.approx(latency, abs=0.0101)  # back to back, as the worker does on hardware
    lat = run.session.latencies
    assert lat and lat[0].t_step >= seen[0][1].t_received  # nothing moves before the first chunk is there
    # phase-locked (runtime/session.py): a fresh chunk is acted on at the first tick at least half a period after
    # the previous step
    period = run.cfg.rates.policy_period_s
    assert all(x.t_step - x.t_received < 0.5 * period + 0.0101 for x in lat)
    assert sum(x.t_step - x.t_received < 0.0101 for x in lat) >= len(lat) // 2
    assert res.outcome.code in (ExitCode.TASK_DONE, ExitCode.TASK_FAILED)


def test_latency_over_the_request_timeout_fails_like_a_slow_server():
    with SimTimeRun(SimTimeOptions(robot="realman_sim", seed=0, duration_s=2.0, latency_s=1.5, policy="scripted")) as run:
        res = run.run()  # request_timeout_s is 1.0 in the profile
        w = run.parts.worker
        assert w.chunks == 0 and w.failures >= 1 and "PolicyTimeout" in w.last_error
        assert w.status().state == PolicyState.WAITING
        assert res.outcome.code == ExitCode.TASK_FAILED


@pytest.mark.slow
@pytest.mark.parametrize("robot", ["realman_sim", "franka_sim"])
def test_the_scripted_expert_does_its_task_in_simulated_time(robot):
    with SimTimeRun(SimTimeOptions(robot=robot, seed=0, duration_s=40.0, latency_s=0.05, policy="scripted")) as run:
        res = run.run()
        assert res.outcome.code == ExitCode.TASK_DONE, res.summary
        assert res.outcome.task_success
        kinds = {e.kind for e in run.parts.motion.events.events}
        assert not kinds & {"guard_violation", "following_error", "stale_joint_state", "loop_overrun"}, kinds
        cmds = run.driver.commands
        bad = RobotLimits.from_config(run.cfg).command_violations(
            np.array([c.q for c in cmds]), np.array([c.dq for c in cmds]), np.array([c.ddq for c in cmds]))
        assert not bad, bad
        assert res.sim_s < 40.0 and res.ticks == round(res.sim_s * run.cfg.rates.control_hz)


def test_cogact_run_sim_time_command(capsys, tmp_path):
    from runtime.cli.run import main

    rc = main(["--robot", "realman_sim", "--sim-time", "--duration", "1.5", "--latency-ms", "40", "--no-status",
               "--seed", "2", "--policy", "scripted", "--record", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == int(ExitCode.TASK_FAILED), err  # 1.5 s is too short for the task: the sim's verdict says so
    assert "simulated latency 40 ms" in err and "x real time" in err and "command stream sha256" in err
    assert (tmp_path / "episode_0000.npz").is_file()
    assert main(["--robot", "realman", "--sim-time", "--no-status"]) == int(ExitCode.BAD_CONFIG)
    assert "needs a sim profile" in capsys.readouterr().err
    assert main(["--robot", "realman_sim", "--sim-time", "--latency-ms", "-1"]) == int(ExitCode.BAD_CONFIG)


def test_a_learned_policy_is_deterministic_too(tmp_path):
    """The small CogACT model (here untrained) through the same path: the diffusion noise is seeded per run."""
    from policy.small_backbone import build_small_policy, save_small_policy

    path = save_small_policy(build_small_policy(0), tmp_path / "small.pt")
    opts = dict(robot="realman_sim", seed=4, duration_s=1.5, latency_s=0.1, policy=f"small-model:{path}")
    with SimTimeRun(SimTimeOptions(**opts)) as run:
        a = run.run()
        assert run.parts.worker.chunks >= 5 and run.parts.worker.failures == 0
    with SimTimeRun(SimTimeOptions(**opts)) as run:
        b = run.run()
    assert a.digest == b.digest


def test_a_run_in_another_process_gives_the_same_stream():
    """Parallel episodes (cogact-demos --workers, cogact-bench simtime --parallel) run in other processes: the same
    job there gives the same command stream as here. (A plain child process rather than a multiprocessing pool: the
    pool's resource tracker lives as long as this pytest process, which the process guard rightly reports.)"""
    import json
    import sys

    from runtime import child_process

    job = {"robot": "realman_sim", "seed": 3, "seconds": 2.0, "latency_s": 0.06, "size": 224, "policy": "scripted"}
    code = "import json, sys; from runtime.bench.simtime import _episode; print(json.dumps(_episode(json.loads(sys.argv[1]))))"
    done = child_process.run([sys.executable, "-c", code, json.dumps(job)], capture_output=True, text=True,
                             timeout=300, check=True)
    there = json.loads(done.stdout.strip().splitlines()[-1])
    here, _, _, _ = run_once(0.06)
    assert there["digest"] == here.digest[:12]
