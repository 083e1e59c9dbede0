"""One builder for every stack: ``build_session_parts`` assembles what a ControlSession runs, the same way for
cogact-run (runtime/app.py), simulated time (runtime/sim_time/session.py), the in-process harness of the tests and
benchmarks (sim_mocks/inprocess_session.py) and the calibration wizard (calibration/wizard_cli.py).

The caller makes the parts that differ between those settings and passes them in - the swappable parts:

    driver     the arm (``connect_driver``): a controller's driver, the simulator's, the in-process MuJoCo one
    camera     where frames come from (started); ``frames`` if the policy worker should grab them another way
    client     the policy source: remote, an in-process model, the scripted expert; None when an agent drives
    clock      the session's clock: the monotonic one, or simulated time's SimClock
    gripper    the gripper channel (``make_gripper``): a GripperCommander over the arm's or the CAN gripper, or an
               inline one
    agent      a motion source instead of the policy (the calibration wizard, calibration/session_agent.py)

The builder makes the rest, one way for all of them: the kinematics and the motion core with the YAML's tuning
(``motion:``), the ensembler (the adaptive K from the policy's statistics when the YAML leaves ``horizon_k`` open),
the gripper mapping, the policy worker that feeds the ensembler, and the e-stop latch unless one is given. Start-up
of the parts, tear-down and the ControlSession's own options (duration, status line) stay with the caller.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from policy.transport.statistics_meta import statistics_block
from runtime.config.schema import RobotConfig
from runtime.contracts import CameraFrame, JointState
from runtime.contracts.clock import Clock
from runtime.contracts.devices import Camera, RobotDriver
from runtime.contracts.policy import PolicyClient
from runtime.ensemble.base import Ensembler
from runtime.ensemble.factory import build_ensembler
from runtime.estop import EStopLatch
from runtime.gripper import GripperMapper
from runtime.monotonic_clock import MONOTONIC
from runtime.policy_worker import PolicyWorker

if TYPE_CHECKING:
    from runtime.contracts.exit_codes import ExitCode
    from runtime.motion.controller import MotionController
    from runtime.sim_launcher import SimProcess
    from runtime.viewer.tap import SessionTap


class GripperChannel(Protocol):
    """Where the session sends gripper requests (runtime/gripper/): GripperCommander over the arm's or the CAN
    gripper (its own thread: some vendors block), NoGripper for an arm without one, or, on simulated time,
    runtime/sim_time/session.py's InlineGripper."""

    def request(self, opening: float, force: float | None = None) -> None: ...

    def close(self) -> None: ...


class MotionAgent(Protocol):
    """A motion source run instead of the policy worker (the calibration wizard, calibration/session_agent.py; the
    calls and their threads: runtime/session.py's docstring)."""

    def start(self) -> None: ...

    def step(self, now: float, state: JointState, motion: MotionController) -> None: ...

    def finished(self) -> tuple[str, ExitCode] | None: ...

    def abort(self, reason: str) -> None: ...

    def stop(self, reason: str) -> None: ...


@dataclass
class SessionParts:
    """Everything a ControlSession runs (``build_session_parts`` makes it). A session runs either the policy
    (worker + ensembler + gripper_mapper) or an agent."""

    cfg: RobotConfig
    driver: RobotDriver
    camera: Camera
    motion: MotionController
    ensembler: Ensembler | None  # None with an agent
    gripper_mapper: GripperMapper | None  # None with an agent
    gripper: GripperChannel
    worker: PolicyWorker | None  # None with an agent
    estop_latch: EStopLatch
    t_base_cam: np.ndarray | None
    recorder: SessionTap | None = None  # the recorder and / or the viewer, at their hand-over points
    task_checker: Callable[[], tuple[bool, str]] | None = None
    sim: SimProcess | None = None  # the simulator process of a sim profile run by cogact-run
    zenoh: Any = None  # the zenoh session (zenoh.Session) the parts share, if any
    extras: dict = field(default_factory=dict)
    agent: MotionAgent | None = None


class RecordingEnsembler:
    """Hands each chunk to the recorder (or the session's taps: runtime/viewer/tap.py) on its way into the ensembler
    (--record, --view)."""

    def __init__(self, inner, recorder) -> None:
        self.inner, self.recorder = inner, recorder

    def add(self, chunk) -> bool:
        self.recorder.chunk(chunk)
        return self.inner.add(chunk)

    def __getattr__(self, name):
        return getattr(self.inner, name)


def motion_core(cfg: RobotConfig, t_base_cam: np.ndarray | None) -> MotionController:
    """The arm's kinematics (its URDF, the YAML's TCP frame) and the motion core with the YAML's ``motion:`` tuning."""
    from runtime.kinematics import ArmKinematics  # pinocchio and placo: imported once a YAML has passed
    from runtime.motion.controller import MotionController  # placo: likewise

    kin = ArmKinematics.from_model(cfg.robot.model, cfg.robot.tcp_frame)
    return MotionController.from_config(cfg, kin, t_base_cam)


def session_ensembler(cfg: RobotConfig, client: PolicyClient) -> Ensembler:
    """The YAML's ensembler; an adaptive one without ``horizon_k`` takes K from the policy's statistics."""
    pol = cfg.policy
    stats = None
    if pol.ensemble.kind == "adaptive" and pol.ensemble.horizon_k is None:
        stats = statistics_block(client.meta(), pol.unnorm_key or None)
    return build_ensembler(pol.ensemble, cfg.rates.policy_period_s, stats)


def build_session_parts(
    cfg: RobotConfig,
    *,
    camera: Camera,
    connect_driver: Callable[[], RobotDriver],
    make_gripper: Callable[[RobotDriver], GripperChannel],
    client: PolicyClient | None = None,
    agent: MotionAgent | None = None,
    instruction: str = "",
    clock: Clock = MONOTONIC,
    frames: Callable[[], CameraFrame | None] | None = None,
    t_base_cam: np.ndarray | None = None,
    motion_cfg: RobotConfig | None = None,
    make_taps: Callable[[MotionController, Ensembler | None], SessionTap | None] | None = None,
    record_chunks: bool = True,
    estop_latch: EStopLatch | None = None,
    task_checker: Callable[[], tuple[bool, str]] | None = None,
    sim: SimProcess | None = None,
    zenoh: Any = None,
) -> SessionParts:
    """Every part of a session for ``cfg`` around the swappable ones (module docstring). Exactly one of ``client``
    (the policy drives) and ``agent`` (it drives instead) is given.

    The order is cogact-run's, so that whatever can fail does so before the arm is touched: the motion core (from
    ``motion_cfg`` when it is not ``cfg``: the wizard's actions are in the base frame), the ensembler, ``make_taps``
    (the recorder and / or the viewer, which record the motion core's events and the ensemble's settings), the
    policy worker, then ``connect_driver()`` and ``make_gripper(driver)``. The frames the policy consumes go to the
    taps' ``frame``; with ``record_chunks`` every chunk also goes to their ``chunk`` on its way into the ensembler."""
    if (client is None) == (agent is None):
        raise ValueError("build_session_parts needs a policy client or an agent, not both or neither")
    motion = motion_core(motion_cfg if motion_cfg is not None else cfg, t_base_cam)
    ensembler = session_ensembler(cfg, client) if client is not None else None
    taps = make_taps(motion, ensembler) if make_taps is not None else None
    mapper = worker = None
    if client is not None:
        assert ensembler is not None
        worker = _policy_worker(cfg, client, ensembler, frames or camera, instruction, motion, clock, taps,
                                record_chunks)
        mapper = GripperMapper(cfg.gripper)
    driver = connect_driver()
    gripper = make_gripper(driver)
    return SessionParts(cfg=cfg, driver=driver, camera=camera, motion=motion, ensembler=ensembler,
                        gripper_mapper=mapper, gripper=gripper, worker=worker,
                        estop_latch=estop_latch if estop_latch is not None else EStopLatch(), t_base_cam=t_base_cam,
                        recorder=taps, task_checker=task_checker, sim=sim, zenoh=zenoh, agent=agent)


def _policy_worker(cfg: RobotConfig, client: PolicyClient, ensembler: Ensembler, frames, instruction: str,
                   motion: MotionController, clock: Clock, taps: SessionTap | None,
                   record_chunks: bool) -> PolicyWorker:
    """The thread that asks the policy for chunks and feeds them to the ensembler (runtime/policy_worker.py)."""
    ensembler_in = RecordingEnsembler(ensembler, taps) if record_chunks and taps is not None else ensembler
    on_frame = getattr(taps, "frame", None)  # the frames the policy consumed (cogact-run --record)
    return PolicyWorker(frames, client, ensembler_in, instruction, cfg.rates.policy_period_s, cfg.watchdog,
                        request_timeout=cfg.policy.request_timeout_s, safety_log=motion.events, clock=clock,
                        on_frame=None if on_frame is None else (lambda f: on_frame(f.t, f.seq, f.image)))
