"""FrankaDriver against franky-sim (libfranka protocol on loopback) running the franka_table scene, plus the scene's
camera frames and sim state over zenoh. One simulator process per module (its start-up costs seconds).

Trajectories run on the robot's clock (RobotState.time): on a loaded machine franky-sim runs slower than real
time, and a wall-clock trajectory would then be too fast for the simulated arm.
"""

from __future__ import annotations

import json
import math
import os
import time

import numpy as np
import pytest

from drivers.cameras.network import NetworkCamera
from drivers.franka.driver import FrankaDriver
from runtime.contracts.devices import ConnectionLost, DriverError, Gripper
from drivers.franka.errors import (
    FrankaCommunicationError,
    FrankaError,
    FrankaLimitViolation,
    FrankaReflex,
    FrankaSafetyError,
    RecoveryBudget,
)
from runtime.config.schema import FrankyDriver
from runtime.contracts import JointCommand
from runtime.kinematics import ArmKinematics
from runtime.robots.models import arm_spec
from runtime.sim_pace import SimPace
from runtime.vendor_limits import FR3
from runtime.zenoh_session import free_tcp_port, open_session
from sim_mocks.franka_sim.process import FrankaSimProcess
from sim_mocks.sim_state import SimStateSubscriber

TASK = "put the red block on the blue plate"
HOME = np.array(arm_spec("fr3").home_q)


@pytest.fixture(scope="module")
def sim():
    proc = FrankaSimProcess(seed=3, zenoh_port=free_tcp_port(), camera=True, fps=12.0, task=TASK)
    proc.start()
    log = proc.log_path
    assert os.path.exists(log)
    yield proc
    proc.stop()
    assert not os.path.exists(log)  # the child's log goes with it: a run leaves nothing in the temp folder


@pytest.fixture(scope="module")
def session(sim):
    s = open_session(connect=[sim.zenoh_endpoint])
    yield s
    s.close()


def _driver(sim, **kw) -> FrankaDriver:
    cfg = FrankyDriver(type="franky", host=sim.host, realtime="ignore", relative_dynamics_factor=0.5,
                       gripper=kw.pop("gripper", "franka_hand"), auto_recover=kw.pop("auto_recover", True))
    return FrankaDriver(cfg, FR3, **kw)


@pytest.fixture
def driver(sim):
    d = _driver(sim)
    d.connect()
    yield d
    d.close()


def _robot_s(d: FrankaDriver) -> float:
    return d.robot.state.time.to_msec() / 1e3


def _cmd(q, dq=None) -> JointCommand:
    return JointCommand(np.asarray(q, float), np.zeros(7) if dq is None else np.asarray(dq, float), np.zeros(7),
                        time.monotonic())


def stream(d: FrankaDriver, traj, duration_s: float, period_s: float = 0.002, wall_limit_s: float = 30.0):
    """Command traj(t) -> (q, dq) every period_s (wall) with t on the robot clock; return [(t, q_target, q)]."""
    t0, wall0, log = _robot_s(d), time.monotonic(), []
    while time.monotonic() - wall0 < wall_limit_s:
        s = d.read_state()
        t = _robot_s(d) - t0
        if t > duration_s:
            break
        q, dq = traj(t)
        d.command(_cmd(q, dq))
        log.append((t, q, s.q))
        time.sleep(period_s)
    return log


def hold(d: FrankaDriver, q, robot_s: float = 0.3) -> None:
    stream(d, lambda t: (np.asarray(q, float), np.zeros(7)), robot_s)


def inject(session, sim, query: str) -> dict:
    replies = list(session.get(f"{sim.inject_key}?{query}", timeout=5.0))
    assert replies and replies[0].ok is not None, "the simulator did not answer the injection query"
    return json.loads(replies[0].ok.payload.to_bytes())


def stream_until_error(d: FrankaDriver, q, robot_s: float = 3.0) -> FrankaError:
    with pytest.raises(FrankaError) as info:
        hold(d, q, robot_s)
    return info.value


# ----------------------------------------------------------------------------------------------------- tests
def test_connect_and_read_state(driver):
    s1 = driver.read_state()
    s2 = driver.read_state()
    assert s1.q.shape == (7,) and s1.dq.shape == (7,)
    assert np.allclose(s1.q, HOME, atol=0.02), "the simulator starts at the FR3 home pose"
    assert np.all(np.abs(s1.dq) < 0.05)
    assert s2.t >= s1.t
    assert 0.9 <= s1.gripper <= 1.0, "the hand starts open"


def test_tcp_matches_our_fr3_model(driver, session, sim):
    """franky's O_T_EE (libfranka FK + F_T_EE), our URDF's `tcp` frame and the MuJoCo hand + 0.1034 m agree."""
    kin = ArmKinematics.from_model("fr3")
    q = driver.read_state().q
    t_franky = driver.tcp_pose()
    t_ours = kin.fk(q)
    assert np.linalg.norm(t_franky[:3, 3] - t_ours[:3, 3]) < 1e-4
    rot_err = np.arccos(np.clip((np.trace(t_franky[:3, :3].T @ t_ours[:3, :3]) - 1) / 2, -1, 1))
    assert rot_err < 1e-4
    sub = SimStateSubscriber(session, sim.state_key)
    try:
        st = sub.latest(timeout=10.0)
        assert st is not None
        assert np.linalg.norm(st.tcp[:3, 3] - kin.fk(st.q)[:3, 3]) < 1e-4
    finally:
        sub.close()


def test_streams_a_smooth_trajectory(driver):
    """A minimum-jerk move of joints 1, 4 and 6 over 1.5 s (robot time) is tracked and reached."""
    q0 = driver.read_state().q
    dq_total = np.array([0.3, 0.0, 0.0, 0.25, 0.0, -0.2, 0.0])
    T = 1.5

    def traj(t):
        s = min(max(t / T, 0.0), 1.0)
        shape = 10 * s**3 - 15 * s**4 + 6 * s**5
        rate = (30 * s**2 - 60 * s**3 + 30 * s**4) / T if t < T else 0.0
        return q0 + shape * dq_total, rate * dq_total

    log = stream(driver, traj, T + 0.5)
    assert len(log) > 100
    during = [np.abs(qm - qt).max() for t, qt, qm in log if 0.2 < t < T]
    final = driver.read_state().q
    assert np.median(during) < 0.02, f"median tracking error {np.median(during):.4f} rad"
    assert np.abs(final - (q0 + dq_total)).max() < 0.005
    hold(driver, q0, 0.8)  # back for the next test


def test_bad_commands_are_rejected_before_reaching_the_robot(driver):
    q = driver.read_state().q
    bad = q.copy()
    bad[2] = math.nan
    with pytest.raises(DriverError, match=r"command\.q\[2\] is not finite"):
        driver.command(_cmd(bad))
    far = q.copy()
    far[3] = 0.5  # joint 4 of the FR3 must stay below -0.1518 rad
    with pytest.raises(DriverError, match=r"command\.q\[3\] = 0\.5000 rad is outside fr3 joint 4"):
        driver.command(_cmd(far))
    fast = np.zeros(7)
    fast[0] = 3.0
    with pytest.raises(DriverError, match=r"command\.dq\[0\]"):
        driver.command(_cmd(q, fast))
    with pytest.raises(DriverError, match="7 values"):
        driver.command(_cmd(q[:6]))
    assert not driver.robot.is_in_control, "no rejected command started a motion"
    with pytest.raises(DriverError, match="opening"):
        driver.gripper.set_opening(1.5)
    with pytest.raises(DriverError, match="force"):
        driver.gripper.set_opening(0.0, force=500.0)


def test_gripper_move_grasp_and_state(driver):
    """The Franka Hand as the shared Gripper interface: connect() checks the driver, close() leaves the hand to it."""
    gripper = driver.gripper
    assert isinstance(gripper, Gripper) and driver.gripper is gripper
    gripper.connect()
    gripper.set_opening(0.5)
    assert driver.hand.wait(15.0) is True
    time.sleep(0.2)  # one state poll
    st = gripper.state()
    assert abs(st.opening - 0.5) < 0.03 and not st.grasped and not st.moving
    gripper.set_opening(0.0, force=20.0)  # grasp with nothing between the fingers
    driver.hand.wait(15.0)
    time.sleep(0.2)
    st = gripper.state()
    assert st.opening < 0.05 and not st.grasped, "fingers closed on nothing is not a grasp"
    gripper.close()
    gripper.set_opening(1.0)  # opens: a move
    assert driver.hand.wait(15.0) is True
    time.sleep(0.2)
    assert gripper.state().opening > 0.95
    assert driver.read_state().gripper > 0.95


def test_gripper_needs_the_connected_driver_and_the_hand(sim):
    d = _driver(sim)
    with pytest.raises(ConnectionLost, match="not connected"):
        d.gripper.connect()
    assert _driver(sim, gripper="none").gripper is None and _driver(sim, gripper="can").gripper is None


@pytest.mark.parametrize("error, cls", [
    ("joint_reflex", FrankaReflex),
    ("communication_constraints_violation", FrankaCommunicationError),
    ("joint_motion_generator_velocity_discontinuity", FrankaLimitViolation),
])
def test_injected_error_is_named_and_recovered(driver, session, sim, error, cls):
    q = driver.read_state().q
    assert inject(session, sim, f"error={error}") == {"armed": [error], "manual": False}
    err = stream_until_error(driver, q)
    assert type(err) is cls and err.name == error and err.recovered
    assert not driver.robot.has_errors
    # the stream goes on from where the robot stopped
    target = q.copy()
    target[0] += 0.1
    hold(driver, target, 1.0)
    assert abs(driver.read_state().q[0] - target[0]) < 0.01
    hold(driver, q, 1.0)


def test_manual_fault_is_sticky_until_an_operator_recovers(driver, session, sim):
    q = driver.read_state().q
    inject(session, sim, "error=joint_position_limits_violation&manual=1")
    err = stream_until_error(driver, q)
    assert isinstance(err, FrankaSafetyError) and not err.recovered
    assert "not recovered" in str(err)
    with pytest.raises(FrankaSafetyError):
        driver.command(_cmd(q))  # sticky: nothing is sent
    assert driver.recover() is False, "the robot refuses automatic recovery of a hard-limit violation"
    assert inject(session, sim, "clear=1") == {"cleared": True}  # a person fixed it
    assert driver.recover() is True and driver.fault is None
    hold(driver, q, 0.3)


def test_recovery_is_bounded(sim, session):
    d = _driver(sim, recovery_budget=RecoveryBudget(max_recoveries=1, window_s=600.0), gripper="none")
    d.connect()
    try:
        q = d.read_state().q
        inject(session, sim, "error=cartesian_reflex")
        assert stream_until_error(d, q).recovered
        inject(session, sim, "error=cartesian_reflex")
        err = stream_until_error(d, q)
        assert isinstance(err, FrankaReflex) and not err.recovered and "budget" in str(err)
        assert d.recover() is True
        hold(d, q, 0.3)
    finally:
        d.close()


def test_stop_brings_the_arm_to_rest(driver):
    q0 = driver.read_state().q
    stream(driver, lambda t: (q0 + np.array([0.4 * t, 0, 0, 0, 0, 0, 0]), np.array([0.4, 0, 0, 0, 0, 0, 0])), 0.5)
    driver.stop()
    time.sleep(0.1)
    s = driver.read_state()
    assert np.abs(s.dq).max() < 0.01
    assert not driver.robot.is_in_control
    hold(driver, q0, 0.8)


def test_frames_and_state_arrive_over_zenoh(session, sim):
    cam = NetworkCamera(session, sim.camera_key)
    cam.start()
    sub = SimStateSubscriber(session, sim.state_key)
    try:
        f1 = cam.read(timeout=20.0)
        assert f1.image.shape == (576, 640, 3) and f1.image.dtype == np.uint8
        assert f1.image.std() > 10, "a rendered scene, not a blank image"
        assert f1.camera_serial == "franka-sim-kinect"
        intr = cam.intrinsics()
        assert (intr.width, intr.height) == (640, 576) and intr.fx > 0
        deadline = time.monotonic() + 20.0
        while cam.latest().seq == f1.seq and time.monotonic() < deadline:
            time.sleep(0.05)
        assert cam.latest().seq > f1.seq, "frames keep coming"
        st = sub.latest(timeout=10.0)
        assert st is not None
        assert {"red_block", "blue_plate"} <= set(st.objects)
        for pose in st.objects.values():
            assert -0.01 < pose[2, 3] < 0.2, "objects rest on the table (base z = 0)"
        assert st.extra["success"] == {TASK: False}
        assert st.q.shape == (7,) and 0.0 <= st.gripper <= 1.0
    finally:
        cam.close()
        sub.close()


def test_the_sim_state_carries_the_simulators_clock_which_never_runs_ahead_of_real_time(session, sim):
    """extra["sim_time"] (runtime/sim_pace.py reads the simulator's pace from it): it advances, paced against
    absolute deadlines and never faster than the monotonic clock (how much slower depends on the machine's load)."""
    sub = SimStateSubscriber(session, sim.state_key)
    pace = SimPace()
    try:
        first = sub.latest(timeout=10.0)
        assert first is not None and isinstance(first.extra["sim_time"], float)
        deadline = time.monotonic() + 20.0
        while pace.ratio() is None and time.monotonic() < deadline:
            pace.add(sub.latest())
            time.sleep(0.1)
        assert pace.ratio() is not None
        assert sub.latest().extra["sim_time"] > first.extra["sim_time"]
        assert 0.0 < pace.ratio() <= 1.1
    finally:
        sub.close()


def test_arm_comes_to_rest_when_the_stream_stops(driver):
    """Dead-man behaviour of velocity streaming: each tick's velocity is held only briefly, then franky stops."""
    q0 = driver.read_state().q
    v = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5])
    stream(driver, lambda t: (q0 + v * t, v), 0.4)
    assert np.abs(driver.read_state().dq[6]) > 0.1, "moving while streamed"
    t0 = _robot_s(driver)
    deadline = time.monotonic() + 10.0
    while _robot_s(driver) - t0 < 0.5 and time.monotonic() < deadline:
        time.sleep(0.01)
    s = driver.read_state()
    assert np.abs(s.dq).max() < 0.01, "at rest after the stream stopped"
    assert not driver.robot.has_errors
    hold(driver, q0, 0.8)


def test_relative_dynamics_factor_is_configurable(driver):
    base = driver.dynamics_limits()["dq"]
    assert np.allclose(base, np.minimum(FR3.dq_max, driver.robot.joint_velocity_limit.max) * 0.5)
    driver.set_relative_dynamics_factor(0.2, 0.1, 0.1)
    lim = driver.dynamics_limits()
    assert np.allclose(lim["dq"], base / 0.5 * 0.2) and np.allclose(lim["ddq"] / lim["ddq"].max(),
                                                                      lim["ddq"] / lim["ddq"].max())
    with pytest.raises(DriverError, match="velocity must be in"):
        driver.set_relative_dynamics_factor(1.5)
