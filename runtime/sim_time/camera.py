"""The scene camera and the sim's privileged state on simulated time.

Between two control ticks the physics stands at the state of the last tick (runtime/sim_time/session.py's
ClockedDriver integrates a command period at the start of the next tick), so "what the camera sees now" is the
state at `state_time()`, the last tick's simulated time. SimTimeCamera renders it on demand (drawing on its own
thread, overlapped with the control ticks), when the policy worker
asks for the newest frame (`grab`, once per request): a frame stamped with the state's time, its age at the request
less than one control period, as from a free-running camera whose newest frame the worker takes. A second grab of
the same physics state returns the same frame (same seq: "no new frame"). Only the frames a request uses are
rendered (MuJoCo's offscreen renderer with shadows costs 20-70 ms a frame on this CPU, more than a second of
control ticks at 100 Hz), and `latest()` (what the session records next to an action) is the newest grabbed frame:
the observation the newest request was computed from.

At each grab WorldStateHistory snapshots what the sim processes publish on their state key (object poses, TCP,
gripper, joints, the task verdict), so the scripted expert plans from the state at the frame's t_obs
(sim_mocks/scripted_expert.py: `at(t)`), exactly as SimStateHistory gives it over zenoh.
"""

from __future__ import annotations

import bisect
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Callable, Sequence

import numpy as np

from drivers.cameras.crop import crop_image, cropped_intrinsics
from policy.no_triton import keep_triton_out_of_this_process
from runtime.contracts import CameraFrame
from runtime.contracts.devices import Camera, CameraIntrinsics, DriverError
from sim_mocks.sim_state import SimState

keep_triton_out_of_this_process()  # this process renders with EGL beside torch (policy/no_triton.py)


class LazyImage:
    """An image being drawn on the camera's render thread; `np.asarray(img)` (or `.result()`) waits for it."""

    def __init__(self, future: Future) -> None:
        self._future = future

    def result(self) -> np.ndarray:
        return self._future.result()

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        a = self._future.result()
        return a if dtype is None else a.astype(dtype, copy=False)

    @property
    def shape(self) -> tuple[int, ...]:
        return self._future.result().shape


def resolve_image(image) -> np.ndarray:
    return image.result() if isinstance(image, LazyImage) else image


class SimTimeCamera(Camera):
    """Frames of the SimWorld on demand (see the module docstring). The scene state is copied into the renderer
    synchronously in `grab` (so the physics may step on at once), the drawing runs on this camera's own render
    thread (an OpenGL context is current in one thread) while simulated time goes on: the frame's image is a
    LazyImage, resolved by whoever reads the pixels (the latency client's compute thread, the episode writer).
    Same MuJoCo renderer calls as SimWorld.render, so the same pixels."""

    name = "mujoco-simtime"

    def __init__(self, world, width: int, height: int, state_time: Callable[[], float],
                 on_frame: Callable[[float], None] | None = None, crop: Sequence[int] | None = None) -> None:
        """Renders width x height; with `crop` = (left, top, side) in those pixels, a frame is that square of it
        (the profile camera's `cameras[0].crop`, drivers/cameras/crop.py)."""
        if width <= 0 or height <= 0:
            raise ValueError(f"camera image size must be positive, got {width} x {height}")
        self.world = world
        self.width, self.height = int(width), int(height)
        self.crop = None if crop is None else tuple(int(v) for v in crop)
        if self.crop is not None:
            crop_image(np.zeros((self.height, self.width, 0), np.uint8), self.crop, "SimTimeCamera")  # fits, or raises
        self.serial = f"mujoco:{world.scene_name}:{world.camera_name}"
        self._state_time = state_time
        self._on_frame = on_frame
        self._latest: CameraFrame | None = None
        self._seq = 0
        self.renders = 0
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="simtime-render")
        self._renderer = None  # created and used on the render thread only

    def _update_scene(self) -> None:
        import mujoco

        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.world.model, height=self.height, width=self.width)
        with self.world.lock:
            self._renderer.update_scene(self.world.data, camera=self.world.camera_name)

    def _draw(self) -> np.ndarray:
        image = self._renderer.render()
        return image.copy() if self.crop is None else crop_image(image, self.crop)

    def grab(self) -> CameraFrame:
        """The frame of the physics state now (rendered once per state)."""
        t = self._state_time()
        if self._latest is not None and self._latest.t == t:
            return self._latest
        self._pool.submit(self._update_scene).result()  # the state is in the renderer's scene now
        image = LazyImage(self._pool.submit(self._draw))
        self.renders += 1
        self._seq += 1
        self._latest = CameraFrame(image=image, t=t, seq=self._seq, camera_serial=self.serial)  # type: ignore[arg-type]
        if self._on_frame is not None:
            self._on_frame(t)
        return self._latest

    def start(self) -> None:
        pass

    def read(self, timeout: float = 1.0) -> CameraFrame:
        if self._latest is None:
            raise DriverError(f"{self.name}: no frame yet (the policy worker's first request takes it)")
        return self._latest

    def latest(self) -> CameraFrame | None:
        return self._latest

    def intrinsics(self) -> CameraIntrinsics:
        k = self.world.camera_intrinsics(self.width, self.height)
        return k if self.crop is None else cropped_intrinsics(k, self.crop)

    def close(self) -> None:
        def release() -> None:
            if self._renderer is not None:
                self._renderer.close()
                self._renderer = None

        self._pool.submit(release).result()
        self._pool.shutdown(wait=True)


class WorldStateHistory:
    """SimState snapshots of a SimWorld by simulated time (`latest()`, `at(t)`: the scripted policy's source)."""

    def __init__(self, world, verdict: Callable[[], dict[str, bool]] | None = None, seconds: float = 2.0) -> None:
        self.world = world
        self._verdict = verdict
        self.seconds = float(seconds)
        self._t: deque[float] = deque()
        self._states: deque[SimState] = deque()

    def record(self, t: float) -> None:
        w = self.world
        with w.lock:
            s = SimState(t=t, objects=w.object_poses(), tcp=w.tcp_pose(), gripper=w.gripper_opening(),
                         q=w.joint_positions(), extra={"success": self._verdict()} if self._verdict else {})
        self._t.append(t)
        self._states.append(s)
        while self._t and self._t[0] < t - self.seconds:
            self._t.popleft()
            self._states.popleft()

    def latest(self) -> SimState | None:
        return self._states[-1] if self._states else None

    def at(self, t: float) -> SimState | None:
        if not self._states:
            return None
        ts = list(self._t)
        i = bisect.bisect_right(ts, t + 1e-9)  # the newest snapshot taken at or before t
        return self._states[max(0, i - 1)]


def crop_render_plan(frame_w: int, frame_h: int, crop: Sequence[int], size: int) -> tuple[int, int, tuple[int, int, int]]:
    """How SimTimeCamera renders a profile camera's `crop` = (left, top, side) of its frame_w x frame_h frame at
    `size` x `size` pixels: the whole frame at scale k = size / side (MuJoCo's fovy is vertical, so a render of the
    frame's aspect is the frame), then the box scaled by k. Returns (render width, render height, box)."""
    left, top, side = (int(v) for v in crop)
    k = size / side
    w, h = max(size, round(frame_w * k)), max(size, round(frame_h * k))
    box = (min(round(left * k), w - size), min(round(top * k), h - size), int(size))
    return w, h, box
