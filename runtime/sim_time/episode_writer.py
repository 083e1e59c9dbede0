"""What a simulated-time session records for training: the session's recorder calls -> a policy.episodes.Episode.

ControlSession calls its recorder with `state(JointState)` and `command(JointCommand)` every tick, and with
`action(t, action, obs_t)` and `target(t, pose)` at every policy step that applied an action (obs_t: the camera time
of the observation the newest chunk came from); the policy worker hands it `frame(t, seq, image)` for every frame it
sent to the policy (as runtime/recorder.py gets them). EpisodeCollector keeps the steps only: row i is the
(ensembled) 7-D action applied at step i, in the policy's action frame (camera frame through the hand-eye
calibration, for both sim profiles), and image i the observation that action was computed from. `episode(meta)` makes the file format cogact-train
reads (policy/episodes.py; written with save_episode). It does not depend on runtime/recorder.py's internals.

With ``label_period_s`` (DAgger, runtime/sim_time/expert_labels.py) row i is instead the expert's action for that
step: ``expert_chunk(t_obs, chunk)`` hands in the expert's chunk for each observation, and the step at time t that
the runtime served from the chunk observed at t_obs is labelled with that chunk's row for t, the ensembler's
alignment ``round((t - t_obs) / period)`` (runtime/ensemble/alignment.py), clipped to the chunk.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from policy.episodes import Episode
from runtime.ensemble.alignment import row_index


class EpisodeCollector:
    def __init__(self, instruction: str, label_period_s: float | None = None) -> None:
        self.instruction = instruction
        self.label_period_s = label_period_s  # None: record the applied actions; else the expert's labels
        self._labels: dict[float, np.ndarray] = {}  # t_obs -> the expert's chunk for that observation
        self.applied: list[np.ndarray] = []  # with labels: what the runtime applied at each recorded step
        self.t: list[float] = []
        self.actions: list[np.ndarray] = []
        self.images: list = []  # arrays, or camera LazyImages resolved when the episode is made (no waiting)
        self._frames: dict[float, Any] = {}  # camera time -> image, of the frames the policy was sent

    # the session's recorder interface (runtime/session.py)
    def state(self, s: Any) -> None:
        pass

    def command(self, cmd: Any) -> None:
        pass

    def target(self, t: float, pose: np.ndarray) -> None:
        pass

    def frame(self, t: float, seq: int, image: Any) -> None:
        self._frames[float(t)] = image

    def expert_chunk(self, t_obs: float, actions: np.ndarray) -> None:
        """The expert's chunk for the observation at t_obs (ExpertLabelClient's sink; called from its thread)."""
        self._labels[float(t_obs)] = np.asarray(actions, dtype=np.float32)

    def action(self, t: float, action: np.ndarray, obs_t: float) -> None:
        observation_image = self._frames.get(float(obs_t))
        if observation_image is None:
            return  # no chunk yet (obs_t NaN), or its frame was not the policy's: nothing to learn from
        for old in [k for k in self._frames if k < obs_t]:  # a newer chunk never comes from an older frame
            del self._frames[old]
        a = np.asarray(action, dtype=np.float32).copy()
        if self.label_period_s is not None:
            chunk = self._labels.get(float(obs_t))
            if chunk is None:
                return  # no label for this observation: nothing to learn from
            for old in [k for k in list(self._labels) if k < obs_t]:  # (list: one atomic copy; the sink adds)
                del self._labels[old]
            self.applied.append(a)
            i = min(max(row_index(t, obs_t, self.label_period_s), 0), len(chunk) - 1)
            a = chunk[i].copy()
        a[6] = min(1.0, max(0.0, float(a[6])))  # the ensembled gripper value, in [0, 1]
        self.t.append(float(t))
        self.actions.append(a)
        self.images.append(observation_image)

    def __len__(self) -> int:
        return len(self.actions)

    def episode(self, meta: dict | None = None) -> Episode:
        if not self.actions:
            raise ValueError("no policy step applied an action: nothing to save")
        m = dict(meta or {})
        m.setdefault("step_times_s", [round(t, 6) for t in self.t])
        images = np.stack([np.asarray(im, dtype=np.uint8) for im in self.images])
        return Episode(actions=np.stack(self.actions), instruction=self.instruction, images=images, meta=m)
