"""The points where a cogact-run session hands over its samples, and a fan-out to several listeners at once.

Where each call comes from (the recorder's points; nothing else in the control loop calls a tap):

* ``state(JointState)``, ``command(JointCommand)``: runtime/session.py, every control tick (control thread);
* ``action(t, action, t_obs)``, ``target(t, pose 4x4)``: runtime/session.py, every policy step that applied an
  action (control thread): the ensembled action and the Cartesian target it produced;
* ``chunk(ActionChunk)``: runtime/app.py RecordingEnsembler, each chunk on its way into the ensembler (policy thread);
* ``frame(t, seq, image)``: the policy worker's on_frame, each camera frame sent to the policy (policy thread).

Every method must return at once (a bounded queue, never a lock the other side holds while working): the control
thread calls them between reading the state and commanding the arm.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from runtime.contracts import ActionChunk, JointCommand, JointState


@runtime_checkable
class SessionTap(Protocol):
    """What runtime.recorder.EpisodeRecorder and runtime.viewer.queue.ViewerTap both take (module docstring)."""

    def state(self, s: JointState) -> None: ...

    def command(self, cmd: JointCommand) -> None: ...

    def target(self, t: float, pose: np.ndarray) -> None: ...

    def action(self, t: float, action: np.ndarray, t_obs: float = float("nan")) -> None: ...

    def chunk(self, chunk: ActionChunk) -> None: ...

    def frame(self, t: float, seq: int, image: np.ndarray) -> None: ...


class SessionTee:
    """Hands every call to each tap in turn, in the order given (the recorder first: it sees exactly what it saw
    alone). The taps get the same objects; each copies what it keeps."""

    def __init__(self, *taps: SessionTap) -> None:
        if not taps:
            raise ValueError("SessionTee needs at least one tap")
        self.taps: tuple[SessionTap, ...] = taps

    def state(self, s: JointState) -> None:
        for tap in self.taps:
            tap.state(s)

    def command(self, cmd: JointCommand) -> None:
        for tap in self.taps:
            tap.command(cmd)

    def target(self, t: float, pose: np.ndarray) -> None:
        for tap in self.taps:
            tap.target(t, pose)

    def action(self, t: float, action: np.ndarray, t_obs: float = float("nan")) -> None:
        for tap in self.taps:
            tap.action(t, action, t_obs)

    def chunk(self, chunk: ActionChunk) -> None:
        for tap in self.taps:
            tap.chunk(chunk)

    def frame(self, t: float, seq: int, image: np.ndarray) -> None:
        for tap in self.taps:
            tap.frame(t, seq, image)


def combine_taps(*taps: SessionTap | None) -> SessionTap | None:
    """None when no tap is given, the tap itself when one is (so a recorder alone is attached exactly as before),
    else a SessionTee over them in order."""
    present = [t for t in taps if t is not None]
    if not present:
        return None
    if len(present) == 1:
        return present[0]
    return SessionTee(*present)
