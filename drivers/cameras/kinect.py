"""Azure Kinect DK colour stream (pyk4a). Frame time: the device timestamp (microseconds) mapped to the host
monotonic clock by the offset measured at the first frame."""

from __future__ import annotations

import time

import numpy as np

from drivers.cameras.sdk import import_sdk
from drivers.cameras.threaded import ThreadedCamera
from runtime.contracts.devices import CameraIntrinsics, DriverError

_RESOLUTIONS = {720: "RES_720P", 1080: "RES_1080P", 1440: "RES_1440P", 1536: "RES_1536P", 2160: "RES_2160P", 3072: "RES_3072P"}


class KinectCamera(ThreadedCamera):
    name = "kinect"

    def __init__(self, width: int = 1280, height: int = 720, fps: float = 30, serial: str = "") -> None:
        super().__init__()
        self.k4a = import_sdk("pyk4a", "Azure Kinect")
        if height not in _RESOLUTIONS:
            raise DriverError(f"Azure Kinect: colour height {height} not supported (one of {sorted(_RESOLUTIONS)})")
        self.width, self.height, self.fps, self.serial = width, height, fps, serial
        self._device = None
        self._offset: float | None = None

    def _open(self) -> None:
        k4a = self.k4a
        fps = {5: k4a.FPS.FPS_5, 15: k4a.FPS.FPS_15, 30: k4a.FPS.FPS_30}.get(int(self.fps))
        if fps is None:
            raise DriverError(f"Azure Kinect: fps {self.fps} not supported (5, 15 or 30)")
        config = k4a.Config(
            color_resolution=getattr(k4a.ColorResolution, _RESOLUTIONS[self.height]),
            color_format=k4a.ImageFormat.COLOR_BGRA32,
            depth_mode=k4a.DepthMode.OFF,
            camera_fps=fps,
            synchronized_images_only=False,
        )
        self._device = k4a.PyK4A(config)
        try:
            self._device.start()
        except Exception as e:  # noqa: BLE001 - the SDK raises its own types
            raise DriverError(f"Azure Kinect: cannot start device: {e}") from e
        self.serial = self.serial or str(getattr(self._device, "serial", ""))

    def _grab(self) -> tuple[np.ndarray, float]:
        capture = self._device.get_capture()
        t_dev = capture.color_timestamp_usec / 1e6
        if self._offset is None:
            self._offset = time.monotonic() - t_dev
        bgra = capture.color
        return np.ascontiguousarray(bgra[:, :, 2::-1]), t_dev + self._offset

    def intrinsics(self) -> CameraIntrinsics:
        if self._device is None:
            raise DriverError("Azure Kinect: start() the camera before reading its intrinsics")
        k = self._device.calibration.get_camera_matrix(self.k4a.calibration.CalibrationType.COLOR)
        d = self._device.calibration.get_distortion_coefficients(self.k4a.calibration.CalibrationType.COLOR)
        return CameraIntrinsics(self.width, self.height, float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), tuple(float(x) for x in d))

    def _release(self) -> None:
        if self._device is not None:
            self._device.stop()
            self._device = None
