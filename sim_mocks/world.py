"""SimWorld: one task scene in MuJoCo, in process: position-controlled arm, gripper, objects and the fixed camera.

The mock controllers step it at 500 Hz - 1 kHz while cameras render it at 5-30 Hz from other threads, so every
access to `data` goes through `self.lock` (an RLock), and rendering holds it only while copying the state into the
renderer's scene (`update_scene`), not while drawing. Drawing runs on a render thread the world owns (a GL context
is current in one thread only), so `render` may be called from any thread; `close()` stops it.

Frames: poses are returned in the robot base frame (the table top is its z = 0 plane); the MuJoCo world has the
floor at z = 0 and the base at the table height. Camera poses follow OpenCV (x right, y down, z forward).

Offscreen rendering needs an OpenGL backend: this module sets MUJOCO_GL=egl unless the variable is already set;
import it before anything else imports mujoco (or export MUJOCO_GL yourself).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import math  # noqa: E402
import threading  # noqa: E402
import xml.etree.ElementTree as ET  # noqa: E402
from collections.abc import Callable  # noqa: E402
from concurrent.futures import ThreadPoolExecutor  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from runtime.contracts.devices import CameraIntrinsics  # noqa: E402
from runtime.robots.models import ARM_JOINT_NAMES, GRIPPER_JOINT_NAMES, arm_spec  # noqa: E402
from sim_mocks.scene_state import MjSceneState  # noqa: E402
from sim_mocks.scenes.assets import compile_mjcf  # noqa: E402
from sim_mocks.scenes.camera import MJ_TO_CV, camera_spec, intrinsics_matrix  # noqa: E402
from sim_mocks.scenes.compose import build_scene, build_scene_xml, default_base_pose  # noqa: E402
from sim_mocks.scenes.objects import sample_layout  # noqa: E402
from sim_mocks.scenes.registry import scene_spec  # noqa: E402

MODEL_SEED = 0
SETTLE_S = 0.3  # physics time run at reset so dropped objects come to rest


class SimWorld:
    """A named scene (`realman_table`, `franka_table`), deterministic from its seed."""

    def __init__(self, scene_name: str, seed: int = 0,
                 customize: Callable[[ET.Element], None] | None = None) -> None:
        """`customize(root)`, if given, edits the scene's MJCF tree before it is compiled (e.g. to mount a
        calibration board on the `hand` body)."""
        self.spec = scene_spec(scene_name)
        self.scene_name = scene_name
        self.arm = arm_spec(self.spec.arm_model)
        self.camera = camera_spec(self.spec.camera)
        self.camera_name = self.camera.name
        self._t_world_base = default_base_pose(self.spec)
        # One model for every seed: MuJoCo derives solver constants (e.g. dof_invweight0) from the model's qpos0,
        # so the model is always built with MODEL_SEED's layout and `reset(seed)` lays the objects out. That makes
        # SimWorld(scene, s) step exactly like SimWorld(scene, other).reset(s).
        if customize is None:
            xml = build_scene_xml(scene_name, MODEL_SEED, self._t_world_base)
        else:
            root = build_scene(scene_name, MODEL_SEED, self._t_world_base)
            customize(root)
            xml = ET.tostring(root, encoding="unicode")
        self.model = compile_mjcf(xml)  # a customized scene may name in-memory assets (the board's texture)
        self.data = mujoco.MjData(self.model)
        self.lock = threading.RLock()
        self._render_lock = threading.Lock()
        self._render_pool: ThreadPoolExecutor | None = None
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}  # touched only on the render thread

        m = self.model
        self._arm_qpos = np.array([m.jnt_qposadr[self._id(mujoco.mjtObj.mjOBJ_JOINT, n)] for n in ARM_JOINT_NAMES])
        self._arm_dof = np.array([m.jnt_dofadr[self._id(mujoco.mjtObj.mjOBJ_JOINT, n)] for n in ARM_JOINT_NAMES])
        self._finger_qpos = np.array(
            [m.jnt_qposadr[self._id(mujoco.mjtObj.mjOBJ_JOINT, n)] for n in GRIPPER_JOINT_NAMES])
        self._arm_act = np.array([self._id(mujoco.mjtObj.mjOBJ_ACTUATOR, f"actuator{i}") for i in range(1, 8)])
        self._gripper_act = self._id(mujoco.mjtObj.mjOBJ_ACTUATOR, "gripper")
        self._tcp_site = self._id(mujoco.mjtObj.mjOBJ_SITE, "tcp")
        self._cam_id = self._id(mujoco.mjtObj.mjOBJ_CAMERA, self.camera_name)
        self.q_min = m.actuator_ctrlrange[self._arm_act, 0].copy()
        self.q_max = m.actuator_ctrlrange[self._arm_act, 1].copy()
        self.objects = MjSceneState(self.model, self.data, self._t_world_base, self.spec.objects,
                                    ("left_finger", "right_finger"), self.lock)
        self.object_names: tuple[str, ...] = self.objects.object_names
        self.finger_bodies: tuple[str, ...] = self.objects.finger_bodies
        self.seed = seed
        self.reset(seed)

    def _id(self, kind: mujoco.mjtObj, name: str) -> int:
        i = mujoco.mj_name2id(self.model, kind, name)
        if i < 0:
            raise KeyError(f"scene {self.scene_name!r} has no {kind.name[6:].lower()} named {name!r}")
        return int(i)

    # ------------------------------------------------------------------------------------------------ lifecycle

    @property
    def timestep(self) -> float:
        return float(self.model.opt.timestep)

    @property
    def time(self) -> float:
        return float(self.data.time)

    def reset(self, seed: int | None = None, q: np.ndarray | None = None) -> None:
        """Objects laid out from `seed` (default: the current one), the arm at `q` (default: home), gripper open,
        then SETTLE_S of physics so the objects rest."""
        seed = self.seed if seed is None else int(seed)
        q = np.asarray(self.arm.home_q if q is None else q, dtype=float)
        layout = sample_layout(self.spec.objects, self.spec.region, seed)
        with self.lock:
            self.seed = seed
            mujoco.mj_resetData(self.model, self.data)
            self.objects.place_layout(layout)
            self._teleport(q)
            self.data.qpos[self._finger_qpos] = self.arm.gripper.stroke / 2
            self.data.ctrl[self._gripper_act] = 1.0
            mujoco.mj_forward(self.model, self.data)
            self.step(int(round(SETTLE_S / self.timestep)))
            self.data.time = 0.0

    def _teleport(self, q: np.ndarray) -> None:
        q = self._checked_q(q)
        self.data.qpos[self._arm_qpos] = q
        self.data.qvel[self._arm_dof] = 0.0
        self.data.ctrl[self._arm_act] = q

    def teleport_arm(self, q) -> None:
        """Put the arm at q (rad) at rest, with its targets at q (no physics in between)."""
        with self.lock:
            self._teleport(np.asarray(q, dtype=float))
            mujoco.mj_forward(self.model, self.data)

    def step(self, n: int = 1) -> None:
        """Advance the physics n steps of `timestep` seconds."""
        if n < 0:
            raise ValueError(f"cannot step a negative number of times ({n})")
        if n == 0:
            return
        with self.lock:
            mujoco.mj_step(self.model, self.data, nstep=int(n))

    # ------------------------------------------------------------------------------------------------- commands

    def _checked_q(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (7,):
            raise ValueError(f"joint targets must have shape (7,), got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError(f"joint targets must be finite, got {q}")
        return np.clip(q, self.q_min, self.q_max)

    def set_joint_targets(self, q) -> None:
        """Position targets for the 7 joints (rad), clipped to the vendor's joint ranges."""
        q = self._checked_q(q)
        with self.lock:
            self.data.ctrl[self._arm_act] = q

    def joint_targets(self) -> np.ndarray:
        with self.lock:
            return self.data.ctrl[self._arm_act].copy()

    def set_gripper(self, opening: float) -> None:
        """Normalized gripper target: 1 = fully open, 0 = closed (clipped to [0, 1])."""
        opening = float(opening)
        if not math.isfinite(opening):
            raise ValueError(f"gripper opening must be finite, got {opening}")
        with self.lock:
            self.data.ctrl[self._gripper_act] = min(1.0, max(0.0, opening))

    # ---------------------------------------------------------------------------------------------------- state

    def joint_positions(self) -> np.ndarray:
        with self.lock:
            return self.data.qpos[self._arm_qpos].copy()

    def joint_velocities(self) -> np.ndarray:
        with self.lock:
            return self.data.qvel[self._arm_dof].copy()

    def joint_torques(self) -> np.ndarray:
        """Actuator torques of the 7 joints (N m), what a controller would report as measured torque."""
        with self.lock:
            return self.data.actuator_force[self._arm_act].copy()

    def gripper_opening(self) -> float:
        """Measured normalized opening: finger separation / stroke."""
        with self.lock:
            return float(self.data.qpos[self._finger_qpos].sum() / self.arm.gripper.stroke)

    def gripper_width(self) -> float:
        """Measured finger separation, m."""
        with self.lock:
            return float(self.data.qpos[self._finger_qpos].sum())

    @property
    def base_pose_in_world(self) -> np.ndarray:
        return self._t_world_base.copy()

    def _in_base(self, pos: np.ndarray, mat: np.ndarray) -> np.ndarray:
        return self.objects.in_base(pos, mat)

    def tcp_pose(self) -> np.ndarray:
        """T_base_tcp, 4x4, from the current joint positions."""
        with self.lock:
            mujoco.mj_kinematics(self.model, self.data)
            return self._in_base(self.data.site_xpos[self._tcp_site], self.data.site_xmat[self._tcp_site])

    def object_poses(self) -> dict[str, np.ndarray]:
        """{object name: T_base_object} (object frame at its bottom centre, see sim_mocks/scenes/objects.py)."""
        return self.objects.object_poses()

    def set_object_pose(self, name: str, t_base_object: np.ndarray) -> None:
        """Move an object (at rest) to a pose in the base frame, e.g. to stage a test or a demonstration."""
        self.objects.set_object_pose(name, t_base_object)

    def object_speed(self, name: str) -> float:
        """Linear speed of an object, m/s."""
        return self.objects.object_speed(name)

    def contacts_between(self, body_a: str, body_b: str) -> int:
        """Number of active contacts between the geoms of two bodies."""
        return self.objects.contacts_between(body_a, body_b)

    # --------------------------------------------------------------------------------------------------- camera

    def camera_intrinsics(self, width: int | None = None, height: int | None = None) -> CameraIntrinsics:
        """Pinhole intrinsics of the scene camera rendered at width x height (default: its native resolution)."""
        w, h = width or self.camera.width, height or self.camera.height
        fovy = float(self.model.cam_fovy[self._cam_id])
        fx, fy, cx, cy = intrinsics_matrix(fovy, w, h)
        return CameraIntrinsics(width=w, height=h, fx=fx, fy=fy, cx=cx, cy=cy)

    def camera_pose_in_base(self) -> np.ndarray:
        """Ground truth T_base_camera, OpenCV convention (x right, y down, z forward)."""
        with self.lock:
            mujoco.mj_kinematics(self.model, self.data)
            mujoco.mj_camlight(self.model, self.data)
            t = self._in_base(self.data.cam_xpos[self._cam_id], self.data.cam_xmat[self._cam_id])
        t[:3, :3] = t[:3, :3] @ MJ_TO_CV
        return t

    def set_camera_pose_in_base(self, t_base_cam: np.ndarray) -> None:
        """Move the scene camera (OpenCV convention pose in the base frame), e.g. to a new viewpoint as the paper
        does before its Realman experiments. It stays there across `reset`."""
        t = np.asarray(t_base_cam, dtype=float)
        if t.shape != (4, 4) or not np.all(np.isfinite(t)):
            raise ValueError("camera pose must be a finite 4x4 matrix")
        t_w = self._t_world_base @ t
        r_mj = t_w[:3, :3] @ MJ_TO_CV
        with self.lock:
            self.model.cam_pos[self._cam_id] = t_w[:3, 3]
            mujoco.mju_mat2Quat(self.model.cam_quat[self._cam_id], r_mj.ravel())

    def _render_job(self, camera: str, width: int, height: int) -> np.ndarray:
        """Runs on the render thread, which owns every renderer (and so its GL context)."""
        renderer = self._renderers.get((width, height))
        if renderer is None:
            renderer = self._renderers[(width, height)] = mujoco.Renderer(self.model, height=height, width=width)
        with self.lock:
            renderer.update_scene(self.data, camera=camera)
        return renderer.render().copy()

    def render(self, camera: str | None = None, width: int | None = None, height: int | None = None) -> np.ndarray:
        """An RGB image (H x W x 3 uint8) from `camera` (default: the scene camera) at width x height (default:
        the camera's resolution). Any size renders natively with the camera's vertical field of view.

        Callable from any thread: the drawing happens on one render thread owned by this world, because an
        OpenGL (EGL) context can only be current in one thread; the physics lock is held only while the state
        is copied into the renderer's scene."""
        w, h = int(width or self.camera.width), int(height or self.camera.height)
        if w <= 0 or h <= 0:
            raise ValueError(f"image size must be positive, got {w} x {h}")
        with self._render_lock:
            if self._render_pool is None:
                self._render_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"{self.scene_name}-render")
            pool = self._render_pool
        return pool.submit(self._render_job, camera or self.camera_name, w, h).result()

    def _close_renderers(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()

    def close(self) -> None:
        """Free the renderers and stop the render thread. Safe to call twice."""
        with self._render_lock:
            pool, self._render_pool = self._render_pool, None
        if pool is not None:
            pool.submit(self._close_renderers).result()
            pool.shutdown(wait=True)

    def __enter__(self) -> "SimWorld":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
