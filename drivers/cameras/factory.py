"""Build the Camera a robot YAML's `cameras[i]` entry names."""

from __future__ import annotations

from runtime.config.schema import CameraConfig
from runtime.contracts.devices import Camera, CameraIntrinsics, DriverError


def yaml_intrinsics(cfg: CameraConfig) -> CameraIntrinsics | None:
    i = cfg.intrinsics
    if i is None:
        return None
    return CameraIntrinsics(cfg.width, cfg.height, i.fx, i.fy, i.cx, i.cy, tuple(i.distortion))


def make_camera(cfg: CameraConfig, zenoh_session=None, sim_world=None) -> Camera:
    """A camera for `cfg`. SDK-backed types import their SDK only here, failing with an install hint."""
    if cfg.type == "network":
        from drivers.cameras.network import NetworkCamera  # zenoh: only for this camera type

        if zenoh_session is None:
            raise DriverError(f"camera {cfg.name!r}: a network camera needs a zenoh session")
        if not cfg.source:
            raise DriverError(f"camera {cfg.name!r}: cameras[].source must name the zenoh key of the frames")
        return NetworkCamera(zenoh_session, cfg.source, yaml_intrinsics(cfg))
    if cfg.type == "realsense":
        from drivers.cameras.realsense import RealSenseCamera  # its SDK: only for this camera type

        return RealSenseCamera(cfg.width, cfg.height, cfg.fps, cfg.serial)
    if cfg.type == "kinect":
        from drivers.cameras.kinect import KinectCamera  # its SDK: only for this camera type

        return KinectCamera(cfg.width, cfg.height, cfg.fps, cfg.serial)
    if cfg.type == "uvc":
        from drivers.cameras.uvc import UvcCamera  # OpenCV: only for this camera type

        return UvcCamera(cfg.source or "0", cfg.width, cfg.height, cfg.fps, yaml_intrinsics(cfg))
    if cfg.type == "mujoco":
        from drivers.cameras.mujoco_camera import MujocoCamera  # MuJoCo: only for this camera type

        if sim_world is None:
            raise DriverError(f"camera {cfg.name!r}: a mujoco camera needs an in-process SimWorld (unit tests only)")
        return MujocoCamera(sim_world, cfg.width, cfg.height, cfg.fps, cfg.source or None)
    raise DriverError(f"camera {cfg.name!r}: unknown type {cfg.type!r}")
