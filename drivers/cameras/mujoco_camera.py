"""The scene camera of an in-process SimWorld behind the Camera interface (unit tests and sim processes).

The shipped sim profiles do not use this in the runtime: there the simulator process renders with it and publishes
the frames over zenoh (drivers/cameras/network.py), as a networked camera would.
"""

from __future__ import annotations

import time

import numpy as np

from drivers.cameras.threaded import ThreadedCamera
from runtime.contracts.devices import CameraIntrinsics


class MujocoCamera(ThreadedCamera):
    name = "mujoco"

    def __init__(self, world, width: int | None = None, height: int | None = None, fps: float = 15.0, camera: str | None = None) -> None:
        super().__init__()
        self.world = world
        self.width = int(width or world.camera.width)
        self.height = int(height or world.camera.height)
        self.fps = fps
        self.camera = camera
        self.serial = f"mujoco:{world.scene_name}:{camera or world.camera_name}"
        self._next = 0.0

    def _open(self) -> None:
        self._next = time.monotonic()

    def _grab(self) -> tuple[np.ndarray, float]:
        delay = self._next - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        self._next = max(self._next + 1.0 / self.fps, time.monotonic())
        t = time.monotonic()  # SimWorld.render copies the state at (about) this instant into its renderer
        return self.world.render(self.camera, self.width, self.height), t

    def intrinsics(self) -> CameraIntrinsics:
        return self.world.camera_intrinsics(self.width, self.height)

    def _release(self) -> None:
        pass
