"""The viewer of one cogact-run session (runtime/app.py attaches it where the recorder is attached)."""

from __future__ import annotations

from typing import Callable

import numpy as np

from runtime.config.schema import RobotConfig
from runtime.contracts import SafetyLog
from runtime.kinematics import ArmKinematics
from runtime.monotonic_clock import MONOTONIC
from runtime.motion.frames import ActionFrame
from runtime.viewer.queue import ViewerTap
from runtime.viewer.rerun_log import RerunSink, open_recording

SCALAR_HZ = 50.0


def start_viewer(cfg: RobotConfig, t_base_cam: np.ndarray | None, safety_log: SafetyLog, view: str | None,
                 save: str | None, log: Callable[[str], None]) -> ViewerTap:
    """A ViewerTap streaming the session to rerun: `view` (runtime.viewer.rerun_log.SPAWN or a viewer URL) and/or
    the .rrd file `save`. Its own kinematics and action frame (the policy's, with the session's T_base_cam); images
    at most once per policy period, joints and TCP at min(50 Hz, control rate). Raises ViewerError."""
    kin = ArmKinematics.from_model(cfg.robot.model, cfg.robot.tcp_frame)  # the viewer thread's own (not shared)
    frame = ActionFrame(cfg.policy.action_frame, cfg.policy.rotation, t_base_cam)
    lo, hi = cfg.joint_limits()
    rec, where = open_recording(view, save, name=f"cogact-run {cfg.name}")
    sink = RerunSink(rec, kin, frame, lo, hi, t0=MONOTONIC.now())
    tap = ViewerTap(sink, safety_log=safety_log, frame_period_s=cfg.rates.policy_period_s,
                    scalar_hz=min(SCALAR_HZ, float(cfg.rates.control_hz)), where=where)
    log(f"viewer: streaming to {where}")
    return tap
