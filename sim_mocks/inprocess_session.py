"""A cogact-run session over in-process parts, for fast runtime tests and `cogact-bench runtime`.

Same ControlSession, MotionController, ensembler, PolicyWorker, ZenohPolicyClient and PolicyServer as cogact-run;
only the arm and camera are in-process (MujocoInProcessDriver restamped on the monotonic clock, MujocoCamera) so a
test can freeze the camera or kill the policy server at a chosen moment. The shipped sim profiles' full path (mock
controller / franky-sim processes) is covered by tests/test_end_to_end.py.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np

from drivers.cameras.mujoco_camera import MujocoCamera
from drivers.mujoco_inprocess import MujocoInProcessDriver
from sim_mocks.scripted_expert import ScriptedPolicy
from policy.transport.client import ZenohPolicyClient
from policy.transport.server import PolicyServer
from runtime.config import load_robot_config
from runtime.config.schema import CameraConfig, MujocoDriver
from runtime.contracts import JointState
from runtime.gripper import GripperCommander
from runtime.limits import RobotLimits
from runtime.motion.frames import ActionFrame
from runtime.session import ControlSession
from runtime.stack import SessionParts, build_session_parts
from runtime.zenoh_session import free_tcp_port, open_session
from sim_mocks.sim_state import SimState
from sim_mocks.tasks import TaskChecker
from sim_mocks.world import SimWorld

CONTROL_HZ = 250.0  # 4 ms = 2 MuJoCo steps per command; the YAML range is 100-1000 Hz


class MonotonicDriver(MujocoInProcessDriver):
    """The in-process arm with states stamped on the monotonic clock, as a real driver stamps them."""

    def read_state(self) -> JointState:
        s = super().read_state()
        return JointState(s.q, s.dq, time.monotonic(), s.gripper)


class FaultyPolicy:
    """Wraps a policy; a test can make it slow or make it return non-finite actions."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.model_id = inner.model_id
        self.action_frame = inner.action_frame
        self.unnorm_keys = inner.unnorm_keys
        self.delay_s = 0.0
        self.nan = False

    def predict(self, image, instruction, unnorm_key=None):
        if self.delay_s:
            time.sleep(self.delay_s)
        actions, normalized = self.inner.predict_at(image, instruction, unnorm_key, time.monotonic())
        if self.nan:
            actions = np.full_like(actions, np.nan)
        return actions, normalized


@dataclass
class Harness:
    robot: str
    world: SimWorld
    driver: MonotonicDriver
    session: ControlSession
    parts: SessionParts
    policy: FaultyPolicy
    endpoint: str
    instruction: str
    _server_session: object = None
    server: PolicyServer | None = None
    closers: list = field(default_factory=list)

    def start_server(self) -> None:
        self._server_session = open_session(listen=[self.endpoint])
        self.server = PolicyServer(self.policy, self._server_session)

    def kill_server(self) -> None:
        if self.server is not None:
            self.server.close()
            self._server_session.close()
            self.server = None

    def run_in_background(self) -> threading.Thread:
        out = {}
        th = threading.Thread(target=lambda: out.setdefault("outcome", self.session.run()), daemon=True)
        th.outcome = out
        th.start()
        return th

    def close(self) -> None:
        self.kill_server()
        for c in reversed(self.closers):
            c()

    def check_command_stream(self) -> list[str]:
        """Limit violations in everything the driver was sent: finite, hard joint range, velocity, acceleration, and
        the jerk between consecutive commands at CONTROL_HZ within 5 % (RobotLimits.command_violations)."""
        cmds = self.driver.commands
        return RobotLimits.from_config(self.parts.cfg).command_violations(
            np.array([c.q for c in cmds]), np.array([c.dq for c in cmds]), np.array([c.ddq for c in cmds]),
            dt=1.0 / CONTROL_HZ, jerk_rel_tol=0.05)


def build_harness(robot: str = "franka_sim", instruction: str = "put the red block on the blue plate",
                  seed: int = 0, duration_s: float = 60.0, camera_fps: float = 10.0) -> Harness:
    """The `robot` sim profile's config with the arm and camera in process, a scripted policy behind a real zenoh
    PolicyServer on a free loopback port, and the task checker on the sim's ground truth."""
    loaded = load_robot_config(robot)
    base = loaded.config
    scene = base.sim.scene
    cfg = base.model_copy(update={
        "driver": MujocoDriver(type="mujoco", scene=scene, command_period_s=1.0 / CONTROL_HZ),
        "cameras": [CameraConfig(name="main", type="mujoco", width=224, height=224, fps=camera_fps)],
        "rates": base.rates.model_copy(update={"control_hz": CONTROL_HZ}),
    })
    world = SimWorld(cfg.driver.scene, seed)
    closers = [world.close]
    driver = MonotonicDriver(world, command_period=cfg.driver.command_period_s, record=True)
    driver.connect()
    camera = MujocoCamera(world, 224, 224, fps=camera_fps)
    camera.start()
    closers.append(camera.close)
    t_base_cam = world.camera_pose_in_base() if cfg.policy.action_frame == "camera" else None

    checker = TaskChecker(world, instruction)

    def observe() -> SimState:  # what the sim processes publish on their state key, verdict included
        with world.lock:
            return SimState(t=time.monotonic(), objects=world.object_poses(), tcp=world.tcp_pose(),
                            gripper=world.gripper_opening(), q=world.joint_positions(),
                            extra={"success": {instruction: checker.success()}})

    frame = ActionFrame(cfg.policy.action_frame, cfg.policy.rotation, t_base_cam)
    policy = FaultyPolicy(ScriptedPolicy(observe, frame, cfg.rates.policy_period_s, model_id="scripted-inprocess"))
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    h = Harness(robot, world, driver, None, None, policy, endpoint, instruction, closers=closers)  # type: ignore[arg-type]
    h.start_server()
    client = ZenohPolicyClient(connect=[endpoint], timeout=cfg.policy.request_timeout_s)
    closers.append(client.close)

    def task() -> tuple[bool, str]:
        st = checker.status()
        return st.success, st.detail

    def make_gripper(d: MonotonicDriver) -> GripperCommander:
        gripper = GripperCommander(d.gripper, lambda e: None)
        closers.append(gripper.close)
        return gripper

    parts = build_session_parts(cfg, camera=camera, client=client, instruction=instruction, t_base_cam=t_base_cam,
                                connect_driver=lambda: driver, make_gripper=make_gripper, task_checker=task)
    h.parts = parts
    h.session = ControlSession(parts, duration_s=duration_s)
    return h
