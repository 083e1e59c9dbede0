"""The asynchronous policy worker: camera -> policy client -> ensembler, on its own thread.

Every policy period the worker takes the camera's newest frame, asks the client for a chunk (blocking only its own
thread; the control loop never waits for the model) and hands the chunk, stamped with the frame's t_obs and its
arrival time t_received, to the ensembler (whose window is lock-protected). When inference takes longer than a
period the next request follows the reply at once, so the policy runs as fast as the model allows, at most once
per period.

The control loop reads `status(now)`:

    OK       a chunk arrived within watchdog.action_stale_s
    WAITING  no chunk yet since start (the arm has not moved; nothing to hold or brake from)
    HOLD     no chunk for action_stale_s                                        -> verdict action_stale
    BRAKE    no chunk for brake_after_s                                         -> verdict action_timeout
and back to OK when chunks return (a `recovered` transition, logged with how long the outage lasted). The reason
names the cause: the client's last error (timeout, server unavailable, garbage reply) or a frozen camera.

The worker only finds: the status carries the verdict (`PolicyStatus.verdict`), logged on the transition into its
state; what is done about it is the reaction table's (runtime/motion/reactions.py: action_stale holds the Cartesian
target, action_timeout brakes along a jerk-limited profile), carried out by the session's policy step.

Any exception from the client or the ensembler (PolicyTimeout, PolicyReplyError, InvalidChunk, or a bug) counts as
a failure and becomes the status reason; the thread keeps running, so a failure never silently stops the policy.

Camera frozen: the newest frame has the same seq as the last one used, or is older than watchdog.camera_stale_s.
No request is sent for it (a chunk from an old image adds nothing); the status reason says "camera frozen" with
the seq and the age, and a camera_stale verdict is logged once per episode of freezing (the chunks then age into
action_stale).
"""

from __future__ import annotations

import enum
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from runtime.config.schema import Watchdog
from runtime.contracts import CameraFrame, Observation, SafetyLog
from runtime.contracts.clock import Clock
from runtime.contracts.policy import PolicyClient
from runtime.ensemble.base import Ensembler
from runtime.monotonic_clock import MONOTONIC
from runtime.motion.reactions import Verdict


class PolicyState(str, enum.Enum):
    WAITING = "waiting"
    OK = "ok"
    HOLD = "hold"
    BRAKE = "brake"


#: the verdict of each state whose chunks are too old (its reaction: runtime/motion/reactions.py)
STALE_KINDS = {PolicyState.HOLD: "action_stale", PolicyState.BRAKE: "action_timeout"}


class FrameSource(Protocol):
    def latest(self) -> CameraFrame | None: ...


@dataclass(frozen=True)
class PolicyStatus:
    state: PolicyState
    reason: str
    action_age_s: float  # now - arrival of the newest chunk (inf before the first)
    policy_hz: float  # chunks per second over the recent window
    infer_ms_median: float  # client-side round trip per request, recent median
    server_infer_ms_median: float  # time inside the model, recent median
    chunks: int
    failures: int
    consecutive_failures: int
    last_error: str
    camera_frozen: bool
    verdict: Verdict | None = None  # HOLD: action_stale, BRAKE: action_timeout (with the reason); else None


@dataclass(frozen=True)
class Transition:
    t: float
    old: PolicyState
    new: PolicyState
    reason: str


class PolicyWorker:
    def __init__(
        self,
        camera: FrameSource | Callable[[], CameraFrame | None],
        client: PolicyClient,
        ensembler: Ensembler,
        instruction: str,
        period: float,
        watchdog: Watchdog | None = None,
        request_timeout: float | None = None,
        safety_log: SafetyLog | None = None,
        clock: Clock | Callable[[], float] = MONOTONIC,
        on_frame: Callable[[CameraFrame], None] | None = None,
    ) -> None:
        if not period > 0:
            raise ValueError(f"rates.policy_period_s must be > 0, got {period}")
        self._latest_frame = camera if callable(camera) else camera.latest
        self.client = client
        self.ensembler = ensembler
        self.instruction = instruction
        self.period = float(period)
        self.watchdog = watchdog or Watchdog()
        self.request_timeout = request_timeout
        self.safety_log = safety_log if safety_log is not None else SafetyLog()
        # a runtime.contracts.clock.Clock also runs the thread's schedule (simulated time: runtime/sim_time); a bare callable
        # only stamps the status, and the thread keeps the monotonic clock
        self._clock: Clock = clock if isinstance(clock, Clock) else MONOTONIC
        self.clock: Callable[[], float] = clock.now if isinstance(clock, Clock) else clock
        self.on_frame = on_frame  # each frame sent to the policy (cogact-run --record records it)
        self.transitions: list[Transition] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t_start = self.clock()
        self._t_last_chunk = float("nan")
        self._chunk_times: deque[float] = deque(maxlen=20)
        self._rtt_ms: deque[float] = deque(maxlen=50)
        self._server_ms: deque[float] = deque(maxlen=50)
        self.chunks = 0
        self.failures = 0
        self.consecutive_failures = 0
        self.last_error = ""
        self._last_seq: int | None = None
        self._camera_frozen = False
        self._camera_reason = ""
        self._state = PolicyState.WAITING
        self._outage_start = float("nan")

    # ---------------------------------------------------------------------------------------------- thread
    def start(self) -> "PolicyWorker":
        if self._thread is not None:
            raise RuntimeError("policy worker already started")
        self._t_start = self.clock()
        self._thread = self._clock.start_thread(self._run, "policy-worker")
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Stop after the request in flight (if any) returns or times out."""
        self._stop.set()
        if self._thread is not None:
            self._clock.join(self._thread, timeout)

    def _run(self) -> None:
        clock = self._clock
        t_next = clock.now()
        while not self._stop.is_set():
            self.step()
            t_next += self.period
            now = clock.now()
            if t_next < now:  # inference overran the period: go again now, do not try to catch up
                t_next = now
            clock.wait(self._stop, max(0.0, t_next - now))

    # ---------------------------------------------------------------------------------------------- one step
    def step(self) -> bool:
        """Capture, infer, hand over. True when a chunk reached the ensembler (also callable without the thread)."""
        frame = self._latest_frame()
        now = self.clock()
        if not self._frame_is_fresh(frame, now):
            self.status(now)
            return False
        assert frame is not None
        if self.on_frame is not None:
            self.on_frame(frame)
        obs = Observation(image=frame.image, t_obs=frame.t, instruction=self.instruction)
        t0 = time.perf_counter()
        try:
            chunk = self.client.infer(obs, self.request_timeout)
            self.ensembler.add(chunk)
        except Exception as e:  # noqa: BLE001 - PolicyError, InvalidChunk, or a bug: counted and named, never fatal
            with self._lock:
                self.failures += 1
                self.consecutive_failures += 1
                self.last_error = f"{type(e).__name__}: {e}"
            self.status(self.clock())
            return False
        rtt = (time.perf_counter() - t0) * 1e3
        with self._lock:
            t_recv = chunk.t_received if chunk.t_received == chunk.t_received else self.clock()
            self._t_last_chunk = t_recv
            self._chunk_times.append(t_recv)
            self._rtt_ms.append(rtt)
            if chunk.infer_ms == chunk.infer_ms:
                self._server_ms.append(chunk.infer_ms)
            self.chunks += 1
            self.consecutive_failures = 0
        self.status(self.clock())
        return True

    def _frame_is_fresh(self, frame: CameraFrame | None, now: float) -> bool:
        if frame is None:
            reason = "camera has delivered no frame yet"
            fresh = False
        elif self._last_seq is not None and frame.seq == self._last_seq:
            reason = f"camera frozen: frame seq {frame.seq} unchanged, frame age {now - frame.t:.2f} s"
            fresh = now - frame.t <= self.watchdog.camera_stale_s  # a repeat within the frame interval is normal
            if fresh:  # nothing new yet, but within the camera's allowance: skip this step, not frozen (yet)
                with self._lock:
                    self._camera_reason = f"no new camera frame (seq {frame.seq}, age {now - frame.t:.2f} s)"
                return False
        elif now - frame.t > self.watchdog.camera_stale_s:
            reason = (f"camera frozen: newest frame (seq {frame.seq}) is {now - frame.t:.2f} s old "
                      f"(> watchdog.camera_stale_s {self.watchdog.camera_stale_s} s)")
            fresh = False
        else:
            fresh, reason = True, ""
        with self._lock:
            if fresh:
                self._last_seq = frame.seq
                self._camera_frozen = False
                self._camera_reason = ""
                return True
            if not self._camera_frozen and frame is not None:
                self.safety_log.add(Verdict("camera_stale", reason).event(now))
            self._camera_frozen = frame is not None
            self._camera_reason = reason
        return False

    # ---------------------------------------------------------------------------------------------- status
    def status(self, now: float | None = None) -> PolicyStatus:
        """What the control loop should do now (thread-safe; records transitions and SafetyEvents)."""
        now = self.clock() if now is None else now
        with self._lock:
            have = self._t_last_chunk == self._t_last_chunk
            age = now - self._t_last_chunk if have else float("inf")
            cause = self._camera_reason or self.last_error or "no chunk from the policy"
            if not have:
                state = PolicyState.WAITING
                reason = f"no chunk yet after {now - self._t_start:.1f} s ({cause})"
            elif age > self.watchdog.brake_after_s:
                state = PolicyState.BRAKE
                reason = f"no fresh chunk for {age:.2f} s (> brake_after_s {self.watchdog.brake_after_s}): {cause}"
            elif age > self.watchdog.action_stale_s:
                state = PolicyState.HOLD
                reason = f"no fresh chunk for {age:.2f} s (> action_stale_s {self.watchdog.action_stale_s}): {cause}"
            else:
                state, reason = PolicyState.OK, ""
            kind = STALE_KINDS.get(state)
            verdict = None if kind is None else Verdict(kind, reason)
            self._transition(state, verdict, reason, now)
            times = list(self._chunk_times)
            hz = (len(times) - 1) / (times[-1] - times[0]) if len(times) >= 2 and times[-1] > times[0] else 0.0
            return PolicyStatus(
                state=state, reason=reason, action_age_s=age, policy_hz=hz,
                infer_ms_median=statistics.median(self._rtt_ms) if self._rtt_ms else float("nan"),
                server_infer_ms_median=statistics.median(self._server_ms) if self._server_ms else float("nan"),
                chunks=self.chunks, failures=self.failures, consecutive_failures=self.consecutive_failures,
                last_error=self.last_error, camera_frozen=self._camera_frozen, verdict=verdict)

    def _transition(self, state: PolicyState, verdict: Verdict | None, reason: str, now: float) -> None:
        """Record a change of state; the one into HOLD or BRAKE logs its verdict."""
        old = self._state
        if state == old or self._stop.is_set():  # a stopped worker has no outage to report (the session is over)
            return
        self._state = state
        if verdict is not None:
            if state is PolicyState.HOLD or old is not PolicyState.HOLD:  # HOLD -> BRAKE: the same outage
                self._outage_start = now
            self.safety_log.add(verdict.event(now))
        elif state == PolicyState.OK and old in (PolicyState.HOLD, PolicyState.BRAKE):
            reason = f"chunks are back after {now - self._outage_start:.2f} s ({old.value})"
        self.transitions.append(Transition(now, old, state, reason))
