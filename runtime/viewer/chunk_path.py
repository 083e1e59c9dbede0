"""A predicted chunk as a 3-D path in the base frame, and the measured TCP at a chunk's observation time.

A chunk (runtime.contracts.ActionChunk) holds K = 16 rows ``a_k = [dx, dy, dz, r1, r2, r3, gripper]``, each a delta
in the policy's action frame and rotation convention (runtime/motion/frames.py), row k meant for the policy step at
``t_obs + k * policy_period``. Starting from the TCP pose ``(p_0, R_0)`` at the chunk's observation time, the path is
the poses the 16 deltas reach one after another, each turned into the base frame by ActionFrame.to_base (for the
``ee`` frame about the orientation reached so far, as MotionController.apply_action does with the current TCP):

    (dp_k, dR_k) = frame.to_base(a_k[:6], R_k)            camera: (R_bc dp, R_bc dR R_bc^T); ee: the same with R_k
    p_{k+1} = p_k + dp_k,   R_{k+1} = dR_k R_k             (frames.apply_delta)
    path = [p_1, ..., p_K]                                 a K x 3 polyline in metres, base frame

This is the raw prediction: the per-step caps, the lead bound and the workspace clamp of runtime/motion/target.py
act on the ensembled action at execution time, not here.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from runtime.motion.frames import ActionFrame, apply_delta


def chunk_path(actions: np.ndarray, p0: np.ndarray, R0: np.ndarray, frame: ActionFrame) -> np.ndarray:
    """The K x 3 base-frame TCP positions ``p_1..p_K`` the K delta rows of `actions` (K x >=6) reach from the pose
    ``(p0, R0)`` (module docstring). Raises ValueError for a chunk that is not K x >=6 or not finite."""
    a = np.asarray(actions, dtype=float)
    if a.ndim != 2 or a.shape[1] < 6 or a.shape[0] == 0:
        raise ValueError(f"a chunk is K x 7 (K >= 1) delta actions, got shape {a.shape}")
    if not np.all(np.isfinite(a[:, :6])):
        raise ValueError("the chunk holds non-finite actions")
    p, R = np.asarray(p0, dtype=float).reshape(3), np.asarray(R0, dtype=float).reshape(3, 3)
    path = np.empty((a.shape[0], 3))
    for k, row in enumerate(a[:, :6]):
        dp, dR = frame.to_base(row, R)
        p, R = apply_delta(p, R, dp, dR)
        path[k] = p
    return path


class StateHistory:
    """The recent measured joint positions ``(t_i, q_i)``, oldest first, to find the arm's pose at a chunk's
    observation time: ``q(t) = q_j`` with ``j = max{i : t_i <= t}`` (the newest state at or before t); a t older than
    the history gives the oldest state, an empty history None."""

    def __init__(self, maxlen: int = 512) -> None:
        self._t: deque[float] = deque(maxlen=maxlen)
        self._q: deque[np.ndarray] = deque(maxlen=maxlen)

    def add(self, t: float, q: np.ndarray) -> None:
        """Append a state (times are expected not to decrease; an older one than the newest is ignored)."""
        if self._t and t < self._t[-1]:
            return
        self._t.append(float(t))
        self._q.append(np.asarray(q, dtype=float))

    def at(self, t: float) -> np.ndarray | None:
        """q at time t (class docstring)."""
        if not self._t:
            return None
        j = int(np.searchsorted(np.fromiter(self._t, float, len(self._t)), t, side="right")) - 1
        return self._q[max(j, 0)]

    @property
    def newest_t(self) -> float:
        """The time of the newest state (-inf when empty)."""
        return self._t[-1] if self._t else float("-inf")

    def __len__(self) -> int:
        return len(self._t)
