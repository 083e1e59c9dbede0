"""Camera intrinsics for calibration: from the camera driver, from the robot YAML, or estimated from board views.

Order of preference: the driver's factory calibration (RealSense / Kinect report theirs), then the YAML's
cameras[].intrinsics, then Zhang's method (cv2.calibrateCamera) on the ChArUco corners of the calibration views.
Estimating needs views that tilt the board (the wizard's poses do); the RMS reprojection error of the estimate is
returned so the report can show it.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from calibration.board import BoardSpec
from runtime.contracts.devices import Camera, CameraIntrinsics


class IntrinsicsError(ValueError):
    pass


def intrinsics_from_config(cam_cfg: object, width: int | None = None, height: int | None = None) -> CameraIntrinsics | None:
    """The YAML's cameras[i].intrinsics as CameraIntrinsics, or None when the YAML gives none."""
    intr = getattr(cam_cfg, "intrinsics", None)
    if intr is None:
        return None
    return CameraIntrinsics(
        width=int(width or cam_cfg.width), height=int(height or cam_cfg.height), fx=float(intr.fx), fy=float(intr.fy),
        cx=float(intr.cx), cy=float(intr.cy), distortion=tuple(float(d) for d in intr.distortion),
    )


def intrinsics_from_camera(camera: Camera) -> CameraIntrinsics | None:
    try:
        intr = camera.intrinsics()
    except (NotImplementedError, RuntimeError):
        return None
    return intr if intr is not None and intr.fx > 0 and intr.fy > 0 else None


def resolve_intrinsics(camera: Camera | None, cam_cfg: object | None) -> CameraIntrinsics | None:
    """Driver first, then YAML; None means "estimate from the calibration views"."""
    if camera is not None:
        intr = intrinsics_from_camera(camera)
        if intr is not None:
            return intr
    return intrinsics_from_config(cam_cfg) if cam_cfg is not None else None


def board_corners(image: np.ndarray, spec: BoardSpec, detector: "cv2.aruco.CharucoDetector | None" = None):
    """(object_points N x 3, image_points N x 2) of the ChArUco corners in one image, or None."""
    board = spec.cv_board()
    detector = detector or cv2.aruco.CharucoDetector(board)
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    corners, ids, _, _ = detector.detectBoard(gray)
    if ids is None or len(ids) < 6 or board.checkCharucoCornersCollinear(ids):
        return None
    obj, img = board.matchImagePoints(corners, ids)
    return np.asarray(obj, np.float32).reshape(-1, 3), np.asarray(img, np.float32).reshape(-1, 2)


def estimate_intrinsics(
    views: Sequence[tuple[np.ndarray, np.ndarray]], image_size: tuple[int, int], min_views: int = 5,
    fix_distortion: bool = False,
) -> tuple[CameraIntrinsics, float]:
    """Zhang calibration from board views [(object_points, image_points)]; image_size = (w, h). Returns (K, RMS px)."""
    if len(views) < min_views:
        raise IntrinsicsError(
            f"{len(views)} board views: estimating intrinsics needs at least {min_views}; give cameras[].intrinsics "
            "in the robot YAML or use a camera driver that reports them"
        )
    obj = [np.asarray(o, np.float32).reshape(-1, 1, 3) for o, _ in views]
    img = [np.asarray(i, np.float32).reshape(-1, 1, 2) for _, i in views]
    w, h = image_size
    flags = cv2.CALIB_FIX_K3
    if fix_distortion:
        flags |= cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_ZERO_TANGENT_DIST
    rms, K, dist, _, _ = cv2.calibrateCamera(obj, img, (w, h), None, None, flags=flags)
    if not np.isfinite(rms) or K[0, 0] <= 0:
        raise IntrinsicsError("intrinsics estimation failed (views too similar?)")
    return CameraIntrinsics(w, h, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]),
                            tuple(float(d) for d in np.ravel(dist))), float(rms)
