"""A recording session written as one LeRobot episode while it runs (`cogact-run --record DIR --record-format
lerobot`; runtime/recorder.py's writer thread calls it with what it drains).

One row per executed action (one per policy step, like the project's own episode files): the 7-D action, the
joint positions measured last before it (observation.state), and the camera frame its newest chunk was computed
from: the newest frame at or before the action's t_obs (its t when t_obs is unknown). Frames and actions come in
two queues, so an action waits until a frame at or after its t_obs has arrived (the frame it needs is then known);
at most `max_waiting` actions wait (older ones take the best frame there is). t_obs only moves forward, so frames
older than the newest one at or before it are let go (and never more than `max_frames` are kept): memory stays at
a few frames. `finish()` writes what still waits and adds the episode to the
dataset; `abort()` drops it.
"""

from __future__ import annotations

from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from policy.lerobot_format.schema import ACTION_KEY, ACTION_NAMES, CAMERA_KEY, STATE_KEY, LeRobotFormatError
from policy.lerobot_format.writer import DatasetWriter, FinishedEpisode

EPS = 1e-9


def fps_of(meta: dict[str, Any]) -> int:
    """The dataset rate of a session: 1 / its policy period, rounded to a whole number (LeRobot's fps is one)."""
    period = meta.get("policy_period_s", meta.get("action_period_s"))
    if not isinstance(period, (int, float)) or not period > 0:
        raise LeRobotFormatError("the session's policy period (policy_period_s) is unknown: the LeRobot dataset "
                                 "needs its rate")
    return max(1, int(round(1.0 / float(period))))


def open_dataset(root: "str | Path", meta: dict[str, Any], dof: int | None, video_preset: str = "veryfast"
                 ) -> DatasetWriter:
    rotation = meta.get("rotation", "rpy")
    vectors = {ACTION_KEY: ACTION_NAMES.get(rotation, ACTION_NAMES["rpy"])}
    if dof:
        vectors[STATE_KEY] = [f"joint_{i}" for i in range(int(dof))]
    return DatasetWriter(root, fps_of(meta), vectors, CAMERA_KEY, robot_type=meta.get("robot"),
                         video_preset=video_preset)


def check_dataset_folder(root: "str | Path", meta: dict[str, Any], dof: int | None) -> None:
    """Refuse (LeRobotFormatError) a folder whose dataset a session with these facts cannot add to (another
    layout version, fps or features), before the session starts."""
    open_dataset(root, meta, dof)


class LiveEpisode:
    def __init__(self, root: "str | Path", instruction: str, meta: dict[str, Any], dof: int,
                 max_waiting: int = 256, max_frames: int = 32) -> None:
        # x264's fastest preset: on a small machine the encoder shares the cores with the control loop and simulator
        self.dataset = open_dataset(root, meta, dof, video_preset="ultrafast")
        self.dof = int(dof)
        keep = {k: v for k, v in meta.items()
                if k not in ("streams", "format", "version", "clock", "complete", "frame_codec", "flush_period_s")}
        if "index" in keep:
            keep["log_index"] = keep.pop("index")  # the session's log_XXXX beside the dataset
        self.episode = self.dataset.begin_episode(instruction, meta={"source": "cogact-run --record", **keep})
        self.max_waiting, self.max_frames = int(max_waiting), int(max_frames)
        self._last_t_obs = -np.inf  # t_obs only moves forward: no later action needs a frame before this one's
        self.unpaired = 0  # actions dropped because no camera frame ever came
        self._q = np.zeros(self.dof)
        self._waiting: deque[tuple[float, np.ndarray, np.ndarray]] = deque()  # (t_obs, action, state)
        self._frames: deque[tuple[float, np.ndarray]] = deque()  # (t, image), oldest first
        self.rows = 0
        self.result: FinishedEpisode | None = None

    # called on the recorder's writer thread, in the order the samples were drained
    def state(self, t: float, q: np.ndarray) -> None:
        self._q = np.asarray(q, dtype=np.float32)

    def action(self, t: float, action: np.ndarray, t_obs: float) -> None:
        t_obs = float(t_obs) if np.isfinite(t_obs) else float(t)
        a = np.array(action, dtype=np.float32)
        a[6] = min(1.0, max(0.0, float(a[6])))  # as the project's episode files keep it
        self._last_t_obs = max(self._last_t_obs, t_obs)
        self._waiting.append((t_obs, a, self._q.copy()))
        if not self._frames and len(self._waiting) > self.max_waiting:
            self._waiting.popleft()
            self.unpaired += 1
        self._write_ready()

    def frame(self, t: float, seq: int, image: np.ndarray) -> None:
        if self._frames and t < self._frames[-1][0]:
            return  # out of order: never the newest at or before a later action's t_obs
        self._frames.append((float(t), np.array(image, dtype=np.uint8)))
        self._write_ready()

    def _pick(self, t_obs: float) -> np.ndarray:
        best = self._frames[0][1]  # none at or before: the earliest there is (as the .npz episode does)
        for t, image in self._frames:
            if t <= t_obs + EPS:
                best = image
            else:
                break
        return best

    def _write_ready(self, everything: bool = False) -> None:
        while self._waiting and self._frames:
            t_obs, a, q = self._waiting[0]
            if not (everything or self._frames[-1][0] >= t_obs - EPS or len(self._waiting) > self.max_waiting):
                break
            self._waiting.popleft()
            self.episode.add({ACTION_KEY: a, STATE_KEY: q}, self._pick(t_obs))
            self.rows += 1
        # a frame is needed while it may be the newest at or before a waiting or later action's t_obs
        horizon = self._waiting[0][0] if self._waiting else self._last_t_obs
        while len(self._frames) > 1 and self._frames[1][0] <= horizon + EPS:
            self._frames.popleft()
        while len(self._frames) > self.max_frames:
            self._frames.popleft()

    def flush(self) -> None:
        self.episode.flush()

    def finish(self) -> FinishedEpisode | None:
        """The actions still waiting take the best frame there is; None when the session has no action or frame."""
        self._write_ready(everything=True)
        if not self._frames:
            self._waiting.clear()
        self.result = self.episode.finish()
        return self.result

    def abort(self) -> None:
        self.episode.abort()
