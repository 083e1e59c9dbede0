"""A ChArUco board on the arm in a MuJoCo scene, for calibrating by rendering.

`add_charuco_board(root, spec, T_parent_board)` inserts, into an MJCF tree built from xml.etree pieces
(sim_mocks/scenes), a body named `charuco_board` under the `hand` body whose frame IS the board frame
(calibration/board.py: origin at the top-left outer corner, x along columns, y along rows, z into the board), and
in it a thin visual-only box textured with the board image at true scale. The image is an in-memory asset
(sim_mocks/scenes/assets.py): scenes with the board compile through `compile_mjcf`, and nothing lands on disk.

Texture mapping (checked by rendering and PnP: tests/calibration/test_wizard_sim.py, test_franka_sim_board.py): on a box's +z face
MuJoCo lays a 2d texture with image x along +x and image y along -y of the geom, so the board frame sits in the
geom frame at (-w/2, +h/2, +thickness/2) with axes diag(1, -1, -1).

`facing_mount` picks T_parent_board so that the board faces a given camera at a given arm pose (the calibration
start pose), `mount_facing_camera` does it from a compiled model (any MJCF: our SimWorld scenes, franky-sim's, see
sim_mocks/franka_sim/scene.py), `true_T_tcp_board` reads the ground truth back from the compiled model.
`charuco_world` builds a SimWorld with the board (through SimWorld's `customize` hook); `eye_in_hand_world` instead
puts a camera on the hand and the board on the table (truth: `true_T_tcp_cam`). `SimWorldCamera` is a
runtime.contracts.devices.Camera rendering either camera on demand, with optional Gaussian sensor noise.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported (offscreen rendering, as sim_mocks/world.py)

import hashlib
import xml.etree.ElementTree as ET

import cv2  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from calibration.board import BoardError, BoardSpec, board_image
from calibration.transforms import inv_T, make_T
from runtime.contracts import CameraFrame
from runtime.contracts.devices import CameraIntrinsics
from sim_mocks.scenes import assets as mjcf_assets
from sim_mocks.scenes.camera import MJ_TO_CV, intrinsics_matrix
from sim_mocks.scenes.compose import default_base_pose
from sim_mocks.scenes.frames import fmt, pos_quat_attrs
from sim_mocks.scenes.registry import scene_spec
from sim_mocks.world import SimWorld

BOARD_BODY = "charuco_board"
THICKNESS_M = 0.004
TEXTURE_PX_PER_M = 4000.0


def geom_in_board(spec: BoardSpec, thickness: float = THICKNESS_M) -> np.ndarray:
    """T_board_geom: the textured box's pose in the board frame."""
    w, h = spec.size_m
    T_geom_board = make_T(np.diag([1.0, -1.0, -1.0]), [-w / 2.0, h / 2.0, thickness / 2.0])
    return inv_T(T_geom_board)


def board_texture_asset(spec: BoardSpec, px_per_m: float = TEXTURE_PX_PER_M) -> str:
    """The board image as an in-memory PNG asset (sim_mocks/scenes/assets.py), named by its parameters, for an MJCF
    <texture file=NAME>: nothing is written to disk."""
    key = hashlib.sha1(repr((spec.to_dict(), px_per_m)).encode()).hexdigest()[:12]
    name = f"charuco_{key}.png"
    if mjcf_assets.registered(name):  # the name is the parameters: the image is made once per process
        return name
    ok, png = cv2.imencode(".png", board_image(spec, px_per_m))
    if not ok:
        raise ValueError(f"could not encode the board image of {spec}")
    return mjcf_assets.register(name, png.tobytes())


def add_charuco_board(
    root: ET.Element,
    spec: BoardSpec,
    T_parent_board: np.ndarray,
    parent_body: str = "hand",
    px_per_m: float = TEXTURE_PX_PER_M,
) -> ET.Element:
    """Insert the board body under `parent_body` (default: the gripper's `hand`, rigid on the flange;
    "world" puts it in the worldbody, fixed, for eye-in-hand calibration)."""
    parent = root.find("worldbody") if parent_body == "world" else root.find(f".//body[@name='{parent_body}']")
    if parent is None:
        raise ValueError(f"no body named {parent_body!r} in the scene to mount the ChArUco board on")
    if root.find(f".//body[@name='{BOARD_BODY}']") is not None:
        raise ValueError("the scene already has a ChArUco board")
    asset = root.find("asset")
    if asset is None:
        asset = ET.SubElement(root, "asset")
    ET.SubElement(asset, "texture", name="charuco_tex", type="2d", file=board_texture_asset(spec, px_per_m))
    ET.SubElement(asset, "material", name="charuco_mat", texture="charuco_tex", specular="0", shininess="0",
                  reflectance="0", rgba="1 1 1 1")
    body = ET.SubElement(parent, "body", name=BOARD_BODY, **pos_quat_attrs(np.asarray(T_parent_board, float)))
    ET.SubElement(body, "inertial", pos=fmt(spec.center_m), mass="0.05", diaginertia="1e-4 1e-4 1e-4")
    w, h = spec.size_m
    ET.SubElement(body, "geom", name="charuco_geom", type="box", size=fmt([w / 2.0, h / 2.0, THICKNESS_M / 2.0]),
                  material="charuco_mat", contype="0", conaffinity="0", group="1", density="0",
                  **pos_quat_attrs(geom_in_board(spec)))
    return body


def facing_mount(T_base_tcp: np.ndarray, T_base_cam: np.ndarray, spec: BoardSpec, standoff_m: float = 0.06,
                 T_tcp_parent: np.ndarray | None = None) -> np.ndarray:
    """T_parent_board so that, at arm pose T_base_tcp, the board is centred `standoff_m` in front of the TCP towards
    the camera with its face square to the camera (board axes = camera axes, OpenCV convention)."""
    T_tcp_parent = np.eye(4) if T_tcp_parent is None else T_tcp_parent
    p_tcp = T_base_tcp[:3, 3]
    to_cam = T_base_cam[:3, 3] - p_tcp
    centre = p_tcp + standoff_m * to_cam / np.linalg.norm(to_cam)
    R = T_base_cam[:3, :3]
    T_base_board = make_T(R, centre - R @ spec.center_m)
    return inv_T(T_tcp_parent) @ inv_T(T_base_tcp) @ T_base_board


def mount_facing_camera(model: mujoco.MjModel, data: mujoco.MjData, spec: BoardSpec, T_world_tcp: np.ndarray,
                        camera: str, parent_body: str = "hand", standoff_m: float = 0.16) -> np.ndarray:
    """T_parent_board facing the MuJoCo camera `camera` at the arm pose in `data` (mj_kinematics and mj_camlight
    done), for a scene in which the TCP is at T_world_tcp and the board hangs on `parent_body`."""
    T_world_cam = camera_pose(model, data, camera)
    T_tcp_parent = inv_T(T_world_tcp) @ _body_pose(model, data, parent_body)
    return facing_mount(T_world_tcp, T_world_cam, spec, standoff_m, T_tcp_parent)


def camera_pose(model: mujoco.MjModel, data: mujoco.MjData, camera: str) -> np.ndarray:
    """T_world_camera of a MuJoCo camera in OpenCV axes (x right, y down, z forward; needs mj_camlight)."""
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if i < 0:
        raise KeyError(f"no camera {camera!r}")
    return make_T(data.cam_xmat[i].reshape(3, 3) @ MJ_TO_CV, data.cam_xpos[i])


def board_argument(text: str) -> BoardSpec:
    """argparse type of the simulators' --charuco-board JSON option (BoardSpec.to_dict's keys; the dictionary may
    be left out: BoardSpec's default)."""
    import argparse
    import dataclasses
    import json

    try:
        d = json.loads(text)
        if not isinstance(d, dict):
            raise ValueError("not a JSON object")
        dictionary = next(f.default for f in dataclasses.fields(BoardSpec) if f.name == "dictionary")
        return BoardSpec.from_dict({"dictionary": dictionary, **d})
    except KeyError as e:
        raise argparse.ArgumentTypeError(f"--charuco-board {text!r}: no {e.args[0]!r}") from None
    except (ValueError, TypeError, BoardError) as e:
        raise argparse.ArgumentTypeError(f"--charuco-board {text!r}: {e}") from None


BOARD_ARGUMENT_HELP = ("mount this ChArUco board rigidly on the hand, facing the camera at home, for cogact-calibrate "
                       "(calibration/board.py's BoardSpec.to_dict as JSON, e.g. "
                       '\'{"cols": 7, "rows": 5, "square_m": 0.035, "marker_m": 0.026, '
                       '"dictionary": "DICT_5X5_100"}\')')


def _site_pose(model: mujoco.MjModel, data: mujoco.MjData, name: str) -> np.ndarray:
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)
    if i < 0:
        raise KeyError(f"no site {name!r}")
    return make_T(data.site_xmat[i].reshape(3, 3), data.site_xpos[i])


def _body_pose(model: mujoco.MjModel, data: mujoco.MjData, name: str) -> np.ndarray:
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
    if i < 0:
        raise KeyError(f"no body {name!r}")
    return make_T(data.xmat[i].reshape(3, 3), data.xpos[i])


def true_T_tcp_board(model: mujoco.MjModel, data: mujoco.MjData, tcp_site: str = "tcp") -> np.ndarray:
    """Ground truth T_tcp_board of the compiled scene (needs mj_forward / mj_kinematics to have run)."""
    return inv_T(_site_pose(model, data, tcp_site)) @ _body_pose(model, data, BOARD_BODY)


def true_T_world_board(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    return _body_pose(model, data, BOARD_BODY)


# ------------------------------------------------------------------------------------------- a scene with the board
def board_mount_for_world(world, spec: BoardSpec, q: np.ndarray | None = None, standoff_m: float = 0.16) -> np.ndarray:
    """T_hand_board that faces the world's camera at joint pose q (default: the arm's home pose), read from the
    compiled scene (camera_pose_in_base, the TCP site and the hand body)."""
    q = np.asarray(world.arm.home_q if q is None else q, float)
    world.teleport_arm(q)  # mj_forward: kinematics and camera poses
    m, d = world.model, world.data
    return mount_facing_camera(m, d, spec, _site_pose(m, d, "tcp"), world.camera_name, "hand", standoff_m)


def charuco_world(scene_name: str, spec: BoardSpec, seed: int = 0, T_hand_board: np.ndarray | None = None):
    """A SimWorld of `scene_name` with the board on the hand (default mount: facing the camera at home)."""
    if T_hand_board is None:
        plain = SimWorld(scene_name, seed)
        T_hand_board = board_mount_for_world(plain, spec)
        plain.close()
    return SimWorld(scene_name, seed, customize=lambda root: add_charuco_board(root, spec, T_hand_board))


# ------------------------------------------------------------------------------------------- eye-in-hand variant
WRIST_CAMERA = "wrist_cam"


def add_wrist_camera(root: ET.Element, T_hand_cam: np.ndarray, fovy_deg: float = 60.0,
                     name: str = WRIST_CAMERA) -> None:
    """A camera rigid on the `hand` body; T_hand_cam in OpenCV axes (z forward), converted to MuJoCo's (-z)."""
    hand = root.find(".//body[@name='hand']")
    if hand is None:
        raise ValueError("no body named 'hand' to mount the wrist camera on")
    R_mj = T_hand_cam[:3, :3] @ MJ_TO_CV
    ET.SubElement(hand, "camera", name=name, mode="fixed", pos=fmt(T_hand_cam[:3, 3]),
                  xyaxes=fmt(np.concatenate([R_mj[:, 0], R_mj[:, 1]])), fovy=f"{fovy_deg:g}")


def eye_in_hand_world(scene_name: str, spec: BoardSpec, T_hand_cam: np.ndarray, board_centre_base: np.ndarray,
                      seed: int = 0, fovy_deg: float = 60.0):
    """A SimWorld with a wrist camera on the hand and the board lying face up on the table (board z down) with its
    centre at `board_centre_base`. Truth: `true_T_tcp_cam(world)`; the board pose is `true_T_world_board`."""
    T_world_base = default_base_pose(scene_spec(scene_name))
    flip = np.diag([1.0, -1.0, -1.0])  # board x along base x, y along -y, z down into the table
    c = np.asarray(board_centre_base, float)
    T_base_board = make_T(flip, c - flip @ spec.center_m)

    def customize(root: ET.Element) -> None:
        add_charuco_board(root, spec, T_world_base @ T_base_board, parent_body="world")
        add_wrist_camera(root, T_hand_cam, fovy_deg)

    return SimWorld(scene_name, seed, customize=customize)


def true_T_tcp_cam(world, name: str = WRIST_CAMERA) -> np.ndarray:
    """Ground truth T_tcp_cam (OpenCV axes) of the wrist camera at the world's current state."""
    m, d = world.model, world.data
    with world.lock:
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        return inv_T(_site_pose(m, d, "tcp")) @ camera_pose(m, d, name)


class SimWorldCamera:
    """A `runtime.contracts.devices.Camera` over a SimWorld's fixed camera, rendering on demand, with optional sensor noise
    (Gaussian on every pixel and channel, sigma in grey levels) as a real sensor would add."""

    def __init__(self, world, noise_std: float = 0.0, seed: int = 0, serial: str | None = None,
                 camera: str | None = None, fovy_deg: float | None = None) -> None:
        self.world = world
        self.camera = camera  # None: the scene's fixed camera; else a camera name (with its fovy_deg)
        self.fovy_deg = fovy_deg
        self.noise_std = float(noise_std)
        self.rng = np.random.default_rng(seed)
        # the serial the sim profiles' camera streams carry (scene:camera), so a calibration made here matches them
        self.serial = serial if serial is not None else f"{world.scene_name}:{camera or world.camera_name}"
        self._seq = 0

    def start(self) -> None:
        pass

    def read(self, timeout: float = 1.0):
        img = self.world.render(camera=self.camera)
        if self.noise_std > 0:
            noisy = img.astype(np.float32) + self.rng.normal(0.0, self.noise_std, img.shape).astype(np.float32)
            img = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        self._seq += 1
        return CameraFrame(img, self.world.time, self._seq, self.serial)

    def intrinsics(self):
        if self.camera is None:
            return self.world.camera_intrinsics()

        w, h = self.world.camera.width, self.world.camera.height
        fx, fy, cx, cy = intrinsics_matrix(self.fovy_deg, w, h)
        return CameraIntrinsics(w, h, fx, fy, cx, cy)

    def close(self) -> None:
        pass
