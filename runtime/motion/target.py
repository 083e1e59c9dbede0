"""The Cartesian TCP target: per-step caps, composition, workspace clamp, lead bound, and its interpolation.

Safety layers 1-2 of docs/architecture.md live here. One policy step turns a base-frame delta ``(dp, dR)`` into a
new target pose in this order (each check emits a CLAMP verdict when it acts, runtime/motion/reactions.py):

1. caps: ``|dp| <= max_step_translation_m`` and ``angle(dR) <= max_step_rotation_rad``; a delta over a cap is scaled
   down along its own direction (``dp * cap / |dp|``; ``exp(log(dR) * cap / angle)``) so its direction survives.
2. composition from the **previous target** (not the noisy measured pose, which would make the target wander with
   measurement noise and tracking lag): ``p = p_prev + dp``, ``R = dR R_prev``.
3. lead bound: the target may not be farther than ``max_target_lead_m`` / ``_rad`` from the measured TCP pose; it is
   pulled back on the segment (position) / geodesic (orientation) towards the measured pose.
4. workspace: ``p`` is clamped into the box ``[min, max]`` whose floor is raised to the table plane
   ``table_height_m + table_clearance_m``. The clamp (a projection onto a convex set containing the measured pose)
   comes last because it never increases the distance to a point inside the box, so it keeps step 3's bound.

The interpolator spreads one step over the policy period: ``p(s) = p0 + s (p1 - p0)`` and the geodesic (slerp)
``R(s) = exp(s log(R1 R0^T)) R0`` with ``s = clip((t - t0) / T, 0, 1)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from runtime.limits import RobotLimits
from runtime.motion.frames import (matrix_to_rotvec, rodrigues_coefficients, rotation_angle, rotvec_to_matrix,
                                   rotvec_xyz_to_matrix)
from runtime.motion.reactions import Verdict

EmitFn = Callable[[Verdict], None]


@dataclass(frozen=True)
class TargetLimits:
    box_min: np.ndarray  # workspace box, base frame, m; the floor already includes the table plane
    box_max: np.ndarray
    max_step_translation_m: float
    max_step_rotation_rad: float
    max_lead_m: float
    max_lead_rad: float

    @classmethod
    def from_limits(cls, limits: RobotLimits) -> "TargetLimits":
        """The target's share of the arm's limits. A box with no height is refused here too: the schema refuses it
        in a YAML, but a config changed with ``model_copy`` is not validated again."""
        lo, hi = limits.box_min, limits.box_max
        if lo[2] >= hi[2]:
            raise ValueError(
                f"limits.table_height_m + table_clearance_m ({lo[2]:.3f} m) leaves no room below workspace.max.z "
                f"({hi[2]:.3f} m)"
            )
        return cls(
            box_min=lo,
            box_max=hi,
            max_step_translation_m=limits.max_step_translation_m,
            max_step_rotation_rad=limits.max_step_rotation_rad,
            max_lead_m=limits.max_target_lead_m,
            max_lead_rad=limits.max_target_lead_rad,
        )

    @classmethod
    def from_config(cls, cfg) -> "TargetLimits":
        return cls.from_limits(RobotLimits.from_config(cfg))


def cap_delta(dp: np.ndarray, dR: np.ndarray, max_t: float, max_r: float) -> tuple[np.ndarray, np.ndarray, str]:
    """Scale a delta down to the per-step caps; returns the capped delta and a note ("" when nothing changed)."""
    note = []
    n = float(np.linalg.norm(dp))
    if n > max_t:
        dp = dp * (max_t / n)
        note.append(f"translation {n:.4f} m > {max_t:.4f} m")
    ang = rotation_angle(dR)
    if ang > max_r:
        w = matrix_to_rotvec(dR)
        dR = rotvec_to_matrix(w * (max_r / ang))
        note.append(f"rotation {ang:.4f} rad > {max_r:.4f} rad")
    return dp, dR, "; ".join(note)


class CartesianTarget:
    """The accumulated TCP target pose in the base frame."""

    def __init__(self, limits: TargetLimits, emit: EmitFn) -> None:
        self.limits = limits
        self._emit = emit
        self.p = np.zeros(3)
        self.R = np.eye(3)

    def reset(self, p: np.ndarray, R: np.ndarray) -> None:
        """Re-anchor the target (at start, after a stop): clamped into the box, without an event."""
        self.p = np.clip(np.asarray(p, dtype=float), self.limits.box_min, self.limits.box_max)
        self.R = np.array(R, dtype=float)

    def step(
        self, dp_b: np.ndarray, dR_b: np.ndarray, p_meas: np.ndarray, R_meas: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Apply one base-frame delta (steps 1-4 above); returns the new target ``(p, R)``."""
        lim = self.limits
        dp, dR, note = cap_delta(dp_b, dR_b, lim.max_step_translation_m, lim.max_step_rotation_rad)
        if note:
            self._emit(Verdict("delta_capped", note))
        p = self.p + dp
        R = dR @ self.R

        # 3. lead bound against the measured pose
        lead = p - p_meas
        d = float(np.linalg.norm(lead))
        if d > lim.max_lead_m:
            p = p_meas + lead * (lim.max_lead_m / d)
            self._emit(Verdict("target_lead", f"target {d:.4f} m from the measured TCP > {lim.max_lead_m:.4f} m"))
        R_rel = R @ R_meas.T
        ang = rotation_angle(R_rel)
        if ang > lim.max_lead_rad:
            w = matrix_to_rotvec(R_rel)
            R = rotvec_to_matrix(w * (lim.max_lead_rad / ang)) @ R_meas
            self._emit(Verdict(
                "target_lead_rotation",
                f"target {ang:.4f} rad from the measured TCP orientation > {lim.max_lead_rad:.4f} rad",
            ))

        # 4. workspace box and table plane
        pc = np.minimum(np.maximum(p, lim.box_min), lim.box_max)
        if not np.array_equal(pc, p):
            axes = "".join("xyz"[i] for i in range(3) if pc[i] != p[i])
            below_table = p[2] < lim.box_min[2]
            self._emit(Verdict(
                "target_table_plane" if below_table and axes == "z" else "target_workspace",
                f"target ({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) m outside the workspace on {axes}; clamped",
            ))
            p = pc
        self.p = p
        self.R = R
        return p, R


class PoseInterpolator:
    """Linear position and geodesic (slerp) orientation between two poses over ``[t0, t0 + T]``."""

    def __init__(self) -> None:
        self._p0 = np.zeros(3)
        self._dp = np.zeros(3)
        self._R0 = np.eye(3)
        self._w = np.zeros(3)
        self._wx, self._wy, self._wz = 0.0, 0.0, 0.0
        self._t0 = 0.0
        self._T = 1.0
        self._R1 = np.eye(3)
        self._p1 = np.zeros(3)

    def reset(self, p: np.ndarray, R: np.ndarray, t: float) -> None:
        """Stand still at a pose."""
        self.start(p, R, p, R, t, 1.0)

    def start(self, p0: np.ndarray, R0: np.ndarray, p1: np.ndarray, R1: np.ndarray, t0: float, duration: float) -> None:
        self._p0 = np.array(p0, dtype=float)
        self._p1 = np.array(p1, dtype=float)
        self._dp = self._p1 - self._p0
        self._R0 = np.array(R0, dtype=float)
        self._R1 = np.array(R1, dtype=float)
        self._w = matrix_to_rotvec(self._R1 @ self._R0.T)
        self._wx, self._wy, self._wz = self._w.tolist()  # for at(): s * w as three float products
        self._t0 = float(t0)
        self._T = max(float(duration), 1e-6)
        # write_at's operands as Python floats: on 3-vectors and 3x3 matrices a numpy call costs more than its sums
        self._R0_rows = self._R0.tolist()
        self._p0_xyz, self._dp_xyz = self._p0.tolist(), self._dp.tolist()

    def fraction(self, t: float) -> float:
        s = (t - self._t0) / self._T
        return 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The goal pose at time t (the end pose after the period)."""
        s = self.fraction(t)
        if s >= 1.0:
            return self._p1, self._R1
        return self._p0 + s * self._dp, rotvec_xyz_to_matrix(s * self._wx, s * self._wy, s * self._wz) @ self._R0

    def write_at(self, t: float, T: np.ndarray) -> None:
        """``at(t)`` written into the top three rows of the 4x4 ``T`` (its last row is left as it is): the control
        tick's goal, in one assignment. The rotation is ``K(s w) R0`` with Rodrigues' ``K = I + a W + b W^2``
        (``rodrigues_coefficients``' ``a``, ``b``, ``W = [s w]_x``) expanded through ``W^2 = w w^T - |w|^2 I``."""
        s = self.fraction(t)
        if s >= 1.0:
            T[:3, :3] = self._R1
            T[:3, 3] = self._p1
            return
        wx, wy, wz = s * self._wx, s * self._wy, s * self._wz
        xx, yy, zz = wx * wx, wy * wy, wz * wz
        a, b = rodrigues_coefficients(xx + yy + zz)
        bxy, bxz, byz = b * wx * wy, b * wx * wz, b * wy * wz
        k00, k01, k02 = 1.0 - b * (yy + zz), bxy - a * wz, bxz + a * wy
        k10, k11, k12 = bxy + a * wz, 1.0 - b * (xx + zz), byz - a * wx
        k20, k21, k22 = bxz - a * wy, byz + a * wx, 1.0 - b * (xx + yy)
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._R0_rows
        (px, py, pz), (dx, dy, dz) = self._p0_xyz, self._dp_xyz
        T[:3] = (
            (k00 * r00 + k01 * r10 + k02 * r20, k00 * r01 + k01 * r11 + k02 * r21, k00 * r02 + k01 * r12 + k02 * r22,
             px + s * dx),
            (k10 * r00 + k11 * r10 + k12 * r20, k10 * r01 + k11 * r11 + k12 * r21, k10 * r02 + k11 * r12 + k12 * r22,
             py + s * dy),
            (k20 * r00 + k21 * r10 + k22 * r20, k20 * r01 + k21 * r11 + k22 * r21, k20 * r02 + k21 * r12 + k22 * r22,
             pz + s * dz),
        )

    @property
    def end(self) -> tuple[np.ndarray, np.ndarray]:
        return self._p1, self._R1

    def done(self, t: float) -> bool:
        return self.fraction(t) >= 1.0


def pose_error(p: np.ndarray, R: np.ndarray, p_ref: np.ndarray, R_ref: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation (rad) distance between two poses."""
    return float(np.linalg.norm(p - p_ref)), rotation_angle(R @ R_ref.T)


