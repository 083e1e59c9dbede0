"""A background grab loop shared by the SDK cameras: keeps the newest frame, stamped on the monotonic clock."""

from __future__ import annotations

import abc
import threading
import time

import numpy as np

from runtime.contracts import CameraFrame
from runtime.contracts.devices import Camera, DriverError


class ThreadedCamera(Camera):
    """Subclasses implement `_open()`, `_grab() -> (rgb image, monotonic exposure time)` and `_release()`."""

    name = "camera"

    def __init__(self) -> None:
        self._latest: CameraFrame | None = None
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: Exception | None = None
        self._seq = 0

    @abc.abstractmethod
    def _open(self) -> None: ...

    @abc.abstractmethod
    def _grab(self) -> tuple[np.ndarray, float]: ...

    @abc.abstractmethod
    def _release(self) -> None: ...

    def start(self) -> None:
        self._open()
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name=f"{self.name}-grab", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                image, t = self._grab()
            except Exception as e:  # noqa: BLE001 - handed to the reader, which raises it with context
                self._error = e
                with self._cond:
                    self._cond.notify_all()
                return
            self._seq += 1
            with self._cond:
                self._latest = CameraFrame(image=image, t=t, seq=self._seq, camera_serial=self.serial)
                self._cond.notify_all()

    def read(self, timeout: float = 1.0) -> CameraFrame:
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._latest is None and self._error is None:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise DriverError(f"{self.name}: no frame within {timeout:.1f} s")
                self._cond.wait(left)
            if self._error is not None:
                raise DriverError(f"{self.name}: capture failed: {self._error}")
            return self._latest

    def latest(self) -> CameraFrame | None:
        return self._latest

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._release()
