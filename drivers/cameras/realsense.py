"""Intel RealSense colour stream (pyrealsense2). Frame time: the device's frame timestamp converted to the host
monotonic clock via the offset between the two measured at the first frame (the SDK's global time domain)."""

from __future__ import annotations

import time

import numpy as np

from drivers.cameras.sdk import import_sdk
from drivers.cameras.threaded import ThreadedCamera
from runtime.contracts.devices import CameraIntrinsics, DriverError


class RealSenseCamera(ThreadedCamera):
    name = "realsense"

    def __init__(self, width: int = 640, height: int = 480, fps: float = 30, serial: str = "") -> None:
        super().__init__()
        self.rs = import_sdk("pyrealsense2", "RealSense")
        self.width, self.height, self.fps, self.serial = width, height, int(fps), serial
        self._pipeline = None
        self._profile = None
        self._clock_offset: float | None = None

    def _open(self) -> None:
        rs = self.rs
        ctx = rs.context()
        serials = [d.get_info(rs.camera_info.serial_number) for d in ctx.query_devices()]
        if not serials:
            raise DriverError("RealSense: no device connected")
        if self.serial and self.serial not in serials:
            raise DriverError(f"RealSense: serial {self.serial} not connected (found {', '.join(serials)})")
        self.serial = self.serial or serials[0]
        config = rs.config()
        config.enable_device(self.serial)
        config.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        self._pipeline = rs.pipeline()
        self._profile = self._pipeline.start(config)

    def _grab(self) -> tuple[np.ndarray, float]:
        frames = self._pipeline.wait_for_frames(timeout_ms=2000)
        color = frames.get_color_frame()
        t_dev = color.get_timestamp() / 1000.0  # ms, global time domain
        if self._clock_offset is None:
            self._clock_offset = time.monotonic() - t_dev
        return np.asanyarray(color.get_data()).copy(), t_dev + self._clock_offset

    def intrinsics(self) -> CameraIntrinsics:
        if self._profile is None:
            raise DriverError("RealSense: start() the camera before reading its intrinsics")
        stream = self._profile.get_stream(self.rs.stream.color).as_video_stream_profile()
        i = stream.get_intrinsics()
        return CameraIntrinsics(i.width, i.height, i.fx, i.fy, i.ppx, i.ppy, tuple(i.coeffs))

    def _release(self) -> None:
        if self._pipeline is not None:
            self._pipeline.stop()
            self._pipeline = None
