"""Delta actions in a named frame -> a base-frame delta, and the rotation conversions they need.

A policy action is a 6-vector ``[dx, dy, dz, r1, r2, r3]``: a translation in metres and a rotation whose meaning
depends on the convention named in the robot YAML (``policy.rotation``):

* ``rpy``: roll, pitch, yaw with ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (fixed axes x, then y, then z; scipy's
  ``Rotation.from_euler("xyz", ...)`` with lower-case = extrinsic; transforms3d "sxyz"). CogACT, Bridge and Realman.
* ``axis_angle``: the rotation vector ``w = theta * u`` (Rodrigues: ``R = I + sin(theta) K + (1 - cos(theta)) K^2``
  with ``K = [u]_x``).

The action frame (``policy.action_frame``) says in which frame those vectors are expressed:

* ``base``: as is.
* ``camera``: with ``R_bc`` the camera's orientation in the base frame (hand-eye calibration ``T_base_cam``),
  ``dp_b = R_bc dp_c`` and ``dR_b = R_bc dR_c R_bc^T`` (a similarity transform; the translation of ``T_bc`` cancels
  for a delta). For a rotation vector this is exactly ``w_b = R_bc w_c``.
* ``ee``: relative to the current TCP orientation ``R_be``: the same similarity transform with ``R_be``, so that
  ``dR_b R_be = R_be dR_e`` (a body-frame rotation).

The base-frame delta is applied about the TCP point with base-aligned axes: ``R_next = dR_b R_prev`` and
``p_next = p_prev + dp_b``.

Everything here is plain numpy on 3x3 matrices (scipy's Rotation is ~20x slower per call, and this runs on the
policy step); the tests check it against scipy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

ActionFrameName = Literal["camera", "base", "ee"]
RotationConvention = Literal["rpy", "axis_angle"]

#: |cos(pitch)| below this is treated as gimbal lock when reading Euler angles back from a matrix
GIMBAL_EPS = 1e-9

_EYE3 = np.eye(3)
_EYE3.setflags(write=False)


# ------------------------------------------------------------------------------------------------ Euler (rpy)
def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """``R = Rz(yaw) Ry(pitch) Rx(roll)``, written out::

        [[cy cp, cy sp sr - sy cr, cy sp cr + sy sr],
         [sy cp, sy sp sr + cy cr, sy sp cr - cy sr],
         [  -sp,            cp sr,            cp cr]]
    """
    sr, cr = math.sin(roll), math.cos(roll)
    sp, cp = math.sin(pitch), math.cos(pitch)
    sy, cy = math.sin(yaw), math.cos(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_to_rpy(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rpy_to_matrix`, with pitch in [-pi/2, pi/2] and roll, yaw in (-pi, pi].

    From the matrix above: ``pitch = asin(-R20)``, ``roll = atan2(R21, R22)``, ``yaw = atan2(R10, R00)``.
    At gimbal lock (``cos(pitch) = 0``) only ``yaw - roll`` (pitch = +pi/2) or ``yaw + roll`` (pitch = -pi/2) is
    defined; we return ``roll = 0`` and ``yaw = atan2(-R01, R11)``, which is exact for both signs of pitch
    (with roll = 0 the matrix's second column is ``[-sy, cy, 0]``), so ``rpy_to_matrix(*matrix_to_rpy(R)) == R``.
    """
    s = -float(R[2, 0])
    s = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
    pitch = math.asin(s)
    cp = math.hypot(float(R[2, 1]), float(R[2, 2]))
    if cp > GIMBAL_EPS:
        roll = math.atan2(float(R[2, 1]), float(R[2, 2]))
        yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
        # asin loses accuracy near +-pi/2; atan2 of (sin, cos) does not
        pitch = math.atan2(s, cp)
    else:
        roll = 0.0
        yaw = math.atan2(-float(R[0, 1]), float(R[1, 1]))
    return np.array([roll, pitch, yaw])


# ------------------------------------------------------------------------------------------------ axis-angle
def rotvec_to_matrix(w: np.ndarray) -> np.ndarray:
    """Rodrigues: ``R = I + (sin t / t) W + ((1 - cos t) / t^2) W^2`` with ``W = [w]_x``, ``t = |w|``.

    The coefficients use their Taylor series below t = 1e-4 so the small-angle limit ``R = I + W`` is exact.
    """
    return rotvec_xyz_to_matrix(float(w[0]), float(w[1]), float(w[2]))


def rodrigues_coefficients(t2: float) -> tuple[float, float]:
    """``(sin t / t, (1 - cos t) / t^2)`` for ``t^2 = t2``, Rodrigues' two coefficients; their Taylor series below
    t = 1e-4, so the small-angle limit is exact."""
    if t2 < 1e-8:
        return 1.0 - t2 / 6.0, 0.5 - t2 / 24.0
    t = math.sqrt(t2)
    return math.sin(t) / t, (1.0 - math.cos(t)) / t2


def rotvec_xyz_to_matrix(wx: float, wy: float, wz: float) -> np.ndarray:
    """:func:`rotvec_to_matrix` of the rotation vector ``(wx, wy, wz)`` given as three floats."""
    a, b = rodrigues_coefficients(wx * wx + wy * wy + wz * wz)
    W = np.array([0.0, -wz, wy, wz, 0.0, -wx, -wy, wx, 0.0]).reshape(3, 3)
    return _EYE3 + a * W + b * (W @ W)


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rotvec_to_matrix`, angle in [0, pi].

    ``cos t = (tr R - 1) / 2`` and ``2 sin(t) u = vee(R - R^T)``. Near ``t = pi`` the antisymmetric part vanishes,
    so the axis is read from the symmetric part instead: ``R = cos t I + sin t [u]_x + (1 - cos t) u u^T`` gives
    ``u u^T = (sym(R) - cos t I) / (1 - cos t)``; take the column of the largest diagonal entry for accuracy and fix
    the sign of u with the (small) antisymmetric part.
    """
    c = (float(R[0, 0] + R[1, 1] + R[2, 2]) - 1.0) * 0.5
    c = 1.0 if c > 1.0 else (-1.0 if c < -1.0 else c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]], dtype=float)
    s = 0.5 * math.sqrt(float(v @ v))  # sin t >= 0
    t = math.atan2(s, c)
    if t < 1e-6:
        return 0.5 * v  # sin t / t -> 1
    if c > -0.99:
        return (t / (2.0 * s)) * v
    # near pi: u u^T = (sym(R) - cos t I) / (1 - cos t)
    Rs = np.asarray(R, dtype=float)
    uu = (0.5 * (Rs + Rs.T) - c * np.eye(3)) / (1.0 - c)
    i = int(np.argmax(np.diag(uu)))
    u = uu[:, i] / math.sqrt(max(uu[i, i], 1e-300))
    if float(u @ v) < 0.0:
        u = -u
    return t * u / np.linalg.norm(u)


def rotation_angle(R: np.ndarray) -> float:
    """The angle of a rotation matrix, in [0, pi] (robust at both ends via atan2):
    ``atan2(|vee(R - R^T)| / 2, (tr R - 1) / 2)``.

    Read as Python floats first (one ``tolist``; nine numpy scalar reads cost more than the arithmetic)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    c = (r00 + r11 + r22 - 1.0) * 0.5
    s = 0.5 * math.sqrt((r21 - r12) ** 2 + (r02 - r20) ** 2 + (r10 - r01) ** 2)
    return math.atan2(s, c)


def project_to_so3(R: np.ndarray) -> np.ndarray:
    """The nearest rotation matrix (polar decomposition via SVD), to remove drift from repeated products."""
    U, _, Vt = np.linalg.svd(R)
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt))
    return U @ D @ Vt


# ------------------------------------------------------------------------------------------------ deltas
def rotation_from_convention(r: np.ndarray, rotation: RotationConvention) -> np.ndarray:
    """The 3x3 rotation a policy's three rotation numbers stand for."""
    if rotation == "rpy":
        return rpy_to_matrix(float(r[0]), float(r[1]), float(r[2]))
    if rotation == "axis_angle":
        return rotvec_to_matrix(r)
    raise ValueError(f"policy.rotation must be 'rpy' or 'axis_angle', got {rotation!r}")


def rotation_to_convention(R: np.ndarray, rotation: RotationConvention) -> np.ndarray:
    """Three numbers in the named convention for a rotation matrix (inverse of :func:`rotation_from_convention`)."""
    if rotation == "rpy":
        return matrix_to_rpy(R)
    if rotation == "axis_angle":
        return matrix_to_rotvec(R)
    raise ValueError(f"policy.rotation must be 'rpy' or 'axis_angle', got {rotation!r}")


@dataclass(frozen=True)
class ActionFrame:
    """How to read one policy delta: its frame, its rotation convention and, for ``camera``, ``R_bc``.

    ``t_base_cam`` is the 4x4 camera pose in the base frame from hand-eye calibration (only its rotation matters).
    """

    frame: ActionFrameName = "base"
    rotation: RotationConvention = "rpy"
    t_base_cam: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.frame not in ("camera", "base", "ee"):
            raise ValueError(f"policy.action_frame must be camera, base or ee, got {self.frame!r}")
        if self.rotation not in ("rpy", "axis_angle"):
            raise ValueError(f"policy.rotation must be rpy or axis_angle, got {self.rotation!r}")
        if self.frame == "camera":
            if self.t_base_cam is None:
                raise ValueError("policy.action_frame is 'camera' but no hand-eye calibration (T_base_cam) was given")
            T = np.asarray(self.t_base_cam, dtype=float)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise ValueError(f"T_base_cam must be a finite 4x4 matrix, got shape {T.shape}")
            R = T[:3, :3]
            err = float(np.abs(R.T @ R - np.eye(3)).max())
            if err > 1e-4 or np.linalg.det(R) < 0.0:
                raise ValueError(f"T_base_cam's rotation is not a rotation matrix (|R^T R - I| = {err:.2e})")
            object.__setattr__(self, "t_base_cam", T.copy())

    @property
    def r_base_cam(self) -> np.ndarray:
        assert self.t_base_cam is not None
        return self.t_base_cam[:3, :3]

    def to_base(self, delta6: np.ndarray, r_base_tcp: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(dp_b, dR_b)``: the delta in the base frame. ``r_base_tcp`` is needed for the ``ee`` frame."""
        d = np.asarray(delta6, dtype=float)
        if d.shape != (6,):
            raise ValueError(f"a delta action has 6 numbers [dx, dy, dz, r1, r2, r3], got shape {d.shape}")
        dp = d[:3]
        dR = rotation_from_convention(d[3:], self.rotation)
        if self.frame == "base":
            return dp.copy(), dR
        if self.frame == "camera":
            Rf = self.r_base_cam
        else:
            if r_base_tcp is None:
                raise ValueError("an 'ee' frame delta needs the current TCP orientation")
            Rf = np.asarray(r_base_tcp, dtype=float)
        return Rf @ dp, Rf @ dR @ Rf.T

    def from_base(self, dp_b: np.ndarray, dR_b: np.ndarray, r_base_tcp: np.ndarray | None = None) -> np.ndarray:
        """The inverse of :meth:`to_base`: a base-frame delta as the policy would have written it."""
        if self.frame == "base":
            Rf = np.eye(3)
        elif self.frame == "camera":
            Rf = self.r_base_cam
        else:
            if r_base_tcp is None:
                raise ValueError("an 'ee' frame delta needs the current TCP orientation")
            Rf = np.asarray(r_base_tcp, dtype=float)
        dp = Rf.T @ np.asarray(dp_b, dtype=float)
        dR = Rf.T @ np.asarray(dR_b, dtype=float) @ Rf
        return np.concatenate([dp, rotation_to_convention(dR, self.rotation)])


def apply_delta(p: np.ndarray, R: np.ndarray, dp_b: np.ndarray, dR_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Compose a base-frame delta with a pose, about the TCP point with base-aligned axes:
    ``p_next = p + dp_b``, ``R_next = dR_b R``."""
    return np.asarray(p, dtype=float) + dp_b, dR_b @ np.asarray(R, dtype=float)
