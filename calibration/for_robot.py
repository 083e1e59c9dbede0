"""The hand-eye transform a robot YAML names: ``calibration.file`` read and checked the way a session needs it.

Camera-frame actions (``policy.action_frame: camera``) go through ``T_base_cam``, so for them the file is required,
must exist, must be of the YAML's ``calibration.mode`` and must be eye-to-hand (an eye-in-hand camera moves with the
arm, so its pose in the base frame is not one matrix). For base- or ee-frame actions a missing file is only a
warning. The age and camera-serial checks of ``calibration_warnings`` are reported through ``warn``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from calibration.result_file import CalibrationFileError, calibration_warnings, load_calibration

if TYPE_CHECKING:  # types only: calibration does not need the config package to import
    from runtime.config.load import LoadedConfig
    from runtime.config.schema import RobotConfig


class HandEyeSetupError(ValueError):
    """The robot YAML's calibration cannot serve its action frame; the message names the file and the fix."""


def load_t_base_cam(loaded: LoadedConfig, cfg: RobotConfig, camera_serial: str,
                    warn: Callable[[str], None]) -> np.ndarray | None:
    """``T_base_cam`` (4x4) for the YAML's camera-frame actions, or None when the action frame does not need it.

    Raises HandEyeSetupError when the action frame needs a transform the file cannot give."""
    if not cfg.calibration.file:
        if cfg.policy.action_frame == "camera":
            raise HandEyeSetupError(f"{loaded.path}: policy.action_frame is 'camera' but calibration.file is empty: "
                                    f"run cogact-calibrate --robot {cfg.name}")
        return None
    path = loaded.resolve(cfg.calibration.file)
    if not path.is_file():
        if cfg.policy.action_frame == "camera":
            raise HandEyeSetupError(f"calibration file {path} not found (calibration.file in {loaded.path}): "
                                    f"run cogact-calibrate --robot {cfg.name}")
        warn(f"calibration file {path} not found; the policy's action frame is {cfg.policy.action_frame!r}, "
             "so it is not needed")
        return None
    try:
        cal = load_calibration(path)
    except CalibrationFileError as e:
        raise HandEyeSetupError(str(e)) from None
    if cal.mode != cfg.calibration.mode:
        raise HandEyeSetupError(f"{path}: calibration mode {cal.mode!r} but the robot YAML says "
                                f"calibration.mode = {cfg.calibration.mode!r}")
    for w in calibration_warnings(cal, cfg.calibration.max_age_hours, camera_serial):
        warn(w)
    if cal.mode == "eye_in_hand":
        raise HandEyeSetupError(f"{path}: eye-in-hand calibrations are not supported for camera-frame actions yet "
                                "(the camera moves with the arm)")
    return np.asarray(cal.T_cam, dtype=float)
