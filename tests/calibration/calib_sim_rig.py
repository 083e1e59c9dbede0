"""Helpers for the calibration tests in MuJoCo: a scene with the board on the hand, noisy joint encoders, a camera
that can hide the board, and the wizard run as the motion source of a ControlSession on simulated time
(calibration/wizard_session.py on runtime/sim_time's SimClock, the in-process arm stepped in lock-step)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from runtime.contracts import CameraFrame, JointState
from runtime.contracts.devices import RobotDriver

RIG_CONTROL_HZ = 100.0  # both arms: a lock-step second costs 100 ticks of wall time, not 250


class NoisyEncoders(RobotDriver):
    """Wraps a driver; every measured joint angle gets Gaussian noise (sigma rad), as encoder error would."""

    def __init__(self, inner: RobotDriver, sigma_rad: float, seed: int = 0, glitch: range = range(0)) -> None:
        self.inner = inner
        self.sigma = float(sigma_rad)
        self.rng = np.random.default_rng(seed)
        self.command_period = inner.command_period
        self.glitch = glitch  # reads (0-based) during which joint 1 reads 0.5 rad off (a faulty encoder)
        self.reads = 0

    def connect(self):
        self.inner.connect()

    def read_state(self) -> JointState:
        s = self.inner.read_state()
        q = s.q + self.rng.normal(0.0, self.sigma, s.q.shape) if self.sigma > 0 else s.q.copy()
        if self.reads in self.glitch:
            q[0] += 0.5
        self.reads += 1
        return JointState(q, s.dq, s.t, s.gripper)

    def command(self, cmd):
        self.inner.command(cmd)

    @property
    def gripper(self):
        return self.inner.gripper

    def stop(self):
        self.inner.stop()

    def close(self):
        self.inner.close()


class HidingCamera:
    """A camera whose frames number `hidden` (1-based read count) show no board (an arm link or a person in the way)."""

    def __init__(self, inner, hidden: set[int]) -> None:
        self.inner = inner
        self.hidden = set(hidden)
        self.reads = 0
        self.serial = inner.serial

    def start(self):
        pass

    def read(self, timeout: float = 1.0):
        f = self.inner.read(timeout)
        self.reads += 1
        if self.reads in self.hidden:
            return CameraFrame(np.full_like(f.image, 90), f.t, f.seq, f.camera_serial)
        return f

    def intrinsics(self):
        return self.inner.intrinsics()

    def close(self):
        pass


class ClockStampedCamera:
    """Frames rendered on demand, stamped with the simulated time of the physics state they show (the tick the
    arm last stood at), as runtime/sim_time/camera.py's SimTimeCamera stamps them."""

    def __init__(self, inner, stamp: Callable[[], float]) -> None:
        self.inner, self.stamp = inner, stamp
        self.serial = inner.serial

    def start(self):
        pass

    def read(self, timeout: float = 1.0):
        f = self.inner.read(timeout)
        return CameraFrame(f.image, self.stamp(), f.seq, f.camera_serial)

    def intrinsics(self):
        return self.inner.intrinsics()

    def close(self):
        pass


@dataclass
class Rig:
    cfg: Any  # the robot's YAML at RIG_CONTROL_HZ, real-time scheduling off
    world: Any  # the SimWorld with the board
    driver: Any  # the in-process arm stepping the physics per command (wall-clock sessions, --manual)
    camera: Any  # the scene's camera, rendering on demand, with sensor noise
    kin: Any
    joint_noise: float = 0.0
    seed: int = 0
    glitch: range = range(0)


def make_rig(scene: str, robot: str, cfg_update=None, image_noise: float = 0.0, joint_noise: float = 0.0, seed: int = 0,
             glitch: range = range(0)) -> Rig:
    """A `Rig` for a wizard run in `scene`; `cfg_update(cfg)` edits the YAML first."""
    from calibration.board import BoardSpec
    from drivers.mujoco_inprocess import MujocoInProcessDriver
    from runtime.config.load import load_robot_config
    from runtime.kinematics import ArmKinematics
    from runtime.sim_time.session import sim_time_rates
    from sim_mocks.charuco_in_scene import SimWorldCamera, charuco_world

    cfg = load_robot_config(robot).config
    board = BoardSpec.from_config(cfg.calibration.board)  # the printed board is the one the shipped YAML names
    if cfg_update is not None:
        cfg = cfg_update(cfg)
    cfg = cfg.model_copy(update={"rates": sim_time_rates(cfg.rates, RIG_CONTROL_HZ)})
    world = charuco_world(scene, board)
    driver = MujocoInProcessDriver(world, command_period=1.0 / RIG_CONTROL_HZ)
    driver.connect()
    camera = SimWorldCamera(world, noise_std=image_noise, seed=seed)
    kin = ArmKinematics.from_model(cfg.robot.model)
    return Rig(cfg, world, driver, camera, kin, joint_noise, seed, glitch)


def run_wizard(rig: Rig, out, options, camera=None, say: Callable[[str], None] = lambda s: None, procedure=None,
               sessions: list | None = None):
    """The wizard as the motion source of a ControlSession on simulated time: SimClock, the in-process arm stepped
    by one control period per tick (runtime/sim_time/session.py's ClockedDriver, with the rig's encoder noise),
    `camera` (default the rig's) stamped on the clock. Returns what the procedure returned (the wizard's
    WizardResult); its WizardError is raised again. `sessions` collects the built WizardSession."""
    from calibration.wizard_session import wizard_session
    from runtime.sim_time.clock import SimClock
    from runtime.sim_time.session import ClockedDriver, InlineGripper

    clock = SimClock(t0=rig.world.time)
    arm = ClockedDriver(rig.world, clock, 1.0 / rig.cfg.rates.control_hz)
    arm.connect()
    clock.tick_hooks.append(arm.advance)
    noisy = rig.joint_noise > 0 or len(rig.glitch) > 0
    driver = NoisyEncoders(arm, rig.joint_noise, rig.seed, rig.glitch) if noisy else arm
    cam = ClockStampedCamera(camera or rig.camera, lambda: arm.t_state)
    kw = {} if procedure is None else {"procedure": procedure}
    built = wizard_session(rig.cfg, camera=cam, kinematics=rig.kin, out_path=out, options=options, say=say,
                           connect_driver=lambda: driver,
                           make_gripper=lambda d: InlineGripper(d.gripper), clock=clock, **kw)
    if sessions is not None:
        sessions.append(built)
    with clock.member("control"):
        outcome = built.run()
    if built.agent.error is not None:
        raise built.agent.error
    assert built.agent.result is not None or procedure is not None, outcome
    return built.agent.result
