"""A camera whose frames arrive over zenoh: a networked camera, and how the sim mocks' cameras reach the runtime.

The publisher side (`FramePublisher`) runs next to the camera (in the simulator process for the sim profiles); it puts
each frame on `KEY` and answers `KEY/info` queries with the camera's intrinsics and serial as JSON.
The runtime side (`NetworkCamera`) subscribes and always hands out the newest frame.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import asdict

import numpy as np
import zenoh

from drivers.cameras.frame_codec import FrameDecodeError, decode_frame, encode_frame
from runtime.contracts import CameraFrame
from runtime.contracts.devices import Camera, CameraIntrinsics, DriverError


class FramePublisher:
    """Publishes frames of one camera on `key`; serves `key/info`."""

    def __init__(self, session: zenoh.Session, key: str, intrinsics: CameraIntrinsics, serial: str = "") -> None:
        self._key = key
        self._serial = serial
        self._info = json.dumps({"serial": serial, "intrinsics": asdict(intrinsics)}).encode()
        self._pub = session.declare_publisher(key)
        self._queryable = session.declare_queryable(f"{key}/info", self._on_info)
        self._seq = 0

    def _on_info(self, query: zenoh.Query) -> None:
        query.reply(query.key_expr, self._info)

    def publish(self, image: np.ndarray, t_capture: float, jpeg_quality: int | None = None) -> int:
        """Send one frame taken at monotonic time `t_capture`; returns its sequence number."""
        self._seq += 1
        age = max(0.0, time.monotonic() - t_capture)
        self._pub.put(encode_frame(image, self._seq, age, self._serial, jpeg_quality))
        return self._seq

    def close(self) -> None:
        self._queryable.undeclare()
        self._pub.undeclare()


class NetworkCamera(Camera):
    """Newest-frame camera over zenoh. Frames are stamped on this machine's monotonic clock (see frame_codec)."""

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        intrinsics: CameraIntrinsics | None = None,
        info_timeout_s: float = 2.0,
    ) -> None:
        self._session = session
        self._key = key
        self._intrinsics = intrinsics
        self._info_timeout_s = info_timeout_s
        self._latest: CameraFrame | None = None
        self._cond = threading.Condition()
        self._sub: zenoh.Subscriber | None = None
        self.decode_errors = 0
        self.serial = ""

    def start(self) -> None:
        self._sub = self._session.declare_subscriber(self._key, self._on_frame)

    def _on_frame(self, sample: zenoh.Sample) -> None:
        t_recv = time.monotonic()
        try:
            wire = decode_frame(sample.payload.to_bytes())
        except FrameDecodeError:
            self.decode_errors += 1
            return
        frame = CameraFrame(image=wire.image, t=t_recv - wire.age_s, seq=wire.seq, camera_serial=wire.serial)
        with self._cond:
            self._latest = frame
            self.serial = wire.serial
            self._cond.notify_all()

    def read(self, timeout: float = 1.0) -> CameraFrame:
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._latest is None:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise DriverError(f"network camera {self._key!r}: no frame within {timeout:.1f} s")
                self._cond.wait(left)
            return self._latest

    def latest(self) -> CameraFrame | None:
        """The newest frame without waiting (None before the first)."""
        return self._latest

    def intrinsics(self) -> CameraIntrinsics:
        if self._intrinsics is None:
            replies = list(self._session.get(f"{self._key}/info", timeout=self._info_timeout_s))
            for reply in replies:
                if reply.ok is not None:
                    info = json.loads(reply.ok.payload.to_bytes())
                    self.serial = info.get("serial", "")
                    d = info["intrinsics"]
                    d["distortion"] = tuple(d.get("distortion", ()))
                    self._intrinsics = CameraIntrinsics(**d)
                    break
            else:
                raise DriverError(f"network camera {self._key!r}: no answer on {self._key}/info")
        return self._intrinsics

    def close(self) -> None:
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None
