"""The unattended wizard in MuJoCo, for both arms: board rendered on the hand, the scene's camera, the wizard as the
motion source of a ControlSession (calibration/wizard_session.py: the runtime's motion stack, e-stop latch and
watchdogs) at 100 Hz on simulated time, the in-process arm stepped in lock-step with the ticks, sensor noise on the
image and on the joint encoders. The recovered camera pose must be within 2 mm / 0.2 deg of the scene's truth."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.result_file import load_calibration
from calibration.transforms import pose_error
from calibration.wizard import CalibrationWizard, WizardError, WizardOptions
from calib_sim_rig import HidingCamera, make_rig, run_wizard

pytestmark = pytest.mark.slow

ARMS = [("realman_table", "realman_sim"), ("franka_table", "franka_sim")]


def _wizard(rig, out, n_poses=15, lines=None, camera=None, **opt):
    """The unattended wizard on simulated time (calib_sim_rig.run_wizard): its WizardResult, or its WizardError."""
    options = WizardOptions(n_poses=n_poses, settle_s=0.3, **opt)
    return run_wizard(rig, out, options, camera=camera, say=lines.append if lines is not None else (lambda s: None))


@pytest.fixture(scope="module", params=ARMS, ids=["rm75b", "fr3"])
def calibrated(request, tmp_path_factory):
    scene, robot = request.param
    rig = make_rig(scene, robot, image_noise=2.0, joint_noise=1e-4, seed=3)
    out = tmp_path_factory.mktemp(robot) / "handeye.yaml"
    lines: list[str] = []
    result = _wizard(rig, out, lines=lines)
    world = rig.world
    yield rig, result, out, lines, world.camera_pose_in_base()
    world.close()


def test_wizard_recovers_the_scene_camera(calibrated):
    rig, result, out, lines, T_true = calibrated
    dt, dr = pose_error(result.outcome.X, T_true)
    assert dt < 2e-3, f"camera position off by {dt * 1e3:.2f} mm"
    assert np.rad2deg(dr) < 0.2, f"camera orientation off by {np.rad2deg(dr):.3f} deg"
    rep = result.outcome.report
    assert rep.n_samples >= 12 and rep.verdict in ("good", "acceptable")
    assert any(line.startswith("sample 15/15") for line in lines)
    assert any("running:" in line for line in lines)
    # the file the runtime reads
    cal = load_calibration(out)
    assert np.allclose(cal.T_base_cam, result.outcome.X, atol=1e-9)
    assert cal.mode == "eye_to_hand" and cal.n_samples == rep.n_samples and cal.verdict == rep.verdict
    assert cal.errors["reprojection_px"]["median"] < 1.0
    assert cal.board["cols"] == 7 and cal.camera_serial == f"{rig.world.scene_name}:{rig.world.camera_name}"


def test_board_mount_is_recovered_too(calibrated):
    from sim_mocks.charuco_in_scene import true_T_tcp_board

    rig, result, *_ = calibrated
    world = rig.world
    dt, dr = pose_error(result.outcome.Y, true_T_tcp_board(world.model, world.data))
    assert dt < 3e-3 and np.rad2deg(dr) < 0.3


def test_camera_frame_deltas_land_where_the_true_calibration_puts_them(calibrated):
    """Runtime side: a camera-frame action converted with the recovered T_base_cam (runtime/motion/frames.py)."""
    from runtime.motion.frames import ActionFrame

    rig, result, out, _, T_true = calibrated
    cal = load_calibration(out)
    recovered = ActionFrame("camera", "rpy", cal.T_base_cam)
    truth = ActionFrame("camera", "rpy", T_true)
    rng = np.random.default_rng(0)
    R_tcp = rig.kin.fk(np.array(rig.world.arm.home_q))[:3, :3]
    p = np.array([0.35, 0.0, 0.25])
    p_true = p.copy()
    for _ in range(20):  # a 20-step episode of 5 cm / 0.3 rad deltas in the camera frame
        d = np.concatenate([rng.uniform(-0.05, 0.05, 3), rng.uniform(-0.3, 0.3, 3)])
        dp_r, _ = recovered.to_base(d, R_tcp)
        dp_t, _ = truth.to_base(d, R_tcp)
        p, p_true = p + dp_r, p_true + dp_t
    assert np.linalg.norm(p - p_true) < 3e-3
    # and a point the camera sees maps to within 3 mm of its true base position
    p_cam = np.array([0.05, -0.03, 0.7, 1.0])
    assert np.linalg.norm((cal.T_base_cam @ p_cam - T_true @ p_cam)[:3]) < 3e-3


def test_wrong_board_layout_in_the_yaml_is_named(tmp_path, rig):
    def wrong_board(cfg):
        board = cfg.calibration.board.model_copy(update={"cols": 5, "rows": 4})
        return cfg.model_copy(update={"calibration": cfg.calibration.model_copy(update={"board": board})})

    rig = rig("realman_table", "realman_sim", cfg_update=wrong_board)
    out = tmp_path / "c.yaml"
    with pytest.raises(WizardError, match=r"calibration\.board") as e:
        _wizard(rig, out)
    assert "5 x 4" in str(e.value) and not out.exists()


def test_too_few_poses_writes_nothing(tmp_path, rig):
    rig = rig("realman_table", "realman_sim")
    out = tmp_path / "c.yaml"
    with pytest.raises(WizardError, match=r"only [0-4] usable samples .* need at least 6.*no calibration written"):
        _wizard(rig, out, n_poses=4)
    assert not out.exists()


def test_board_hidden_in_some_poses_is_reported_and_skipped(tmp_path, rig):
    rig = rig("realman_table", "realman_sim")
    out = tmp_path / "c.yaml"
    lines: list[str] = []
    # frame reads: 1 = start sample, 2.. = one per pose
    camera = HidingCamera(rig.camera, hidden={3, 5, 6})
    with pytest.raises(WizardError, match=r"only [0-4] usable samples") as e:
        _wizard(rig, out, n_poses=7, lines=lines, camera=camera)
    hidden = [line for line in lines if "board not detected" in line and "skipped" in line]
    assert len(hidden) == 3 and all("no DICT_5X5_100 markers seen" in h for h in hidden)
    assert str(e.value).count("board not detected") == 3  # the error lists every skipped sample
    assert not out.exists()


def test_a_motion_the_safety_layer_refuses_is_skipped(tmp_path, rig):
    """A faulty encoder reading mid-move: the controller's watchdog brakes (following error), the wizard lets the
    brake finish, skips that pose with the safety layer's reason and goes on; too few samples remain: no file."""
    rig = rig("realman_table", "realman_sim", glitch=range(400, 403))
    out = tmp_path / "c.yaml"
    lines: list[str] = []
    with pytest.raises(WizardError, match=r"only 5 usable samples") as e:
        _wizard(rig, out, n_poses=6, lines=lines)
    skipped = [line for line in lines if "pose skipped" in line]
    assert len(skipped) == 1 and "following_error" in skipped[0], lines
    assert sum("detection ok" in line for line in lines) == 5  # it went on after the refusal
    assert "following_error" in str(e.value) and not out.exists()


def test_joint_range_too_tight_for_any_tilt(tmp_path, rig):
    """Joint ranges tightened to +-0.12 rad around home: no tilted pose is reachable, the wizard says so."""
    def tight_joints(cfg):
        from runtime.robots.models import arm_spec

        home = np.array(arm_spec(cfg.robot.model).home_q)
        limits = cfg.limits.model_copy(update={"q_min": list(home - 0.12), "q_max": list(home + 0.12)})
        return cfg.model_copy(update={"limits": limits})

    rig = rig("realman_table", "realman_sim", cfg_update=tight_joints)
    out = tmp_path / "c.yaml"
    lines: list[str] = []
    with pytest.raises(WizardError, match=r"only 1 usable samples"):
        _wizard(rig, out, n_poses=10, lines=lines)
    assert any("only 0 more poses" in line for line in lines)
    assert not out.exists()


class _JoggingUser:
    """Stands in for the person at the robot in --manual mode: on each prompt, jogs the arm to the next pose (wrist
    tilts around home), then presses Enter; types q when done."""

    def __init__(self, world, poses):
        self.world, self.poses = world, list(poses)

    def readline(self) -> str:
        if not self.poses:
            return "q\n"
        self.world.teleport_arm(self.poses.pop(0))
        return "\n"


class _CameraWithoutIntrinsics:
    def __init__(self, inner):
        self.inner, self.serial = inner, inner.serial

    def start(self):
        pass

    def read(self, timeout=1.0):
        return self.inner.read(timeout)

    def intrinsics(self):
        raise NotImplementedError

    def close(self):
        pass


def test_manual_mode_with_intrinsics_estimated_from_the_views(tmp_path, rig):
    from calibration.motion_link import ReadOnlyMotion

    r = rig("realman_table", "realman_sim")
    world = r.world
    home = np.array(world.arm.home_q)
    rng = np.random.default_rng(5)
    jogs = [home + np.r_[rng.uniform(-0.15, 0.15, 4), rng.uniform(-0.45, 0.45, 3)] for _ in range(13)]
    out = tmp_path / "manual.yaml"
    lines: list[str] = []
    options = WizardOptions(n_poses=20, manual=True)
    result = CalibrationWizard(r.cfg, ReadOnlyMotion(r.driver), _CameraWithoutIntrinsics(r.camera), r.kin, out,
                               options, say=lines.append, input_stream=_JoggingUser(world, jogs)).run()
    assert sum("press Enter" in line for line in lines) == 14  # 13 jogs, then q
    assert any(line.startswith("intrinsics estimated from") for line in lines)
    true_fx = world.camera_intrinsics().fx
    assert abs(result.calibration.intrinsics["fx"] - true_fx) / true_fx < 0.02
    dt, dr = pose_error(result.outcome.X, world.camera_pose_in_base())
    assert dt < 5e-3 and np.rad2deg(dr) < 0.5
    assert load_calibration(out).n_samples == result.outcome.report.n_samples


def test_eye_in_hand_wrist_camera(tmp_path):
    """calibration.mode eye_in_hand: a camera on the hand, the board lying on the table beside the arm (joint 1
    turned 90 deg, away from the objects); the wizard recovers T_tcp_cam."""
    from calibration.board import BoardSpec
    from calibration.transforms import make_T
    from calib_sim_rig import RIG_CONTROL_HZ, Rig
    from drivers.mujoco_inprocess import MujocoInProcessDriver
    from runtime.config.load import load_robot_config
    from runtime.kinematics import ArmKinematics
    from runtime.robots.models import arm_spec
    from runtime.sim_time.session import sim_time_rates
    from sim_mocks.charuco_in_scene import WRIST_CAMERA, SimWorldCamera, eye_in_hand_world, true_T_tcp_cam

    cfg = load_robot_config("realman_sim").config
    ws = cfg.limits.workspace.model_copy(update={"min": (-0.30, -0.40, 0.005), "max": (0.60, 0.60, 0.55)})
    cfg = cfg.model_copy(update={
        "calibration": cfg.calibration.model_copy(update={"mode": "eye_in_hand"}),
        "limits": cfg.limits.model_copy(update={"workspace": ws}),
        "rates": sim_time_rates(cfg.rates, RIG_CONTROL_HZ),
    })
    spec = BoardSpec.from_config(cfg.calibration.board)
    kin = ArmKinematics.from_model("rm75b")
    q0 = np.array(arm_spec("rm75b").home_q)
    q0[0] += np.pi / 2
    T_hand_cam = make_T(np.eye(3), [0.07, 0.0, 0.05])  # 7 cm off the tool axis, looking along it
    centre = (kin.fk_frame(q0, "hand") @ T_hand_cam)[:3, 3] * [1, 1, 0] + [0, 0, 0.002]
    world = eye_in_hand_world("realman_table", spec, T_hand_cam, centre)
    try:
        world.teleport_arm(q0)
        camera = SimWorldCamera(world, noise_std=2.0, camera=WRIST_CAMERA, fovy_deg=60.0)
        rig = Rig(cfg, world, MujocoInProcessDriver(world, command_period=1.0 / RIG_CONTROL_HZ), camera, kin)
        out = tmp_path / "wrist.yaml"
        lines: list[str] = []
        result = run_wizard(rig, out, WizardOptions(n_poses=12, settle_s=0.3), say=lines.append)
        dt, dr = pose_error(result.outcome.X, true_T_tcp_cam(world))
        assert dt < 2e-3 and np.rad2deg(dr) < 0.2, lines[-8:]
        cal = load_calibration(out)
        assert cal.mode == "eye_in_hand" and np.allclose(cal.T_tcp_cam, result.outcome.X)
    finally:
        world.close()


class _WallClockDriver:
    """The in-process driver as hardware looks to a session: states stamped with time.monotonic(); `lose_after`
    reads later every read raises ConnectionLost (the controller's link is gone)."""

    def __init__(self, inner, lose_after: int | None = None):
        self.inner, self.command_period = inner, inner.command_period
        self.lose_after, self.reads, self.stops = lose_after, 0, 0

    def read_state(self):
        import time

        from runtime.contracts.devices import ConnectionLost
        from runtime.contracts import JointState

        self.reads += 1
        if self.lose_after is not None and self.reads > self.lose_after:
            raise ConnectionLost("test: the controller stopped answering")
        s = self.inner.read_state()
        return JointState(s.q, s.dq, time.monotonic(), s.gripper)

    def stop(self):
        self.stops += 1
        self.inner.stop()

    def __getattr__(self, name):
        return getattr(self.inner, name)


def _session_with_wizard(rig, procedure, lose_after=None):
    """A ControlSession (runtime/session.py) whose motion source is the wizard (calibration/wizard_session.py), over
    the in-process driver on the wall clock: the parts cogact-calibrate builds, minus the processes."""
    from calibration.wizard_session import wizard_session
    from runtime.gripper import gripper_channel

    wall = _WallClockDriver(rig.driver, lose_after)
    built = wizard_session(rig.cfg, camera=rig.camera, kinematics=rig.kin, options=WizardOptions(settle_s=0.1),
                           say=lambda s: None, procedure=procedure, connect_driver=lambda: wall,
                           make_gripper=lambda d: gripper_channel(d.gripper, lambda e: None))
    return built.session, built.agent, wall


def _no_overrun_brake(cfg):  # a loaded test machine must not turn scheduling hiccups into a brake here
    return cfg.model_copy(update={"watchdog": cfg.watchdog.model_copy(update={"max_consecutive_overruns": 10**6})})


def _tilted_goal(kin, world, angle=0.15):
    from calibration.transforms import make_T
    from scipy.spatial.transform import Rotation

    T0 = kin.fk(world.joint_positions())
    return T0 @ make_T(Rotation.from_rotvec([angle, 0.0, 0.0]).as_matrix(), [0.0, 0.0, 0.0])


def test_wizard_moves_the_arm_as_the_motion_source_of_a_control_session(rig):
    """The wizard's move_to runs in its own thread; the session's control loop (RealTimeLoop, e-stop latch, driver
    watchdog) applies its deltas; the session ends when the wizard is done, braked, with the driver's stop."""
    from runtime.contracts.exit_codes import ExitCode

    r = rig("realman_table", "realman_sim", cfg_update=_no_overrun_brake)
    kin, world = r.kin, r.world
    goal = _tilted_goal(kin, world)
    session, agent, wall = _session_with_wizard(r, lambda wiz, motion: wiz.move_to(goal))
    outcome = session.run()
    assert outcome.code == ExitCode.TASK_DONE and outcome.reason == "calibration done", outcome
    assert agent.error is None and agent.result is None  # move_to: None = reached and settled
    dt, dr = pose_error(kin.fk(world.joint_positions()), goal)
    assert dt < 3e-3 and dr < np.deg2rad(0.5)
    assert wall.stops == 1


def test_an_estop_during_a_move_stops_the_arm_and_ends_the_calibration(rig):
    """The e-stop latch (what the zenoh key, the keys and CAN feed) stops the arm within a tick; the wizard's next wait
    raises CalibrationAborted, so nothing after it runs; the session ends with SAFETY_STOP."""
    from calibration.motion_link import CalibrationAborted
    from runtime.contracts.exit_codes import ExitCode
    from runtime.motion.controller import Mode

    r = rig("realman_table", "realman_sim", cfg_update=_no_overrun_brake)
    kin, world = r.kin, r.world
    goal = _tilted_goal(kin, world, 0.4)
    after: list[str] = []

    def procedure(wiz, motion):
        motion.run_for(0.3)
        session.p.estop_latch.trigger("test", "e-stop button")
        try:
            wiz.move_to(goal)
        except CalibrationAborted as e:
            after.append(str(e))
            raise
        after.append("move_to returned")

    session, agent, wall = _session_with_wizard(r, procedure)
    outcome = session.run()
    assert outcome.code == ExitCode.SAFETY_STOP, outcome
    assert "e-stop" in outcome.reason and after and after[0].startswith("e-stop")
    assert session.p.motion.status.mode is Mode.STOPPED and float(np.max(np.abs(world.joint_velocities()))) < 0.05
    assert wall.stops == 1


def test_a_lost_link_ends_the_session_and_aborts_the_wizard(rig):
    from runtime.contracts.exit_codes import ExitCode

    r = rig("realman_table", "realman_sim", cfg_update=_no_overrun_brake)
    kin, world = r.kin, r.world
    goal = _tilted_goal(kin, world, 0.4)
    session, agent, wall = _session_with_wizard(r, lambda wiz, motion: wiz.move_to(goal), lose_after=60)
    outcome = session.run()
    assert outcome.code == ExitCode.RUNTIME_ERROR and outcome.reason.startswith("driver: test: the controller")
    assert agent.aborted.startswith("driver:") and agent.error is None and agent.result is None
    assert any(e.kind == "driver_lost" for e in session.p.motion.events.events)


def test_the_wizard_on_simulated_time_sends_the_same_commands_every_run(rig):
    """The wizard thread is a member of the SimClock (calibration/session_agent.py): it computes while simulated time
    stands still and resumes at a tick, so two runs of one rig send the arm the identical command stream."""
    from runtime.sim_time.session import command_digest

    digests, ticks = [], []
    for _ in range(2):
        r = rig("realman_table", "realman_sim", image_noise=2.0, joint_noise=1e-4, seed=3)
        built: list = []
        result = run_wizard(r, None, WizardOptions(n_poses=6, settle_s=0.3), sessions=built)
        assert result.outcome.report.n_samples == 6
        arm = built[0].parts.driver.inner  # NoisyEncoders over the ClockedDriver
        digests.append(command_digest(arm.commands))
        ticks.append(built[0].session._loop.stats.ticks)
    assert ticks[0] > 500 and ticks[0] == ticks[1]
    assert digests[0] == digests[1]
