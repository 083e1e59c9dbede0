"""How the calibration wizard moves the arm and reads it: the `WizardMotion` it talks to, and `DirectMotion`.

The wizard (calibration/wizard.py) never ticks a controller itself: it sends base-frame axis-angle deltas
(`apply_action`), lets time pass while the arm follows (`run_for`), and reads the measured state, the controller's
target, mode and safety events. Two implementations:

* `calibration/session_agent.py: SessionMotion` - the wizard as a motion source inside a ControlSession (the same
  e-stop sources, watchdogs, driver-loss handling and brake on stop as cogact-run). cogact-calibrate always uses it
  to move an arm, real or simulated.
* `DirectMotion` (here) - the runtime's MotionController ticked against the driver on the caller's clock, with no
  session around it. For lock-step simulation in the tests (drivers/mujoco_inprocess.py stepping MuJoCo per command,
  `SimulationClock`: thousands of ticks in seconds of wall time), and for --manual, where nothing is commanded and
  only `state()` is used.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol

import numpy as np

from runtime.contracts import CameraFrame, JointState, SafetyEvent
from runtime.contracts.devices import Camera, RobotDriver


class CalibrationAborted(RuntimeError):
    """The session ended under the wizard (e-stop, a signal, a lost link); the message is the session's reason."""


class Clock(Protocol):
    def now(self) -> float: ...

    def wait_until(self, t: float) -> None: ...


class MonotonicClock:
    """Wall time (time.monotonic, the clock drivers stamp JointState.t with)."""

    def now(self) -> float:
        return time.monotonic()

    def wait_until(self, t: float) -> None:
        dt = t - time.monotonic()
        if dt > 0:
            time.sleep(dt)


class SimulationClock:
    """Lock-step simulated time: `now` is the physics clock; waiting advances the physics (idle ticks).
    With drivers that step the physics on every command (drivers/mujoco_inprocess.py), a tick already moved
    time by one command period and waiting costs nothing."""

    def __init__(self, time_fn: Callable[[], float], idle_step: Callable[[], None]) -> None:
        self._time = time_fn
        self._idle = idle_step

    def now(self) -> float:
        return float(self._time())

    def wait_until(self, t: float) -> None:
        while self._time() < t - 1e-9:
            self._idle()


class WizardMotion(Protocol):
    """What the wizard needs from whatever moves the arm (times in the link's clock, seconds)."""

    dt: float  # control period
    policy_period: float  # one delta per this period, as a policy sends them

    def begin(self, state: JointState) -> None: ...  # start holding the arm where `state` says it is

    def now(self) -> float: ...

    def state(self) -> JointState: ...  # the newest measured state

    def target(self) -> tuple[np.ndarray, np.ndarray]: ...  # the controller's target (p, R) in the base frame

    def apply_action(self, delta: np.ndarray) -> None: ...  # a base-frame [dp, axis-angle] delta

    def run_for(self, duration: float) -> None: ...  # the arm follows for `duration`

    def n_events(self) -> int: ...

    def events_since(self, n0: int) -> list[SafetyEvent]: ...

    def mode(self): ...  # runtime.motion.controller.Mode

    def reason(self) -> str: ...  # why the controller is braking / stopped

    def frame(self, camera: Camera, timeout: float = 2.0) -> CameraFrame: ...  # a frame taken after now()

    def check(self) -> None: ...  # raise CalibrationAborted when the motion can no longer go on


def calibration_config(cfg):
    """The robot config with actions in the base frame as axis-angle (the camera is what we are calibrating)."""
    policy = cfg.policy.model_copy(update={"action_frame": "base", "rotation": "axis_angle"})
    return cfg.model_copy(update={"policy": policy})


class DirectMotion:
    """The runtime's motion stack (MotionController.from_config: target limits, IK, safety-filter QP,
    ruckig, final guard) ticked against `driver` at the control rate on `clock`."""

    def __init__(self, cfg, driver: RobotDriver, kinematics, clock: Clock | None = None,
                 control_hz: float | None = None) -> None:
        self.cfg, self.driver, self.kin = cfg, driver, kinematics
        self.clock = clock or MonotonicClock()
        self.control_hz = control_hz
        self.controller = None
        self.dt = 1.0 / float(control_hz or cfg.rates.control_hz)
        self.policy_period = float(cfg.rates.policy_period_s)

    def begin(self, state: JointState) -> None:
        from runtime.motion.controller import MotionController  # placo: the wizard's --manual path never needs it

        self.controller = MotionController.from_config(calibration_config(self.cfg), self.kin, None,
                                                       control_hz=self.control_hz)
        self.controller.reset(state)
        self.dt = self.controller.dt
        self.policy_period = self.controller.policy_period

    def now(self) -> float:
        return self.clock.now()

    def state(self) -> JointState:
        return self.driver.read_state()

    def target(self) -> tuple[np.ndarray, np.ndarray]:
        t = self.controller.target
        return np.array(t.p, float), np.array(t.R, float)

    def apply_action(self, delta: np.ndarray) -> None:
        self.controller.apply_action(np.asarray(delta, float), self.clock.now())

    def _tick(self, t: float) -> None:
        state = self.driver.read_state()
        self.driver.command(self.controller.tick(state, t))

    def run_for(self, duration: float) -> None:
        dt = self.controller.dt
        t = self.clock.now()
        t_end = t + duration
        while t < t_end:
            self._tick(t)
            t += dt
            self.clock.wait_until(t)
            t = max(t, self.clock.now())

    def n_events(self) -> int:
        return len(self.controller.events)

    def events_since(self, n0: int) -> list[SafetyEvent]:
        return list(self.controller.events.events[n0:])

    def mode(self):
        return self.controller.status.mode

    def reason(self) -> str:
        return self.controller.status.reason

    def frame(self, camera: Camera, timeout: float = 2.0) -> CameraFrame:
        return camera.read(timeout=timeout)  # lock-step and --manual: the camera renders / reads on demand

    def check(self) -> None:
        pass
