"""The viewer's producer side and its thread: the control loop never waits on the viewer.

    control / policy threads --SessionTap calls (runtime/viewer/tap.py)--> ViewerTap
        rate limits first (a sample inside its kind's interval is skipped and counted as decimated):
            state, command: at most `scalar_hz` (default 50 Hz) by the sample's own time stamp;
            frame: at most one per `frame_period_s` (cogact-run: the policy period) by the time it is handed over
                   (the policy worker's request times are regular; the camera stamps of the frames it picks jitter
                   by a camera period);
            target, action, chunk: every one (a few per policy period);
        then a bounded deque append: when the deque is full the sample is dropped and counted, never waited for.
    viewer thread ("viewer-logger"), every DRAIN_S: takes what is queued and hands it to the ViewerSink in order,
        then the SafetyEvents the session's SafetyLog gained since (as runtime/recorder.py reads them).

The rate limit of a kind with period P = 1 / rate keeps a due time n (initially -inf): a sample at time t is kept
when ``t >= n - RATE_SLACK * P``, and then ``n <- n + P`` (or ``t + P`` after a gap, when ``t >= n + P``). The due
times advance by P per kept sample, so at most ``(T + RATE_SLACK * P) / P + 1`` samples pass in any window of
length T (the rate holds on average, whatever the producer's rate), while the slack keeps a sample that comes a
little early (timer jitter) instead of skipping it and halving the rate.

The thread owns the sink. A sink that raises stops the logging (the error is kept and reported at close); the
session goes on: the viewer is a display, not a safety layer.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from runtime.contracts import ActionChunk, JointCommand, JointState, SafetyEvent, SafetyLog
from runtime.monotonic_clock import MONOTONIC

DRAIN_S = 0.05
RATE_SLACK = 0.2
KINDS = ("state", "command", "target", "action", "chunk", "frame", "event")


class ViewerSink(Protocol):
    """Where the viewer thread puts the samples (runtime/viewer/rerun_log.py RerunSink). Called from that thread only."""

    def state(self, t: float, q: np.ndarray) -> None: ...

    def command(self, t: float, q: np.ndarray) -> None: ...

    def target(self, t: float, pose: np.ndarray) -> None: ...

    def action(self, t: float, action: np.ndarray, t_obs: float) -> None: ...

    def chunk(self, chunk: ActionChunk) -> None: ...

    def frame(self, t: float, seq: int, image: np.ndarray) -> None: ...

    def event(self, event: SafetyEvent) -> None: ...

    def close(self) -> None: ...


@dataclass
class ViewerResult:
    """What close() says: per kind, how many samples reached the sink, were skipped by the rate limits, or were
    dropped because the queue was full (or after a sink error); and what the sink could not draw (its `skipped`)."""

    logged: dict[str, int]
    decimated: dict[str, int]
    dropped: dict[str, int]
    error: str | None
    where: str = ""
    skipped: dict[str, int] = field(default_factory=dict)

    def describe(self) -> str:
        kept = ", ".join(f"{v} {k}" for k, v in self.logged.items() if v) or "nothing"
        text = f"{self.where + ': ' if self.where else ''}{kept}"
        if sum(self.dropped.values()):
            text += "; dropped (queue full) " + ", ".join(f"{v} {k}" for k, v in self.dropped.items() if v)
        if sum(self.skipped.values()):
            text += "; not drawn " + ", ".join(f"{v} {k}" for k, v in self.skipped.items() if v)
        if self.error:
            text += f"; error: {self.error}"
        return text


class ViewerTap:
    """SessionTap producer side (module docstring) and the viewer thread, started at construction."""

    def __init__(
        self,
        sink: ViewerSink,
        *,
        safety_log: SafetyLog | None = None,
        frame_period_s: float = 0.2,
        scalar_hz: float = 50.0,
        queue_items: int = 4096,
        queue_frames: int = 4,
        where: str = "",
        clock: Callable[[], float] = MONOTONIC.now,
    ) -> None:
        if not (frame_period_s >= 0 and scalar_hz > 0 and queue_items > 0 and queue_frames > 0):
            raise ValueError("ViewerTap: frame_period_s >= 0, scalar_hz > 0 and positive queue sizes are needed")
        self.sink = sink
        self.safety_log = safety_log
        self.where = where
        self._clock = clock
        self._period = {"state": 1.0 / scalar_hz, "command": 1.0 / scalar_hz, "frame": float(frame_period_s)}
        self._due_t = {k: float("-inf") for k in self._period}
        self._items: deque = deque()
        self._frames: deque = deque()
        self._queue_items, self._queue_frames = queue_items, queue_frames
        self.logged = dict.fromkeys(KINDS, 0)
        self.decimated = dict.fromkeys(KINDS, 0)
        self.dropped = dict.fromkeys(KINDS, 0)
        self.error: str | None = None
        self._events_seen = 0
        self._closing = threading.Event()
        self._closed = False
        self._result: ViewerResult | None = None
        self._thread = threading.Thread(target=self._run, name="viewer-logger", daemon=True)
        self._thread.start()

    # ---------------------------------------------------------------------------------------------- producers
    def _due(self, kind: str, t: float) -> bool:
        """The rate limit of `kind` at sample time t (module docstring); counts a skipped sample."""
        period, due = self._period[kind], self._due_t[kind]
        if t < due - RATE_SLACK * period:
            self.decimated[kind] += 1
            return False
        self._due_t[kind] = due + period if t < due + period else t + period
        return True

    def _put(self, kind: str, row: tuple) -> None:
        if len(self._items) >= self._queue_items:
            self.dropped[kind] += 1
            return
        self._items.append((kind, row))

    def _open(self, kind: str) -> bool:
        if self._closed or self.error is not None:
            self.dropped[kind] += 1
            return False
        return True

    def state(self, s: JointState) -> None:
        if self._open("state") and self._due("state", s.t):
            self._put("state", (s.t, np.array(s.q, dtype=float)))

    def command(self, cmd: JointCommand) -> None:
        if self._open("command") and self._due("command", cmd.t):
            self._put("command", (cmd.t, np.array(cmd.q, dtype=float)))

    def target(self, t: float, pose: np.ndarray) -> None:
        if self._open("target"):
            self._put("target", (t, np.array(pose, dtype=float)))

    def action(self, t: float, action: np.ndarray, t_obs: float = float("nan")) -> None:
        if self._open("action"):
            self._put("action", (t, np.array(action, dtype=float), t_obs))

    def chunk(self, chunk: ActionChunk) -> None:
        if self._open("chunk"):
            self._put("chunk", (chunk,))

    def frame(self, t: float, seq: int, image: np.ndarray) -> None:
        """A camera frame the policy consumed (kept by reference, as the recorder does: the camera hands out a new
        array per frame)."""
        if not (self._open("frame") and self._due("frame", self._clock())):
            return
        if len(self._frames) >= self._queue_frames:
            self.dropped["frame"] += 1
            return
        self._frames.append((t, seq, image))

    # ---------------------------------------------------------------------------------------------- viewer thread
    def _run(self) -> None:
        while self.error is None:
            closing = self._closing.wait(DRAIN_S)
            try:
                self._drain()
            except Exception as e:  # noqa: BLE001 - a sink failure (a viewer gone, a full disk) or a bug: logging stops
                self.error = f"{type(e).__name__}: {e}"
                self._discard()
            if closing:
                break

    def _drain(self) -> None:
        sink = self.sink  # each sample carries its own time stamp: the order between the two queues does not matter
        while self._items:
            kind, row = self._items.popleft()
            getattr(sink, kind)(*row)
            self.logged[kind] += 1
        while self._frames:
            sink.frame(*self._frames.popleft())
            self.logged["frame"] += 1
        if self.safety_log is not None:
            events = self.safety_log.events[self._events_seen:]
            for e in events:
                sink.event(e)
            self._events_seen += len(events)
            self.logged["event"] += len(events)

    def _discard(self) -> None:
        for kind, _ in self._items:
            self.dropped[kind] += 1
        self.dropped["frame"] += len(self._frames)
        self._items.clear()
        self._frames.clear()

    # ---------------------------------------------------------------------------------------------- close
    def close(self, timeout_s: float = 10.0) -> ViewerResult:
        """Log what is queued and the last SafetyEvents, then close the sink (flush the file / the connection).
        Never raises; idempotent."""
        if self._result is not None:
            return self._result
        self._closed = True
        self._closing.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive() and self.error is None:
            self.error = f"the viewer thread did not finish within {timeout_s:g} s"
        if not self._thread.is_alive():
            try:
                self.sink.close()
            except Exception as e:  # noqa: BLE001 - reported, never raised into the session's tear-down
                self.error = self.error or f"closing the viewer: {type(e).__name__}: {e}"
        self._result = ViewerResult(dict(self.logged), dict(self.decimated), dict(self.dropped), self.error, self.where,
                                    dict(getattr(self.sink, "skipped", {})))
        return self._result
