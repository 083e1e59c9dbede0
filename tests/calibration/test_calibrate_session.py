"""`cogact-calibrate --robot realman_sim` end to end: the mock Realman controller process with the board on the hand
(--charuco-board), frames over zenoh, the vendor protocol for the arm, the wizard as the motion source of a
ControlSession (the calibration itself also through franky-sim and libfranka, --robot franka_sim); and what
protects a policy run protects it: an e-stop on the zenoh key, a killed simulator, SIGTERM, and SIGINT also when
started in the background (SIGINT ignored). Exit codes: calibration/wizard_cli.py's docstring."""

from __future__ import annotations

import os
import re
import signal
import time

import numpy as np
import pytest

from calibrate_process import CalibrateProcess, JointWatcher, estop_publisher, free_tcp_port, realman_sim_yaml, sim_yaml

pytestmark = pytest.mark.slow

START_S = 90.0  # simulator start, camera, driver: generous for a loaded 2-core machine


def _no_traceback(text: str) -> None:
    assert "Traceback" not in text, text


def _realman_camera_in_base() -> np.ndarray:
    from sim_mocks.world import SimWorld

    world = SimWorld("realman_table", 0)
    try:
        return world.camera_pose_in_base()
    finally:
        world.close()


def _franka_camera_in_base() -> np.ndarray:
    """The camera of franky-sim's own scene (its MJCF compiled, as the simulator does)."""
    from sim_mocks.franka_sim.scene import build_franka_scene, camera_in_base, compile_at_start

    fs = build_franka_scene("franka_table", 0)
    return camera_in_base(fs, *compile_at_start(fs))


# (robot, poses, driver, the scene camera's true T_base_cam, the serial its stream carries)
SIMULATORS = [
    pytest.param("realman_sim", 12, "realman", _realman_camera_in_base, "realman_table:realsense", id="realman_sim"),
    # franky-sim over the libfranka protocol at 250 Hz; 10 poses keep it short (8 give ~1.5 mm, 1 sigma 1.5 mm)
    pytest.param("franka_sim", 10, "franky", _franka_camera_in_base, "franka-sim-kinect", id="franka_sim"),
]


@pytest.mark.parametrize("robot,poses,driver,camera_in_base,serial", SIMULATORS)
def test_calibration_through_the_simulator_recovers_the_scene_camera(tmp_path, robot, poses, driver,
                                                                     camera_in_base, serial):
    from calibration.result_file import load_calibration
    from calibration.transforms import pose_error

    out = tmp_path / "handeye.yaml"
    p = CalibrateProcess(["--robot", str(sim_yaml(robot, tmp_path)), "--poses", str(poses), "--out", str(out)])
    try:
        code = p.wait(START_S + 120)
    finally:
        p.kill()
    text = p.output()
    assert code == 0, text
    _no_traceback(text)
    assert f"driver {driver} connected" in text  # the vendor protocol, to the simulator's process
    assert f"sample {poses}/{poses}" in text and "session ended: calibration done" in text
    # the progress bar over the poses (tqdm on stderr): count, rate and time left
    assert re.search(rf"hand-eye poses: +\d+%\|.*\| *\d+/{poses} \[[0-9:]+<[0-9:]+, *[0-9.]+(s/pose|pose/s)", text), text
    cal = load_calibration(out)
    dt, dr = pose_error(cal.T_base_cam, camera_in_base())
    assert dt < 2e-3 and np.rad2deg(dr) < 0.2, (dt, np.rad2deg(dr), text[-3000:])
    assert cal.verdict in ("good", "acceptable") and cal.n_samples >= poses - 2
    assert cal.camera_serial == serial


def _final_speed(text: str) -> float:
    m = re.search(r"the arm stopped \(joint speeds now <= ([0-9.]+) rad/s\)", text)
    assert m, text
    return float(m.group(1))


def _braking_distance_rad() -> float:
    """The most a joint of realman_sim travels after an e-stop: 0.1 s at full scaled speed (the e-stop's way to the
    loop, a tick, the driver) plus the jerk-limited brake from that speed (v a / j + v^2 / 2a bounds it)."""
    from runtime.config.load import load_robot_config
    from runtime.vendor_limits import arm_limits

    cfg = load_robot_config("realman_sim").config
    lim, s = arm_limits(cfg.robot.model), cfg.limits
    v = float(np.max(lim.dq_max)) * s.velocity_scale
    a = float(np.min(lim.ddq_max)) * s.acceleration_scale
    j = float(np.min(lim.jerk_max)) * s.jerk_scale
    return 0.1 * v + v * a / j + v * v / (2 * a)


def test_estop_on_the_zenoh_key_stops_the_arm_and_writes_nothing(tmp_path):
    """`stop` on cfg.estop.zenoh_key (cogact/estop) mid-calibration, from a peer on the e-stop endpoint (estop.listen):
    the arm brakes to a stop, the wizard goes no further, exit 3 (SAFETY_STOP), no file."""
    port = free_tcp_port()
    out = tmp_path / "handeye.yaml"
    p = CalibrateProcess(["--robot", str(realman_sim_yaml(tmp_path, listen_port=port)), "--poses", "8", "--out", str(out)])
    watcher = publisher = None
    try:
        _, endpoint, state_key = p.simulator(START_S)
        watcher = JointWatcher(endpoint, state_key)
        publisher = estop_publisher(port)
        p.wait_for(r"sample 2/8", START_S)
        time.sleep(0.3)  # on the way to the next pose
        t_stop = time.monotonic()
        publisher.put("cogact/estop", b"stop")
        code = p.wait(30)
        text = p.output()
        assert code == 3, text
        _no_traceback(text)
        assert "e-stop during calibration" in text and "no calibration written" in text
        assert "estop x1" in text
        assert not out.exists()
        assert not any(line.startswith("sample 3/8") for line in p.lines)  # the wizard went no further
        # the session ends only once the arm is still (runtime/session.py: below 0.05 rad/s); the driver's reading
        # after the stop says so, and the simulator's joints moved no more than a braking distance after the e-stop
        assert _final_speed(text) < 0.05, text
        after = watcher.between(t_stop, float("inf"))
        assert len(after) >= 2, (len(watcher.samples), text)
        travel = float(np.max(np.abs(after[-1][1] - after[0][1])))
        assert travel < _braking_distance_rad(), (travel, text)
    finally:
        for closer in (watcher, publisher):
            if closer is not None:
                closer.close()
        p.kill()


def _children(pid: int) -> list[int]:
    out = []
    for task in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{task}/children") as f:
            out += [int(c) for c in f.read().split()]
    return out


def test_a_killed_simulator_ends_with_one_clear_message(tmp_path):
    out = tmp_path / "handeye.yaml"
    p = CalibrateProcess(["--robot", str(realman_sim_yaml(tmp_path)), "--poses", "8", "--out", str(out)])
    try:
        sim_pid, _, _ = p.simulator(START_S)
        assert sim_pid in _children(p.proc.pid)
        p.wait_for(r"sample 2/8", START_S)
        time.sleep(0.3)
        os.kill(sim_pid, signal.SIGKILL)
        code = p.wait(30)
        text = p.output()
        assert code == 1, text
        _no_traceback(text)
        lost = [line for line in p.lines if "the link to the robot was lost" in line]
        assert len(lost) == 1 and "no calibration written" in lost[0], text
        assert not out.exists()
    finally:
        p.kill()


@pytest.mark.parametrize("sig,background", [(signal.SIGTERM, False), (signal.SIGINT, True)],
                         ids=["sigterm", "sigint-in-background"])
def test_a_signal_brakes_the_arm_and_exits_cleanly(tmp_path, sig, background):
    out = tmp_path / "handeye.yaml"
    p = CalibrateProcess(["--robot", str(realman_sim_yaml(tmp_path)), "--poses", "8", "--out", str(out)],
                         ignore_sigint=background)
    try:
        p.simulator(START_S)
        p.wait_for(r"sample 2/8", START_S)
        time.sleep(0.3)
        p.proc.send_signal(sig)
        code = p.wait(30)
        text = p.output()
        assert code == 130, text
        _no_traceback(text)
        name = signal.Signals(sig).name
        assert f"interrupted (signal {name}): braked, the arm stopped" in text and "no calibration written" in text
        assert _final_speed(text) < 0.05, text
        ended = next(line for line in p.lines if "session ended:" in line)
        assert f"session ended: signal {name}" in ended and "brake x" in ended  # the session's brake on stop
        assert not out.exists()
    finally:
        p.kill()
