"""The franka_table task scene inside franky-sim's MuJoCo simulator.

franky-sim builds its own MJCF tree (a ground plane at world z = 0, lights, one FR3 per `add_robot`) and compiles it
in `start()`; before that, `sim.scene` is an editable xml.etree tree. We put the FR3 on the table: its base at world
(0, 0, table height), unrotated, so the table top is the plane z = 0 of the robot base frame (the frame franky's
O_T_EE and our runtime/kinematics.py share), then add the composable scene pieces of sim_mocks/scenes (table, seeded
objects, the Kinect-like camera to the arm's right, lights) for that base pose. franky-sim's own three lights are
removed so the scene is lit as in our other scenes, and the arm and floor are drawn as in the in-process scene
(sim_mocks/franka_sim/inprocess_look.py): the policy sees the same pixels in real time as in its demonstrations.

TCP: franky-sim's MJCF has no TCP site. The Franka Hand body sits on the flange rotated -45 deg about z; the TCP is
0.1034 m along the hand's z (Franka's hand_tcp, the same offset libfranka's F_T_EE reports), so
T_world_tcp = T_world_hand Trans(0, 0, 0.1034).

Joint servo: franky-sim's joint position controller is tau = kp (q_c - q) - kv dq + coriolis (+ gravity) with
kv / kp = 0.1 s, so a joint moving at dq lags its command by 0.1 s * dq (0.05 rad at 0.5 rad/s), far more than a
real FR3, whose joint controller follows libfranka's q_c within a fraction of a milliradian. `FeedForwardFrankaRobot`
adds the velocity feed-forward a real servo has: with dq_c = (q_c - q_c_prev) / dt (libfranka's q_c is jerk-limited,
so the difference is clean), kp (q_c - q) + kv (dq_c - dq) = kp ((q_c + (kv / kp) dq_c) - q) - kv dq, i.e. franky-sim's
own controller evaluated at the shifted set-point q_c + (kv / kp) dq_c.

Calibration board (`charuco_board=`, python -m sim_mocks.franka_sim --charuco-board): the board of
sim_mocks/charuco_in_scene.py rigid on the hand body, placed from the scene compiled once with the arm at its
initial pose so that it faces the scene camera there (mount_facing_camera), as the RM75's board in our own scenes.
It is visual only (no contacts) and weighs 50 g, a load franky-sim's gravity model does not know: ~1e-4 rad of sag
under its joint gains, which the calibration sees through the measured joint angles like any other pose.

Wrist damping: franky-sim applies kv dq as an explicit torque (qfrc_applied), which is stable only while
kv dt / I < 2. Its default kv = 200 on the wrist joints, with joint 7's inertia ~0.085 kg m^2 (mostly the 0.074
armature), gives 2.35: a sustained 500 Hz oscillation of ~0.08 rad/s after every motion. `WRIST_STABLE_KV` uses
kv = 100 on joints 5-7 (ratio ~1.2, still over-damped: critical damping is ~2 sqrt(kp I) = 26).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import mujoco
import numpy as np
from franky_sim.mujoco_simulator import FrankaMujocoRobot, MujocoSimulator

from calibration.board import BoardSpec
from runtime.robots.models import arm_spec
from sim_mocks.charuco_in_scene import add_charuco_board, camera_pose, mount_facing_camera
from sim_mocks.franka_sim.inprocess_look import wear_inprocess_look
from sim_mocks.scenes.assets import compile_mjcf
from sim_mocks.scenes.camera import camera_spec
from sim_mocks.scenes.compose import add_scene_pieces
from sim_mocks.scenes.frames import pose
from sim_mocks.scenes.registry import SceneSpec, scene_spec

ROBOT_PREFIX = "robot0_"  # franky-sim names the bodies of its first robot robot0_<name>
FINGER_BODIES = (f"{ROBOT_PREFIX}left_finger", f"{ROBOT_PREFIX}right_finger")
HAND_BODY = f"{ROBOT_PREFIX}hand"
HAND_TCP_Z = 0.1034  # m, flange/hand -> TCP along the hand's z axis (Franka Hand)
HAND_MAX_WIDTH = 0.08  # m
FRANKY_SIM_KP = (4500.0, 4500.0, 3500.0, 3500.0, 2000.0, 2000.0, 2000.0)
WRIST_STABLE_KV = (450.0, 450.0, 350.0, 350.0, 100.0, 100.0, 100.0)
FRANKY_SIM_LIGHTS = ("key_light", "fill_light", "rim_light")  # franky-sim's own lights, replaced by the scene's


class FeedForwardFrankaRobot(FrankaMujocoRobot):
    """franky-sim's MuJoCo FR3 with velocity feed-forward in its joint position controller (see module doc)."""

    CONTROL_DT = 0.001  # franky-sim steps (and receives q_c) at 1 kHz

    def _joint_position_control(self, target_q: np.ndarray) -> None:
        target_q = np.asarray(target_q, dtype=float)
        ticks = getattr(self, "_ticks", 0)
        prev = getattr(self, "_prev_target_q", None)
        # difference only consecutive position set-points (not across a velocity or torque phase)
        consecutive = prev is not None and getattr(self, "_prev_tick", -2) == ticks - 1
        dq_c = (target_q - prev) / self.CONTROL_DT if consecutive else np.zeros(7)
        self._prev_target_q, self._prev_tick = target_q.copy(), ticks
        super()._joint_position_control(target_q + (self.kv / self.kp) * dq_c)

    def _post_step(self) -> None:
        super()._post_step()
        self._ticks = getattr(self, "_ticks", 0) + 1


@dataclass
class FrankaScene:
    """A franky-sim simulator holding the franka_table scene (not yet started)."""

    sim: MujocoSimulator
    robot: FrankaMujocoRobot
    spec: SceneSpec
    t_world_base: np.ndarray
    object_names: list[str]


def build_franka_scene(scene: str = "franka_table", seed: int = 0, initial_q=None,
                       initial_hand_width: float = HAND_MAX_WIDTH, velocity_feedforward: bool = True,
                       charuco_board: BoardSpec | None = None) -> FrankaScene:
    """Create franky-sim's MujocoSimulator with the FR3 on the table and the task pieces added (call `sim.init()`
    / the SimulationServer to start it); with `charuco_board`, that board on the hand facing the camera."""
    spec = scene_spec(scene)
    if spec.arm_model not in ("fr3", "panda"):
        raise ValueError(f"scene {scene!r} is for the {spec.arm_model}; franky-sim simulates a Franka arm")
    q0 = tuple(float(v) for v in (arm_spec(spec.arm_model).home_q if initial_q is None else initial_q))
    if len(q0) != 7:
        raise ValueError(f"initial_q needs 7 joint angles, got {len(q0)}")
    t_world_base = pose((0.0, 0.0, spec.table.height))
    sim = MujocoSimulator()
    robot = sim.add_robot(initial_q=q0, initial_hand_width=float(initial_hand_width), kp=FRANKY_SIM_KP,
                          kv=WRIST_STABLE_KV,
                          position=tuple(float(v) for v in t_world_base[:3, 3]))
    if velocity_feedforward:
        robot.__class__ = FeedForwardFrankaRobot  # same object and state, one overridden control method
    for light in list(sim.worldbody.findall("light")):
        if light.get("name") in FRANKY_SIM_LIGHTS:
            sim.worldbody.remove(light)
    names = add_scene_pieces(sim.scene, scene, seed, base_pose=t_world_base, floor=False)
    # drawn as the in-process scene the policy's demonstrations were rendered in (our FR3's geoms instead of
    # franky-sim's meshes, our floor's colour, shadows): ~34 ms of CPU per 640x576 frame on EGL/CPU, where
    # franky-sim's own meshes and quality (4096 shadow maps, 8x MSAA) cost ~0.8 s
    wear_inprocess_look(sim.scene, ROBOT_PREFIX, spec.arm_model)
    fs = FrankaScene(sim=sim, robot=robot, spec=spec, t_world_base=t_world_base, object_names=names)
    if charuco_board is not None:
        mount_charuco_board(fs, charuco_board)
    return fs


def compile_at_start(fs: FrankaScene) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """The scene as it stands, compiled, with the arm at its initial q (where franky-sim starts it); kinematics
    and camera poses computed."""
    model = compile_mjcf(ET.tostring(fs.sim.scene, encoding="unicode"))
    data = mujoco.MjData(model)
    for i, q in enumerate(fs.robot.initial_q, start=1):
        joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{ROBOT_PREFIX}fr3_joint{i}")
        if joint < 0:
            raise KeyError(f"franky-sim model has no joint {ROBOT_PREFIX}fr3_joint{i}")
        data.qpos[model.jnt_qposadr[joint]] = q
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)
    return model, data


def camera_in_base(fs: FrankaScene, model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """T_base_camera (OpenCV axes) of the scene camera in a compiled model of the scene (see compile_at_start)."""
    return np.linalg.inv(fs.t_world_base) @ camera_pose(model, data, camera_spec(fs.spec.camera).name)


def mount_charuco_board(fs: FrankaScene, board: BoardSpec, standoff_m: float = 0.16) -> np.ndarray:
    """Add `board` to the hand, centred `standoff_m` from the TCP towards the scene camera and square to it with
    the arm at its initial pose; returns T_hand_board."""
    model, data = compile_at_start(fs)
    camera = camera_spec(fs.spec.camera).name
    T_hand_board = mount_facing_camera(model, data, board, tcp_in_world(model, data), camera, HAND_BODY, standoff_m)
    add_charuco_board(fs.sim.scene, board, T_hand_board, parent_body=HAND_BODY)
    return T_hand_board


def tcp_in_world(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """T_world_tcp of the simulated hand (needs up-to-date kinematics in `data`)."""
    hand = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, HAND_BODY)
    if hand < 0:
        raise KeyError(f"franky-sim model has no body {HAND_BODY!r}")
    t = np.eye(4)
    t[:3, :3] = data.xmat[hand].reshape(3, 3)
    t[:3, 3] = data.xpos[hand] + t[:3, :3] @ np.array([0.0, 0.0, HAND_TCP_Z])
    return t
