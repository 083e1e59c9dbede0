"""Closed-form hand-eye solvers (OpenCV) for both mounts, and picking the most consistent one.

Both setups reduce to one equation per sample i,

    P_i Y = X B_i

with B_i = T_cam_board (board pose from PnP) and
  eye_to_hand (camera fixed, board on the gripper; both CogACT setups):
      P_i = T_base_tcp (from FK),  X = T_base_cam,  Y = T_tcp_board
  eye_in_hand (camera on the wrist, board fixed in the world):
      P_i = T_tcp_base = inv(T_base_tcp),  X = T_tcp_cam,  Y = T_base_board.
(eye_to_hand: T_base_tcp T_tcp_board = T_base_cam T_cam_board; eye_in_hand: T_base_tcp T_tcp_cam T_cam_board =
T_base_board, so inv(T_base_tcp) T_base_board = T_tcp_cam T_cam_board.)

cv2.calibrateHandEye solves G_i X B_i = const for X; here G_i = inv(P_i) is what OpenCV calls "gripper2base"
(for eye_to_hand that is base->gripper, the inverse of the robot pose, as OpenCV's docs prescribe) and B_i is
"target2cam". cv2.calibrateRobotWorldHandEye solves  cT_w(i) wT_b = cT_g gT_b(i), here with cT_w = B_i,
gT_b = P_i, so its outputs are wT_b = inv(Y) and cT_g = inv(X). Methods: Tsai-Lenz 1989, Park-Martin 1994,
Horaud-Dornaika 1995, Andreff 1999, Daniilidis 1999 (dual quaternions); Shah 2013 and Li 2010 (robot-world).

Consistency of a candidate X: Y is the mean of inv(P_i) X B_i; the residual of sample i is the pose difference
between P_i Y and X B_i (the board as the robot puts it vs as the camera sees it), in the camera-mount frame.
The score is median translation residual + L * median rotation residual, with L the median camera-to-board
distance (a rotation error of the camera moves the board by about L times its angle).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from calibration.transforms import inv_T, make_T, mean_pose, pose_error

HAND_EYE_METHODS = {
    "TSAI": cv2.CALIB_HAND_EYE_TSAI,
    "PARK": cv2.CALIB_HAND_EYE_PARK,
    "HORAUD": cv2.CALIB_HAND_EYE_HORAUD,
    "ANDREFF": cv2.CALIB_HAND_EYE_ANDREFF,
    "DANIILIDIS": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
ROBOT_WORLD_METHODS = {
    "SHAH": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH,
    "LI": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI,
}
MODES = ("eye_to_hand", "eye_in_hand")
MIN_SAMPLES = 3


class HandEyeError(ValueError):
    """The samples cannot give a hand-eye calibration (too few, degenerate motion, every solver failed)."""


@dataclass(frozen=True)
class HandEyeSolution:
    method: str
    X: np.ndarray  # camera pose in its mount: T_base_cam (eye_to_hand) or T_tcp_cam (eye_in_hand)
    Y: np.ndarray  # board pose in its mount: T_tcp_board (eye_to_hand) or T_base_board (eye_in_hand)
    residual_m: np.ndarray  # per sample
    residual_rad: np.ndarray  # per sample
    score: float


def mount_poses(T_base_tcp: Sequence[np.ndarray], mode: str) -> list[np.ndarray]:
    """P_i for the mode (see module docstring)."""
    if mode not in MODES:
        raise HandEyeError(f"mode {mode!r}: expected one of {MODES}")
    return [np.asarray(T, float) if mode == "eye_to_hand" else inv_T(np.asarray(T, float)) for T in T_base_tcp]


def board_in_mount(P: Sequence[np.ndarray], B: Sequence[np.ndarray], X: np.ndarray) -> np.ndarray:
    return mean_pose([inv_T(p) @ X @ b for p, b in zip(P, B)])


def consistency(P: Sequence[np.ndarray], B: Sequence[np.ndarray], X: np.ndarray, Y: np.ndarray):
    """Per-sample (translation m, rotation rad) between P_i Y and X B_i."""
    errs = np.array([pose_error(p @ Y, X @ b) for p, b in zip(P, B)])
    return errs[:, 0], errs[:, 1]


def _split(Ts: Sequence[np.ndarray]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    return [np.ascontiguousarray(T[:3, :3]) for T in Ts], [np.ascontiguousarray(T[:3, 3].reshape(3, 1)) for T in Ts]


def closed_form_solutions(P: list[np.ndarray], B: list[np.ndarray]) -> dict[str, np.ndarray]:
    """X from each OpenCV method that succeeds, by method name (TSAI, PARK, ..., SHAH, LI)."""
    # a method that gives up logs an error line from C++; the failure is handled here (the method is left out)
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        return _run_methods(P, B)
    finally:
        cv2.utils.logging.setLogLevel(level)


def _run_methods(P: list[np.ndarray], B: list[np.ndarray]) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    R_g, t_g = _split([inv_T(p) for p in P])
    R_t, t_t = _split(B)
    for name, flag in HAND_EYE_METHODS.items():
        try:
            R, t = cv2.calibrateHandEye(R_g, t_g, R_t, t_t, method=flag)
        except cv2.error:
            continue
        X = make_T(R, t)
        if np.all(np.isfinite(X)):
            out[name] = X
    R_w, t_w = _split(B)
    R_b, t_b = _split(P)
    for name, flag in ROBOT_WORLD_METHODS.items():
        try:
            _, _, R_cg, t_cg = cv2.calibrateRobotWorldHandEye(R_w, t_w, R_b, t_b, method=flag)
        except cv2.error:
            continue
        X = inv_T(make_T(R_cg, t_cg))
        if np.all(np.isfinite(X)):
            out[name] = X
    return out


def solve_all(P: Sequence[np.ndarray], B: Sequence[np.ndarray]) -> list[HandEyeSolution]:
    """Every closed-form solution, best (lowest score) first."""
    P, B = [np.asarray(p, float) for p in P], [np.asarray(b, float) for b in B]
    if len(P) != len(B):
        raise HandEyeError(f"{len(P)} robot poses but {len(B)} board poses")
    if len(P) < MIN_SAMPLES:
        raise HandEyeError(f"{len(P)} samples: hand-eye calibration needs at least {MIN_SAMPLES} (use 12-20)")
    length = float(np.median([np.linalg.norm(b[:3, 3]) for b in B]))
    sols = []
    for name, X in closed_form_solutions(P, B).items():
        Y = board_in_mount(P, B, X)
        rt, rr = consistency(P, B, X, Y)
        sols.append(HandEyeSolution(name, X, Y, rt, rr, float(np.median(rt) + length * np.median(rr))))
    if not sols:
        raise HandEyeError("every OpenCV hand-eye method failed on these samples (degenerate motion?)")
    return sorted(sols, key=lambda s: s.score)


def solve_hand_eye(T_base_tcp: Sequence[np.ndarray], T_cam_board: Sequence[np.ndarray], mode: str) -> HandEyeSolution:
    """The most consistent closed-form solution for the given mount."""
    return solve_all(mount_poses(T_base_tcp, mode), T_cam_board)[0]
