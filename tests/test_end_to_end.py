"""End to end, as a user runs it: cogact-serve (scripted source) and cogact-run as separate processes, the sim behind
the vendor protocol (mock Realman controller over TCP/UDP; franky-sim over the libfranka protocol), camera frames
and chunks over zenoh on loopback, the whole motion core and safety layer in between. Success is judged by the
simulator from its own state; the exit code says how the session ended."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time

import numpy as np
import pytest

from runtime import child_process
from runtime.zenoh_session import free_tcp_port

BIN = os.path.dirname(sys.executable)


def start_server(source: list[str], endpoint: str, start_timeout_s: float = 60.0) -> subprocess.Popen:
    """cogact-serve with these source arguments (--scripted ROBOT, --small-model FILE ...), once it says "serving"."""
    proc = child_process.spawn([os.path.join(BIN, "cogact-serve"), *source, "--listen", endpoint],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + start_timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if "serving" in line:
            return proc
        if proc.poll() is not None:
            break
    child_process.stop(proc)
    raise RuntimeError(f"cogact-serve {' '.join(source)} did not start: {proc.stdout.read() if proc.stdout else ''}")


def check_recorded_commands_within_limits(robot: str, rec) -> None:
    """Every command the driver was sent: finite, inside the hard joint range, velocity and acceleration limits
    (RobotLimits.command_violations, default tolerances; given no command period it does not check the jerk)."""
    from runtime.config import load_robot_config
    from runtime.limits import RobotLimits

    limits = RobotLimits.from_config(load_robot_config(robot).config)
    bad = limits.command_violations(rec["command_q"], rec["command_dq"], rec["command_ddq"])
    assert not bad, bad


@pytest.mark.slow
@pytest.mark.parametrize("robot", ["franka_sim", "realman_sim"])
def test_full_stack_runs_the_task_over_zenoh(robot, tmp_path):
    # One attempt, seed 0: the stack keeps real time with the simulator beside it on 2 cores (one real-time thread,
    # every child SCHED_OTHER, nothing left over from earlier tests: tests/test_process_hygiene.py, conftest.py), so
    # the task is done well inside the duration. Success is the simulator's verdict from its own state (block on the
    # plate, at rest, no finger touching it, for half a second).
    rec_dir = tmp_path / "rec"
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    server = start_server(["--scripted", robot], endpoint)
    try:
        run = child_process.run(
            [os.path.join(BIN, "cogact-run"), "--robot", robot, "--policy", endpoint, "--seed", "0",
             "--estop-listen", f"tcp/127.0.0.1:{free_tcp_port()}",  # not the default 7448: runs side by side
             "--instruction", "put the red block on the blue plate",
             "--duration", "150", "--no-status", "--record", str(rec_dir)],
            capture_output=True, text=True, timeout=300)
    finally:
        child_process.stop(server, 10.0)
    out = run.stderr
    assert run.returncode == 0, out[-3000:]
    assert "task: completed" in out
    policy_hz = float(re.search(r"policy: \d+ chunks, ([\d.]+) Hz", out).group(1))
    assert policy_hz > 2.0, out  # 5 Hz nominal; the machine is shared
    assert "guard_violation" not in out

    from runtime.recorder import load_recording

    rec = load_recording(rec_dir)
    assert rec.meta["robot"] == robot and len(rec["chunk_actions"]) > 10 and len(rec["command_q"]) > 100
    assert (rec_dir / "episode_0000.npz").exists()
    assert np.any(rec["action"][:, 6] < 0.5), "the expert never closed the gripper (no grasp was attempted)"
    check_recorded_commands_within_limits(robot, rec)


SHIPPED_MODEL = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "policy", "weights",
                             "cogact_small_sim.pt")


@pytest.mark.slow
@pytest.mark.parametrize("robot, served", [("franka_sim", False), ("realman_sim", True)])
def test_the_shipped_learned_model_drives_the_arm(robot, served, tmp_path):
    """The trained small CogACT (policy/weights/cogact_small_sim.pt) on the vendor protocol: franka_sim as the
    README's main job runs it (the robot YAML's default, in process), realman_sim with cogact-serve serving it over
    the stream transport (cogact-serve --stream-listen, cogact-run --policy stream/...). Camera frames to the model, 16x7 chunks back, the adaptive ensemble, the frame conversion (realman_sim's
    actions are camera-frame deltas through the hand-eye calibration) and the whole motion core. What is asserted
    holds for any correct stack, whatever the model's luck on this layout (its task success is cogact-eval's to
    measure): the session ends by its task verdict or its duration, never by a fault; chunks arrive at the policy
    rate; the learned actions move the arm (the Cartesian target travels); every command stays inside the limits
    and the guard never fires."""
    rec_dir = tmp_path / "rec"
    server = None
    argv = [os.path.join(BIN, "cogact-run"), "--robot", robot, "--seed", "0",
            "--estop-listen", f"tcp/127.0.0.1:{free_tcp_port()}",
            "--instruction", "put the red block on the blue plate",
            "--duration", "20", "--no-status", "--record", str(rec_dir)]
    if served:  # over the stream transport (the zenoh one is the scripted test's above)
        stream = f"stream/127.0.0.1:{free_tcp_port()}"
        server = start_server(["--small-model", SHIPPED_MODEL, "--threads", "1", "--stream-listen", stream],
                              f"tcp/127.0.0.1:{free_tcp_port()}", start_timeout_s=90.0)
        argv += ["--policy", stream]
    try:
        run = child_process.run(argv, capture_output=True, text=True, timeout=300)
    finally:
        if server is not None:
            child_process.stop(server, 10.0)
    out = run.stderr
    assert run.returncode in (0, 4), out[-3000:]  # task done, or not done in 20 s; not a fault, not a safety stop
    assert f"with policy {'remote' if served else 'small_model'}," in out, out[-3000:]
    policy_hz = float(re.search(r"policy: \d+ chunks, ([\d.]+) Hz", out).group(1))
    assert policy_hz > 2.0, out
    assert "guard_violation" not in out

    from runtime.recorder import load_recording

    rec = load_recording(rec_dir)
    assert rec.meta["robot"] == robot and len(rec["chunk_actions"]) > 20
    assert np.all(np.isfinite(rec["chunk_actions"]))
    targets = rec["target_pose"][:, :3, 3]
    travel = float(np.max(np.linalg.norm(targets - targets[0], axis=1)))
    assert travel > 0.05, f"the learned model's target moved only {travel:.3f} m in 20 s"
    check_recorded_commands_within_limits(robot, rec)
