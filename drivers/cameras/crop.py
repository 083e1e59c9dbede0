"""A square region of a camera's frame as the policy's image: the robot YAML's `cameras[i].crop: [left, top, side]`.

Why: the model sees a square image of S pixels (policy/small_backbone.py: 128). A camera that frames the whole cell
(franka_sim's Kinect, 640 x 576) leaves a 5 cm block 3-4 pixels wide at S = 128; cropping the workspace first,
from the camera's full resolution, gives it more pixels, as a zoom lens would (no detail is invented).

A crop of a pinhole image is a pinhole image: same focal lengths, principal point moved by the box's corner,

    fx' = fx, fy' = fy, cx' = cx - left, cy' = cy - top, width' = height' = side,

and the camera's pose (the hand-eye calibration) is unchanged, so actions in the camera frame are unaffected.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Sequence

import numpy as np

from runtime.contracts import CameraFrame
from runtime.contracts.devices import Camera, CameraIntrinsics, DriverError


def cropped_intrinsics(k: CameraIntrinsics, box: Sequence[int], scale: float = 1.0) -> CameraIntrinsics:
    """The intrinsics of the `box` = (left, top, side) crop of an image with intrinsics `k` (in k's pixels), the
    crop then resized by `scale` (a pinhole image scaled by s: f' = s f, c' = s (c + 0.5) - 0.5)."""
    left, top, side = (int(v) for v in box)
    cx, cy = k.cx - left, k.cy - top
    return CameraIntrinsics(round(side * scale), round(side * scale), k.fx * scale, k.fy * scale,
                            scale * (cx + 0.5) - 0.5, scale * (cy + 0.5) - 0.5, k.distortion)


def crop_image(image: np.ndarray, box: Sequence[int], source: str = "camera") -> np.ndarray:
    """image[top:top+side, left:left+side] as a contiguous array; DriverError if the frame is too small for it."""
    left, top, side = (int(v) for v in box)
    h, w = image.shape[:2]
    if left + side > w or top + side > h:
        raise DriverError(f"{source}: crop [{left}, {top}, {side}] reaches past the {w}x{h} frame")
    return np.ascontiguousarray(image[top:top + side, left:left + side])


class CroppedCamera(Camera):
    """`camera`, its frames cropped to `box` = (left, top, side) (see the module docstring)."""

    def __init__(self, camera: Camera, box: Sequence[int], name: str = "camera") -> None:
        if len(box) != 3 or min(int(v) for v in box[:2]) < 0 or int(box[2]) <= 0:
            raise ValueError(f"{name}: crop must be [left >= 0, top >= 0, side > 0], got {list(box)}")
        self.camera, self.box, self.name = camera, tuple(int(v) for v in box), name
        self.serial = camera.serial

    def _crop(self, frame: CameraFrame | None) -> CameraFrame | None:
        if frame is None:
            return None
        return replace(frame, image=crop_image(np.asarray(frame.image), self.box, f"camera {self.name!r}"))

    def start(self) -> None:
        self.camera.start()

    def read(self, timeout: float = 1.0) -> CameraFrame:
        return self._crop(self.camera.read(timeout))  # type: ignore[return-value]

    def latest(self) -> CameraFrame | None:
        return self._crop(self.camera.latest())

    def intrinsics(self) -> CameraIntrinsics:
        return cropped_intrinsics(self.camera.intrinsics(), self.box)

    def close(self) -> None:
        self.camera.close()
