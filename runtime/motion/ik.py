"""Differential QP inverse kinematics with placo on the shipped URDF (safety layer 3).

Each control tick solves one QP (placo's ``KinematicsSolver``) for a joint step ``dq`` from the seed ``q`` (the
previous joint reference):

    min_dq   w_tcp |J dq - e_tcp(q)|^2 + w_post |dq - (q_home - q)|^2 + lambda |dq|^2
    s.t.     q_min + m <= q + dq <= q_max - m        (joint limits with the YAML's margin, RobotLimits.q_min / q_max)
             |dq_i| <= v_i dt                        (joint velocity limits, RobotLimits.v_max)
             d_ij(q) + J_ij dq >= d_safe             (optional self-collision pairs, placo's linearized distances)

``e_tcp`` is the TCP frame task's 6-D pose error (placo "soft" frame task: position weight 1, orientation weight
``orientation_weight``), ``w_post`` a low-weight posture task toward home that resolves the 7th (redundant) degree
of freedom, and ``lambda`` a damping term (damped least squares: near a singularity the step along the lost
direction is ``sigma / (sigma^2 + lambda)`` instead of ``1 / sigma``, and redundant null-space motion costs something,
so the step is the smallest one that does the job). The damping grows near singularities (Nakamura & Hanafusa's
adaptive damping): ``lambda = lambda_0 + lambda_1 (1 - w / w_0)^2`` when the manipulability
``w = sqrt(det(J J^T))`` of the previous tick is below ``w_0``. The finger joints are masked (locked): the IK moves the arm only.

Only ``step_gain`` (default 0.5) of the QP's step is taken each tick: the step solves the linearized problem
exactly, and near the edge of the workspace or a singularity the linearization is poor, so full steps overshoot and
chatter; half steps converge geometrically (a moving goal is followed with a lag of about one tick).

Because the step is bounded by ``v dt`` per tick, no target - unreachable, singular, outside the joint limits - can
make the joints jump: the solver walks toward the best pose it can reach and stops there. ``IKResult`` reports the
remaining error and flags (``unreachable`` when the error stays above tolerance and stops shrinking for ``STALL_TICKS`` solves,
``at_joint_limit``, ``speed_limited``, ``near_singular`` from the manipulability ``sqrt(det(J J^T))``).

Costs (cogact-bench control): one placo solve is a few microseconds for 7 joints; the self-collision constraint adds a
distance computation (hpp-fcl) for every pair each tick and is off by default.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import dataclass, field

import numpy as np
import placo

from runtime.limits import RobotLimits
from runtime.motion.vec import all_true, any_true
from runtime.robots.models import arm_spec

try:  # numpy's LU determinant kernel itself: np.linalg.det minus its Python argument checks (same result)
    from numpy.linalg._umath_linalg import det as _det
except ImportError:  # pragma: no cover - a numpy that moved its private kernels
    _det = np.linalg.det

#: "unreachable": the pose error (m, + 0.1 m/rad * rotation) fell by less than PROGRESS_M over STALL_TICKS solves
PROGRESS_M = 1e-4
STALL_TICKS = 50

ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
GRIPPER_JOINTS = ("finger_joint1", "finger_joint2")


def index_or_slice(idx: np.ndarray) -> slice | np.ndarray:
    """``idx`` as a slice when it is a run of consecutive indices (a slice reads a view, no gather), else itself."""
    idx = np.asarray(idx, dtype=int)
    if idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0]) + idx.size)
    return idx


def home_configuration(cfg) -> np.ndarray:
    """``cfg.robot.home_q`` or the model's default home (the one the MuJoCo scenes start at)."""
    if cfg.robot.home_q is not None:
        return np.array(cfg.robot.home_q, dtype=float)

    return np.array(arm_spec(cfg.robot.model).home_q, dtype=float)


@dataclass
class IKResult:
    q: np.ndarray  # the new joint reference (rad)
    position_error_m: float  # |p_tcp(q) - p_goal| after the step
    rotation_error_rad: float
    unreachable: bool = False  # error above tolerance and no more progress
    near_singular: bool = False  # manipulability below threshold
    #: the seed the step started from (the caller's array itself, which the controller never writes in place) and
    #: the solver's (lower flag, upper flag, step bound) arrays: the two joint flags below are computed from them
    #: when read (the control tick reads neither; a status display may)
    q_seed: np.ndarray | None = field(default=None, repr=False)
    bounds: tuple[np.ndarray, np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    @property
    def at_joint_limit(self) -> bool:
        """Some joint within 1e-4 rad of its (margined) limit."""
        if self.bounds is None:
            return False
        lo, hi, _ = self.bounds
        return any_true((self.q <= lo) | (self.q >= hi))

    @property
    def speed_limited(self) -> bool:
        """Some joint moved at its velocity bound this step."""
        if self.bounds is None or self.q_seed is None:
            return False
        return any_true(np.abs(self.q - self.q_seed) >= self.bounds[2])

    @property
    def flags(self) -> tuple[str, ...]:
        names = ("unreachable", "at_joint_limit", "speed_limited", "near_singular")
        return tuple(n for n in names if getattr(self, n))


class PlacoIK:
    """One placo robot + solver for one arm. Not thread-safe.

    The placo robot's state is this object's: between calls it holds the arm at the last ``set_q`` (``solve`` ends
    with one, at its result), with the kinematics updated there - so a seed equal to that configuration, bit for
    bit (the controller's next seed usually is), needs no new kinematics pass. Move the robot only with ``set_q``.
    """

    def __init__(
        self,
        urdf: str | os.PathLike,
        *,
        tcp_frame: str,
        dt: float,
        q_min: np.ndarray,
        q_max: np.ndarray,
        v_max: np.ndarray,
        home_q: np.ndarray,
        posture_weight: float = 1e-5,
        damping: float = 1e-4,
        step_gain: float = 0.5,
        singular_damping: float = 1e-2,
        damping_manipulability: float = 5e-3,
        orientation_weight: float = 0.5,
        self_collision: bool = False,
        self_collision_margin_m: float = 0.01,
        position_tolerance_m: float = 1e-3,
        rotation_tolerance_rad: float = 1e-2,
        singular_manipulability: float = 1e-3,
    ) -> None:
        flags = 0 if self_collision else placo.Flags.ignore_collisions
        self.robot = placo.RobotWrapper(str(urdf), flags)
        names = list(self.robot.joint_names())
        missing = [n for n in ARM_JOINTS if n not in names]
        if missing:
            raise ValueError(f"{urdf}: arm joints {missing} not found (joints: {names})")
        self.dt = float(dt)
        self.tcp_frame = tcp_frame
        self.q_min = np.asarray(q_min, dtype=float)
        self.q_max = np.asarray(q_max, dtype=float)
        self.v_max = np.asarray(v_max, dtype=float)
        # IKResult's flags: at a joint limit (within 1e-4 rad), and a step this long ran into the joint speed bound
        self._flag_bounds = (self.q_min + 1e-4, self.q_max - 1e-4, self.v_max * self.dt * 0.999)
        self.home_q = np.asarray(home_q, dtype=float)
        self.pos_tol = position_tolerance_m
        self.rot_tol = rotation_tolerance_rad
        self.singular_w = singular_manipulability
        for i, n in enumerate(ARM_JOINTS):
            self.robot.set_joint_limits(n, float(self.q_min[i]), float(self.q_max[i]))
            self.robot.set_velocity_limit(n, float(self.v_max[i]))
        # placo's configuration vector: 7 floating-base numbers (masked) then the joints in URDF order
        self._idx = np.array([7 + names.index(n) for n in ARM_JOINTS])
        self._q_sel = index_or_slice(self._idx)  # the arm's entries of q to read (a slice: a view, no gather)
        self._jac_cols = index_or_slice(6 + self._idx - 7)  # ... and its columns of a 6 x (6 + n) frame Jacobian
        self._q_full = self.robot.state.q.copy()

        s = self.solver = placo.KinematicsSolver(self.robot)
        s.mask_fbase(True)
        for n in GRIPPER_JOINTS:
            if n in names:
                s.mask_dof(n)
        s.enable_joint_limits(True)
        s.enable_velocity_limits(True)
        s.dt = self.dt
        self.set_q(self.home_q)
        self.frame_task = s.add_frame_task(tcp_frame, self.robot.get_T_world_frame(tcp_frame))
        self.frame_task.configure("tcp", "soft", 1.0, float(orientation_weight))
        self.posture_task = s.add_joints_task()
        self.posture_task.set_joints({n: float(self.home_q[i]) for i, n in enumerate(ARM_JOINTS)})
        self.posture_task.configure("posture", "soft", float(posture_weight))
        self.damping = float(damping)
        if not 0.0 < step_gain <= 1.0:
            raise ValueError(f"IK step_gain must be in (0, 1], got {step_gain}")
        self.step_gain = float(step_gain)
        self.singular_damping = float(singular_damping)
        self.damping_w0 = float(damping_manipulability)
        self._damping_now = self.damping
        self.regularization = s.add_regularization_task(self.damping)
        self.manipulability = math.inf
        self.self_collision = None
        if self_collision:
            self._load_collision_pairs()
            c = s.add_avoid_self_collisions_constraint()
            c.self_collisions_margin = float(self_collision_margin_m)
            c.self_collisions_trigger = float(self_collision_margin_m) * 5.0
            c.configure("self_collisions", "hard")
            self.self_collision = c
        self._best_err = math.inf
        self._stall = 0

    # ------------------------------------------------------------------------------------------------ helpers
    def _load_collision_pairs(self) -> None:
        """Check pairs of links at least two joints apart that do not touch at home (placo's JSON pair list)."""
        cm = self.robot.collision_model
        geoms = list(cm.geometryObjects)
        chain = ["link0", "link1", "link2", "link3", "link4", "link5", "link6", "link7", "hand"]
        owner = {}
        for g in geoms:
            link = g.name.rsplit("_", 1)[0]
            owner[g.name] = chain.index(link) if link in chain else len(chain)  # fingers ride on the hand
        self.set_q(self.home_q)
        touching = {(c.objA, c.objB) for c in self.robot.self_collisions(False)}
        pairs = []
        seen = set()
        for a in range(len(geoms)):
            for b in range(a + 1, len(geoms)):
                ga, gb = geoms[a], geoms[b]
                la, lb = ga.name.rsplit("_", 1)[0], gb.name.rsplit("_", 1)[0]
                if abs(owner[ga.name] - owner[gb.name]) < 3 or (ga.name, gb.name) in touching:
                    continue
                key = tuple(sorted((la, lb)))
                if key not in seen:
                    seen.add(key)
                    pairs.append(list(key))
        with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
            json.dump(pairs, f)
            path = f.name
        try:
            self.robot.load_collision_pairs(path)
        finally:
            os.unlink(path)
        self.collision_pairs = pairs

    def set_q(self, q: np.ndarray) -> None:
        self._q_full[self._idx] = q  # (numpy writes a 1-D index array faster than a slice)
        self.robot.state.q = self._q_full
        self.robot.update_kinematics()

    def _move_to(self, q: np.ndarray) -> None:
        """``set_q(q)``, unless the robot is there already (the kinematics are a function of the state alone)."""
        if not all_true(self._q_full[self._q_sel] == q):
            self.set_q(q)

    @property
    def q(self) -> np.ndarray:
        """The arm joints of placo's state (a copy: ``robot.state.q`` is a view of placo's own vector)."""
        return self.robot.state.q[self._q_sel].copy()

    # ------------------------------------------------------------------------------------------------ solve
    def solve(self, T_goal: np.ndarray, q_seed: np.ndarray) -> IKResult:
        """One bounded QP step from ``q_seed`` toward the TCP pose ``T_goal`` (4x4, base frame)."""
        self._move_to(q_seed)
        self.frame_task.T_world_frame = T_goal
        lam = self.damping
        if self.manipulability < self.damping_w0:
            lam += self.singular_damping * (1.0 - self.manipulability / self.damping_w0) ** 2
        if lam != self._damping_now:
            self.regularization.configure("regularization", "soft", lam)
            self._damping_now = lam
        try:
            self.solver.solve(True)
        except RuntimeError:
            # infeasible QP (cannot happen with soft tasks unless the seed is outside the limits): stay
            self.set_q(q_seed)
            return self._result(q_seed.copy(), T_goal, q_seed, failed=True)
        if self.step_gain < 1.0:  # (reads placo's state through a view: the step makes a new array)
            q = q_seed + self.step_gain * (self.robot.state.q[self._q_sel] - q_seed)  # stays feasible: a convex
            # combination of feasible points
        else:
            q = self.q
        self.set_q(q)
        return self._result(q, T_goal, q_seed)

    def _result(self, q: np.ndarray, T_goal: np.ndarray, q_seed: np.ndarray, failed: bool = False) -> IKResult:
        # the pose errors in Python floats (one tolist per pose: on 3-vectors and 3x3 blocks a numpy call costs
        # more than its arithmetic); the rotation error is rotation_angle(R R_goal^T), its trace and vee written out
        (a00, a01, a02, px), (a10, a11, a12, py), (a20, a21, a22, pz), _ = (
            self.robot.get_T_world_frame(self.tcp_frame).tolist())
        (b00, b01, b02, gx), (b10, b11, b12, gy), (b20, b21, b22, gz), _ = T_goal.tolist()
        ep = math.sqrt((px - gx) ** 2 + (py - gy) ** 2 + (pz - gz) ** 2)
        # E = R R_goal^T: E_ij = row i of R . row j of R_goal
        e00 = a00 * b00 + a01 * b01 + a02 * b02
        e11 = a10 * b10 + a11 * b11 + a12 * b12
        e22 = a20 * b20 + a21 * b21 + a22 * b22
        e01 = a00 * b10 + a01 * b11 + a02 * b12
        e10 = a10 * b00 + a11 * b01 + a12 * b02
        e02 = a00 * b20 + a01 * b21 + a02 * b22
        e20 = a20 * b00 + a21 * b01 + a22 * b02
        e12 = a10 * b20 + a11 * b21 + a12 * b22
        e21 = a20 * b10 + a21 * b11 + a22 * b12
        er = math.atan2(0.5 * math.sqrt((e21 - e12) ** 2 + (e02 - e20) ** 2 + (e10 - e01) ** 2),
                        (e00 + e11 + e22 - 1.0) * 0.5)
        far = ep > self.pos_tol or er > self.rot_tol
        # stalled: the error has not dropped by PROGRESS_M for STALL_TICKS solves in a row
        err = ep + 0.1 * er
        if err < self._best_err - PROGRESS_M or not far:
            self._best_err = err
            self._stall = 0
        else:
            self._stall += 1
        stalled = self._stall >= STALL_TICKS
        J = self.robot.frame_jacobian(self.tcp_frame, "local_world_aligned")[:, self._jac_cols]
        w = math.sqrt(max(float(_det(J @ J.T)), 0.0))  # Yoshikawa manipulability sqrt(det(J J^T))
        self.manipulability = w
        return IKResult(
            q=q,  # already a fresh array (the step, or a copy of the seed)
            position_error_m=ep,
            rotation_error_rad=er,
            unreachable=bool(failed or (far and stalled)),
            near_singular=w < self.singular_w,
            q_seed=q_seed,
            bounds=self._flag_bounds,
        )

    @classmethod
    def from_config(
        cls,
        cfg,
        urdf: str | os.PathLike,
        dt: float,
        *,
        self_collision: bool = False,
        limits: RobotLimits | None = None,
    ) -> "PlacoIK":
        """The IK of ``cfg``'s arm within ``limits`` (the margined joint range and ``v_max``; the controller passes
        its own, else they are computed from ``cfg``)."""
        if limits is None:
            limits = RobotLimits.from_config(cfg)
        return cls(
            urdf,
            tcp_frame=cfg.robot.tcp_frame,
            dt=dt,
            q_min=limits.q_min,
            q_max=limits.q_max,
            v_max=limits.v_max,
            home_q=home_configuration(cfg),
            self_collision=self_collision,
        )
