"""Helpers for the calibration tests in MuJoCo: a scene with the board on the hand, the in-process driver,
noisy joint encoders, a camera that can hide the board, and the wizard wired to the physics clock."""

from __future__ import annotations

import numpy as np

from runtime.contracts import JointState
from runtime.contracts.devices import RobotDriver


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

    def step_idle(self):
        self.inner.step_idle()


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
        from runtime.contracts import CameraFrame

        f = self.inner.read(timeout)
        self.reads += 1
        if self.reads in self.hidden:
            return CameraFrame(np.full_like(f.image, 90), f.t, f.seq, f.camera_serial)
        return f

    def intrinsics(self):
        return self.inner.intrinsics()

    def close(self):
        pass


def make_rig(scene: str, robot: str, cfg_update=None, image_noise: float = 0.0, joint_noise: float = 0.0, seed: int = 0,
             glitch: range = range(0)):
    """(cfg, world, driver, camera, kinematics, clock) for a wizard run in `scene`."""
    from calibration.board import BoardSpec
    from calibration.wizard import SimulationClock
    from drivers.mujoco_inprocess import MujocoInProcessDriver
    from runtime.config.load import load_robot_config
    from runtime.kinematics import ArmKinematics
    from sim_mocks.charuco_in_scene import SimWorldCamera, charuco_world

    cfg = load_robot_config(robot).config
    board = BoardSpec.from_config(cfg.calibration.board)  # the printed board is the one the shipped YAML names
    if cfg_update is not None:
        cfg = cfg_update(cfg)
    world = charuco_world(scene, board)
    driver = MujocoInProcessDriver(world, command_period=0.01)
    driver.connect()
    if joint_noise > 0 or len(glitch):
        driver = NoisyEncoders(driver, joint_noise, seed, glitch)
    camera = SimWorldCamera(world, noise_std=image_noise, seed=seed)
    kin = ArmKinematics.from_model(cfg.robot.model)
    clock = SimulationClock(lambda: world.time, driver.step_idle)
    return cfg, world, driver, camera, kin, clock
