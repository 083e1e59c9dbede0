"""The calibration wizard as the motion source of a ControlSession, assembled by runtime/stack.py's builder.

    wizard_session(cfg, camera=, kinematics=, connect_driver=, make_gripper=, clock=, ...) -> WizardSession

The one way the wizard moves an arm (calibration/session_agent.py says how the two threads meet):

    cogact-calibrate   calibration/wizard_cli.py: the monotonic clock, the YAML's driver and cameras, the e-stop
                       latch and its sources, the simulator process for a sim profile
    the tests          simulated time (runtime/sim_time/clock.py's SimClock, the in-process MuJoCo arm stepped in
                       lock-step with the control ticks: thousands of ticks in seconds of wall time), or the wall
                       clock over the in-process arm (the e-stop and link-loss tests)

The session's motion core is built from `calibration_config(cfg)`: the wizard's deltas are base-frame axis-angle
(the camera is what is being calibrated).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from calibration.motion_link import calibration_config
from calibration.session_agent import SessionMotion
from calibration.wizard import CalibrationWizard, WizardOptions
from runtime.config.schema import RobotConfig
from runtime.contracts.clock import Clock
from runtime.contracts.devices import Camera, CameraIntrinsics, RobotDriver
from runtime.estop import EStopLatch
from runtime.monotonic_clock import MONOTONIC
from runtime.session import ControlSession, SessionOutcome
from runtime.stack import GripperChannel, SessionParts, build_session_parts
from runtime.status_line import StatusPrinter

Procedure = Callable[[CalibrationWizard, SessionMotion], Any]


def _whole_run(wizard: CalibrationWizard, _motion: SessionMotion) -> Any:
    return wizard.run()


@dataclass
class WizardSession:
    """A built session whose motion source is the wizard; `run()` runs it to its end (the wizard done, failed or
    aborted, an e-stop, a signal, a lost link). The wizard's WizardResult is then `agent.result`, its failure
    `agent.error`."""

    session: ControlSession
    agent: SessionMotion
    wizard: CalibrationWizard
    parts: SessionParts

    def run(self) -> SessionOutcome:
        return self.session.run()


def wizard_session(
    cfg: RobotConfig,
    *,
    camera: Camera,
    kinematics: Any,
    connect_driver: Callable[[], RobotDriver],
    make_gripper: Callable[[RobotDriver], GripperChannel],
    out_path: str | Path | None = None,
    options: WizardOptions | None = None,
    say: Callable[[str], None] = print,
    intrinsics: CameraIntrinsics | None = None,
    procedure: Procedure = _whole_run,
    clock: Clock = MONOTONIC,
    estop_latch: EStopLatch | None = None,
    sim: Any = None,
    zenoh: Any = None,
) -> WizardSession:
    """Build (in cogact-run's order: the motion core, then the driver and the gripper channel) a session on `clock`
    whose agent runs `procedure(wizard, motion)`, by default the whole calibration. Raises before the arm moves."""
    agent = SessionMotion(cfg.rates.control_hz, cfg.rates.policy_period_s, clock=clock)
    parts = build_session_parts(cfg, camera=camera, agent=agent, motion_cfg=calibration_config(cfg), clock=clock,
                                connect_driver=connect_driver, make_gripper=make_gripper, estop_latch=estop_latch,
                                sim=sim, zenoh=zenoh)
    wizard = CalibrationWizard(cfg, agent, camera, kinematics, out_path, options, say=say, intrinsics=intrinsics)
    agent.procedure = lambda motion: procedure(wizard, motion)
    session = ControlSession(parts, status=StatusPrinter(enabled=False), clock=clock)
    return WizardSession(session, agent, wizard, parts)
