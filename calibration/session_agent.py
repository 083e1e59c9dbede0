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
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from calibration.motion_link import CalibrationAborted
from calibration.wizard import WizardError
from runtime.contracts import CameraFrame, JointState, SafetyEvent
from runtime.contracts.devices import Camera, DriverError
from runtime.contracts.exit_codes import ExitCode

FRAME_POLL_S = 0.01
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
    stop). `procedure(self)` is the wizard's run; its return value is kept in `result`, a failure in `error`."""

    def __init__(self, control_hz: float, policy_period: float,
                 procedure: Callable[["SessionMotion"], Any] | None = None, stall_s: float = 5.0) -> None:
        self.dt = 1.0 / float(control_hz)
        self.policy_period = float(policy_period)
        self.procedure = procedure
        self.stall_s = float(stall_s)  # no control tick for this long while the session runs: give up
        self.result: Any = None
        self.error: BaseException | None = None
        self._cv = threading.Condition()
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
        self._thread = threading.Thread(target=self._run, name="calibration-wizard", daemon=True)
        self._thread.start()

    def step(self, now: float, state: JointState, motion) -> None:
        with self._cv:
            pending, self._pending = self._pending, []
        for delta in pending:
            motion.apply_action(delta, now)
        st = motion.status
        t = motion.target
        with self._cv:
            if self._events is None:
                self._events = motion.events
            if st.estop_latched and self._aborted is None:
                self._aborted = f"e-stop ({st.reason})"
                self._finished = (f"e-stop during calibration: {st.reason}", ExitCode.SAFETY_STOP)
            self._now, self._state = now, state
            self._target = (np.array(t.p, float), np.array(t.R, float))
            self._mode, self._reason = st.mode, st.reason
            self._cv.notify_all()

    def finished(self) -> tuple[str, ExitCode] | None:
        with self._cv:
            return self._finished

    def abort(self, reason: str) -> None:
        """The session is ending (any thread, signal handlers included: never blocks for long)."""
        with self._cv:
            if self._aborted is None:
                self._aborted = reason
            self._cv.notify_all()

    def stop(self, reason: str) -> None:
        """After the session's loop: abort the wizard if it still runs and wait for its thread."""
        self.abort(reason)
        if self._thread is not None:
            self._thread.join(JOIN_S)

    @property
    def aborted(self) -> str | None:
        with self._cv:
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
        with self._cv:
            if self._finished is None:
                self._finished = end

    # ------------------------------------------------------------------------------------------- wizard thread
    def _wait(self, ready: Callable[[], bool], timeout: float, what: str) -> None:
        """Wait (holding self._cv) until ready(); raise CalibrationAborted when the session ends first."""
        deadline = time.monotonic() + timeout
        while True:
            if self._aborted is not None:
                raise CalibrationAborted(self._aborted)
            if ready():
                return
            left = deadline - time.monotonic()
            if left <= 0:
                raise CalibrationAborted(f"the control loop did not tick for {timeout:.1f} s ({what})")
            self._cv.wait(min(left, 0.1))

    def begin(self, state: JointState) -> None:
        pass  # the session reset the controller at the measured state before it started the wizard

    def now(self) -> float:
        with self._cv:
            self._wait(lambda: self._state is not None, self.stall_s, "first state")
            return self._now

    def state(self) -> JointState:
        with self._cv:
            self._wait(lambda: self._state is not None, self.stall_s, "first state")
            return self._state

    def target(self) -> tuple[np.ndarray, np.ndarray]:
        with self._cv:
            self._wait(lambda: self._target is not None, self.stall_s, "first target")
            p, R = self._target
            return p.copy(), R.copy()

    def apply_action(self, delta: np.ndarray) -> None:
        with self._cv:
            if self._aborted is not None:
                raise CalibrationAborted(self._aborted)
            self._pending.append(np.asarray(delta, float).copy())

    def run_for(self, duration: float) -> None:
        with self._cv:
            self._wait(lambda: self._state is not None, self.stall_s, "first state")
            t_end = self._now + float(duration)
            while self._now < t_end - 1e-9:
                before = self._now
                self._wait(lambda: self._now > before, self.stall_s, "moving")

    def n_events(self) -> int:
        with self._cv:
            return 0 if self._events is None else len(self._events)

    def events_since(self, n0: int) -> list[SafetyEvent]:
        with self._cv:
            return [] if self._events is None else list(self._events.events[n0:])

    def mode(self):
        with self._cv:
            return self._mode

    def reason(self) -> str:
        with self._cv:
            return self._reason

    def frame(self, camera: Camera, timeout: float = 2.0) -> CameraFrame:
        """The first frame captured after now() (a newest-frame camera may still hold one from before the arm
        settled)."""
        t_after = self.now()
        deadline = time.monotonic() + timeout
        while True:
            self.check()
            latest = getattr(camera, "latest", None)
            f = latest() if latest is not None else camera.read(timeout=timeout)
            if f is not None and f.t >= t_after:
                return f
            if time.monotonic() > deadline:
                raise DriverError(f"camera: no frame taken after the arm settled within {timeout:.1f} s"
                                  + ("" if f is None else f" (newest is {t_after - f.t:.2f} s old)"))
            time.sleep(FRAME_POLL_S)

    def check(self) -> None:
        with self._cv:
            if self._aborted is not None:
                raise CalibrationAborted(self._aborted)
