"""How the calibration wizard moves the arm and reads it: the `WizardMotion` it talks to, and `ReadOnlyMotion`.

The wizard (calibration/wizard.py) never ticks a controller itself: it sends base-frame axis-angle deltas
(`apply_action`), lets time pass while the arm follows (`run_for`), and reads the measured state, the controller's
target, mode and safety events. Two implementations:

* `calibration/session_agent.py: SessionMotion` - the wizard as the motion source of a ControlSession (the same
  e-stop sources, watchdogs, driver-loss handling and brake on stop as cogact-run), on the session's clock: the
  monotonic one (cogact-calibrate) or simulated time (the tests: calibration/wizard_session.py builds both). It is
  the only way the wizard moves an arm.
* `ReadOnlyMotion` (here) - for --manual, where the user moves the arm and nothing is commanded: it reads the
  driver and the camera, and refuses every motion.
"""

from __future__ import annotations

import time
from typing import Protocol

import numpy as np

from runtime.contracts import CameraFrame, JointState, SafetyEvent
from runtime.contracts.devices import Camera, RobotDriver


class CalibrationAborted(RuntimeError):
    """The session ended under the wizard (e-stop, a signal, a lost link); the message is the session's reason."""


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


class ReadOnlyMotion:
    """`WizardMotion` for --manual: the measured state and the camera, on the wall clock; nothing is commanded
    (the motion calls raise RuntimeError: the manual procedure never makes them), so no controller and no session
    are needed."""

    def __init__(self, driver: RobotDriver) -> None:
        self.driver = driver
        self.dt = float(driver.command_period)
        self.policy_period = self.dt

    def begin(self, state: JointState) -> None:
        raise RuntimeError("--manual: the wizard does not move the arm")

    def now(self) -> float:
        return time.monotonic()

    def state(self) -> JointState:
        return self.driver.read_state()

    def target(self) -> tuple[np.ndarray, np.ndarray]:
        raise RuntimeError("--manual: there is no controller target")

    def apply_action(self, delta: np.ndarray) -> None:
        raise RuntimeError("--manual: the wizard does not move the arm")

    def run_for(self, duration: float) -> None:
        raise RuntimeError("--manual: the wizard does not move the arm")

    def n_events(self) -> int:
        return 0

    def events_since(self, n0: int) -> list[SafetyEvent]:
        return []

    def mode(self):
        return None

    def reason(self) -> str:
        return ""

    def frame(self, camera: Camera, timeout: float = 2.0) -> CameraFrame:
        return camera.read(timeout=timeout)  # the user has stopped the arm and pressed Enter: the next frame

    def check(self) -> None:
        pass
