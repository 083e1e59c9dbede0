"""The calibration wizard as a motion source inside a ControlSession (runtime/session.py's SessionParts.agent).

The wizard's procedure (calibration/wizard.py) runs in its own thread; the session's control loop moves the arm:

    wizard thread                                   control thread (ControlSession._tick, every control period)
      apply_action(delta)  --- queued --->            step(now, state, motion): apply the queued deltas,
      run_for(s): wait until the session's clock                             snapshot state / target / mode,
        passes now + s     <-- snapshots --                                  latch an e-stop as the end
      frame(camera): a frame taken after now
      solve, refine, report, write the file
      -> finished(): (reason, exit code) ends the session (it brakes, stops the driver, disconnects)

So the arm moves under exactly what protects a policy run: the e-stop latch and its sources, the watchdogs, the
control-loop overrun brake, the driver-loss handling, the jerk-limited brake on stop and the driver's stop.
When the session ends first (e-stop, SIGINT / SIGTERM, a lost link), the wizard's next wait raises
CalibrationAborted with the session's reason: it stops where it is and writes nothing (`check()` runs right before
the file is written). An e-stop ends the calibration (exit code SAFETY_STOP); resetting it does not resume it.

The control thread never waits for the wizard: `step` only takes a lock held for a few assignments.

Time is the session's clock (runtime/contracts/clock.py): the wizard thread is started with `clock.start_thread` and
waits with `clock.wait`. On the monotonic clock (cogact-calibrate) that is a daemon thread and Event.wait. On
simulated time (runtime/sim_time/clock.py's SimClock) the wizard is a member of the clock: while it computes (pose
planning, detection, the solves) simulated time stands still, and it resumes at the first tick after the one it
waits for, so a run is deterministic and as fast as the physics allows (the calibration tests run this way).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from calibration.motion_link import CalibrationAborted
from calibration.wizard import WizardError
from runtime.contracts import CameraFrame, JointState, SafetyEvent
from runtime.contracts.clock import Clock
from runtime.contracts.devices import Camera, DriverError
from runtime.contracts.exit_codes import ExitCode
from runtime.monotonic_clock import MONOTONIC

FRAME_POLL_S = 0.01
WAIT_SLICE_S = 0.1  # the longest single wait: an abort is seen within it even if no tick wakes the wizard
WIZARD_NICE = 10
JOIN_S = 10.0


def _lower_priority() -> None:
    """The wizard's own computing (pose planning with an IK per candidate, detection, solves) runs at nice
    WIZARD_NICE, so it never takes the CPU from what keeps the link alive: the driver's receiver, the simulator."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), WIZARD_NICE)  # this thread only (Linux)
    except (OSError, AttributeError):
        pass


class SessionMotion:
    """`WizardMotion` over a running ControlSession, and the session's agent (start / step / finished / abort /
    stop). `procedure(self)` is the wizard's run; its return value is kept in `result`, a failure in `error`.
    `clock` must be the session's."""

    def __init__(self, control_hz: float, policy_period: float,
                 procedure: Callable[["SessionMotion"], Any] | None = None, stall_s: float = 5.0,
                 clock: Clock = MONOTONIC) -> None:
        self.dt = 1.0 / float(control_hz)
        self.policy_period = float(policy_period)
        self.procedure = procedure
        self.stall_s = float(stall_s)  # no control tick for this long (the clock's seconds) while the session runs
        self.clock = clock
        self.result: Any = None
        self.error: BaseException | None = None
        self._lock = threading.Lock()  # the snapshots and the pending deltas
        self._wake = threading.Event()  # set by every control tick and by abort(): the wizard's waits end on it
        self._now = float("-inf")
        self._state: JointState | None = None
        self._target: tuple[np.ndarray, np.ndarray] | None = None
        self._mode = None
        self._reason = ""
        self._events = None  # the controller's SafetyLog (append-only)
        self._pending: list[np.ndarray] = []
        self._aborted: str | None = None
        self._finished: tuple[str, ExitCode] | None = None
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------------------------------- control thread
    def start(self) -> None:
        if self.procedure is None:
            raise RuntimeError("SessionMotion.procedure is not set")
        self._thread = self.clock.start_thread(self._run, "calibration-wizard")

    def step(self, now: float, state: JointState, motion) -> None:
        with self._lock:
            pending, self._pending = self._pending, []
        for delta in pending:
            motion.apply_action(delta, now)
        st = motion.status
        t = motion.target
        with self._lock:
            if self._events is None:
                self._events = motion.events
            if st.estop_latched and self._aborted is None:
                self._aborted = f"e-stop ({st.reason})"
                self._finished = (f"e-stop during calibration: {st.reason}", ExitCode.SAFETY_STOP)
            self._now, self._state = now, state
            self._target = (np.array(t.p, float), np.array(t.R, float))
            self._mode, self._reason = st.mode, st.reason
        self._wake.set()

    def finished(self) -> tuple[str, ExitCode] | None:
        with self._lock:
            return self._finished

    def abort(self, reason: str) -> None:
        """The session is ending (any thread, signal handlers included: never blocks for long)."""
        with self._lock:
            if self._aborted is None:
                self._aborted = reason
        self._wake.set()

    def stop(self, reason: str) -> None:
        """After the session's loop (in the control thread): abort the wizard if it still runs, wait for its
        thread."""
        self.abort(reason)
        if self._thread is not None:
            self.clock.join(self._thread, JOIN_S)

    @property
    def aborted(self) -> str | None:
        with self._lock:
            return self._aborted

    def _run(self) -> None:
        _lower_priority()
        try:
            self.result = self.procedure(self)
            end = ("calibration done", ExitCode.TASK_DONE)
        except CalibrationAborted as e:
            end = (str(e), ExitCode.INTERRUPTED)
        except (WizardError, DriverError) as e:
            self.error = e
            end = (f"calibration failed: {e}", ExitCode.RUNTIME_ERROR)
        except Exception as e:  # noqa: BLE001 (a bug: kept with its traceback for the caller to show)
            self.error = e
            end = (f"calibration failed: {type(e).__name__}: {e}", ExitCode.RUNTIME_ERROR)
        with self._lock:
            if self._finished is None:
                self._finished = end

    # ------------------------------------------------------------------------------------------- wizard thread
    def _wait(self, ready: Callable[[], bool], timeout: float, what: str) -> None:
        """Wait on the session's clock until ready() (read under the lock); raise CalibrationAborted when the session
        ends first, or when no tick makes it true within `timeout`."""
        deadline = self.clock.now() + timeout
        while True:
            self._wake.clear()  # before the check: a tick between the check and the wait still ends the wait
            with self._lock:
                if self._aborted is not None:
                    raise CalibrationAborted(self._aborted)
                if ready():
                    return
            left = deadline - self.clock.now()
            if left <= 0:
                raise CalibrationAborted(f"the control loop did not tick for {timeout:.1f} s ({what})")
            self.clock.wait(self._wake, min(left, WAIT_SLICE_S))

    def _started(self) -> None:
        self._wait(lambda: self._state is not None, self.stall_s, "first state")

    def begin(self, state: JointState) -> None:
        pass  # the session reset the controller at the measured state before it started the wizard

    def now(self) -> float:
        self._started()
        with self._lock:
            return self._now

    def state(self) -> JointState:
        self._started()
        with self._lock:
            return self._state

    def target(self) -> tuple[np.ndarray, np.ndarray]:
        self._wait(lambda: self._target is not None, self.stall_s, "first target")
        with self._lock:
            p, R = self._target
            return p.copy(), R.copy()

    def apply_action(self, delta: np.ndarray) -> None:
        with self._lock:
            if self._aborted is not None:
                raise CalibrationAborted(self._aborted)
            self._pending.append(np.asarray(delta, float).copy())

    def run_for(self, duration: float) -> None:
        """Return once the session's clock has passed now + duration (ticks, not sleeps, move it on)."""
        t_end = self.now() + float(duration)
        while True:
            with self._lock:
                before = self._now
            if before >= t_end - 1e-9:
                return
            self._wait(lambda: self._now > before, self.stall_s, "moving")

    def n_events(self) -> int:
        with self._lock:
            return 0 if self._events is None else len(self._events)

    def events_since(self, n0: int) -> list[SafetyEvent]:
        with self._lock:
            return [] if self._events is None else list(self._events.events[n0:])

    def mode(self):
        with self._lock:
            return self._mode

    def reason(self) -> str:
        with self._lock:
            return self._reason

    def frame(self, camera: Camera, timeout: float = 2.0) -> CameraFrame:
        """The first frame captured after now() (a newest-frame camera may still hold one from before the arm
        settled). `timeout` is in the session clock's seconds."""
        t_after = self.now()
        deadline = self.clock.now() + timeout
        while True:
            self.check()
            latest = getattr(camera, "latest", None)
            f = latest() if latest is not None else camera.read(timeout=timeout)
            if f is not None and f.t >= t_after:
                return f
            if self.clock.now() > deadline:
                raise DriverError(f"camera: no frame taken after the arm settled within {timeout:.1f} s"
                                  + ("" if f is None else f" (newest is {t_after - f.t:.2f} s old)"))
            self._wake.clear()
            self.clock.wait(self._wake, FRAME_POLL_S)

    def check(self) -> None:
        with self._lock:
            if self._aborted is not None:
                raise CalibrationAborted(self._aborted)
