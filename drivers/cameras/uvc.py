"""Any UVC camera through OpenCV's VideoCapture. Frame time: monotonic time when the grab returned, less half a
frame period (OpenCV exposes no exposure timestamp for most UVC backends). Intrinsics must come from the YAML or an
OpenCV calibration, since UVC devices do not report them."""

from __future__ import annotations

import time

import numpy as np

from drivers.cameras.sdk import import_sdk
from drivers.cameras.threaded import ThreadedCamera
from runtime.contracts.devices import CameraIntrinsics, DriverError


class UvcCamera(ThreadedCamera):
    name = "uvc"

    def __init__(self, source: str = "0", width: int = 640, height: int = 480, fps: float = 30, intrinsics: CameraIntrinsics | None = None) -> None:
        super().__init__()
        self.cv2 = import_sdk("cv2", "UVC")
        self.source = int(source) if str(source).isdigit() else source
        self.width, self.height, self.fps = width, height, fps
        self._intrinsics = intrinsics
        self._cap = None
        self.serial = f"uvc:{source}"

    def _open(self) -> None:
        cv2 = self.cv2
        self._cap = cv2.VideoCapture(self.source)
        if not self._cap.isOpened():
            raise DriverError(f"UVC camera {self.source!r}: cannot open device")
        self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
        self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
        self._cap.set(cv2.CAP_PROP_FPS, self.fps)

    def _grab(self) -> tuple[np.ndarray, float]:
        ok, bgr = self._cap.read()
        t = time.monotonic() - 0.5 / self.fps
        if not ok:
            raise DriverError(f"UVC camera {self.source!r}: read failed")
        return np.ascontiguousarray(bgr[:, :, ::-1]), t

    def intrinsics(self) -> CameraIntrinsics:
        if self._intrinsics is None:
            raise DriverError("UVC camera: no intrinsics in the robot YAML (cameras[].intrinsics); run cogact-calibrate to estimate them")
        return self._intrinsics

    def _release(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
