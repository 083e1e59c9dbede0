"""Per-tick safety filter (layer 4): the smallest change of the joint velocity that satisfies the hard constraints.

With the joint reference ``q``, the velocity the IK wants ``v_des`` and the tick ``dt``, solve for ``v`` in R^7

    min_v  1/2 |v - v_des|^2
    s.t.   lb <= v <= ub                                   (per joint, below)
           l_ws <= Jv(q) v <= u_ws                         (TCP workspace box and table plane, linearized)

Per joint i (``a`` the acceleration limit, ``j`` the jerk limit, ``d+ = q_max - q``, ``d- = q - q_min`` with the
YAML's margins in q_min / q_max):

* speed:          ``|v_i| <= v_max_i``;
* one tick:       ``-d-/dt <= v_i <= d+/dt`` (the next reference stays inside the range);
* braking room:   ``v_i <= b(d+)`` and ``v_i >= -b(d-)`` where ``b(d) = a (-tau + sqrt(tau^2 + 2 d / a))``,
  ``tau = a / j``, solves ``d = v^2 / (2a) + v tau``: the distance a jerk-limited stop from speed v needs (a ramp
  of ``tau`` to reach full deceleration, then constant deceleration). So a stop, at any moment, ends inside the range.

The filter works on the *command* state (the smoother's current q and dq) and the velocity the servo wants next; with
``dq_now`` it also keeps the new velocity within ``dq_now +- a max(dt, a / j)`` (a rate band), so ruckig reaches it
within about one jerk ramp and, with time-synchronized joints, no joint's velocity change is stretched to a much slower joint's
duration (which would let it run past the braking bound). A joint that is already faster than its braking bound
allows is released from the band (``released``): it brakes on its own, unsynchronized.

TCP rows (``p`` the TCP position of ``q``, ``Jv`` the translational rows of the LOCAL_WORLD_ALIGNED Jacobian, the box
shrunk by ``margin_m`` and its floor raised to the table plane), per axis and face at distance ``d``:
``Jv v <= min(k d, b_tcp(d))`` toward the face, where

* ``k d`` is a velocity damper (the TCP slows down exponentially and never crosses within the linearization;
  ``k <= 1/dt`` contains the one-tick bound ``p + Jv v dt <= box_max``), and
* ``b_tcp(d)`` is the braking bound above with a TCP deceleration ``tcp_brake_accel`` (m/s^2) and the arm's jerk
  ramp ``tau = max(a / j)``: the reference never approaches a face faster than a stop can still be made - by the
  smoother following it, or by a brake that starts now. (A damper alone would ask the reference to decelerate at
  ``k v``, far more than the arm can, and the real arm would overshoot the face by up to ``v^2 / (2 a)``.)

and ``|Jv v|_axis <= max_tcp_speed / sqrt(3)`` (the TCP speed cap, as a box inside the ball).

If the bounds contradict each other (e.g. the TCP is already outside the box and cannot return fast enough) or the
solver fails, the result is infeasible and the controller brakes.

Backends (measured in ``cogact-bench control``): ``osqp`` (default; one OSQP workspace set up once and updated every
tick, warm-started, polished, tolerance 1e-7), ``daqp`` (dense active-set, via its own Python API), and
``qpsolvers:<name>`` (the generic ``qpsolvers.solve_qp`` route, for comparison; it rebuilds the problem each call).
Every solution is checked against the constraints before it is used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from runtime.limits import RobotLimits
from runtime.motion.vec import all_true, any_true

N_TCP_ROWS = 3
#: the "far from every limit / face" pre-tests compare the position itself with thresholds this much inside the
#: exact ones (d > d_free, d the distance), so that passing them implies the exact test despite rounding
FREE_GUARD = 1e-9
#: a TCP found outside the filter's box (inside its margin) is brought back at up to this speed
PULL_BACK_M_S = 0.05


@dataclass(frozen=True)
class FilterLimits:
    q_min: np.ndarray
    q_max: np.ndarray
    v_max: np.ndarray
    a_max: np.ndarray
    j_max: np.ndarray
    box_min: np.ndarray  # TCP box (base frame), table plane included
    box_max: np.ndarray
    max_tcp_speed: float
    dt: float
    margin_m: float = 0.005
    damper_gain: float = 20.0  # 1/s; k in the TCP damper
    brake_accel_fraction: float = 0.8  # the braking-room bound uses this fraction of a_max
    tcp_brake_accel: float = 0.5  # m/s^2, the TCP deceleration the workspace bound plans with

    @classmethod
    def from_limits(cls, limits: RobotLimits, dt: float, margin_m: float = 0.005) -> "FilterLimits":
        """The filter's share of the arm's limits (the margined joint range) at the tick ``dt``."""
        return cls(
            q_min=limits.q_min,
            q_max=limits.q_max,
            v_max=limits.v_max,
            a_max=limits.a_max,
            j_max=limits.j_max,
            box_min=limits.box_min,
            box_max=limits.box_max,
            max_tcp_speed=limits.max_tcp_speed_m_s,
            dt=dt,
            margin_m=margin_m,
            damper_gain=min(20.0, 1.0 / dt),
        )

    @classmethod
    def from_config(cls, cfg, dt: float, margin_m: float = 0.005) -> "FilterLimits":
        return cls.from_limits(RobotLimits.from_config(cfg), dt, margin_m)


@dataclass
class FilterResult:
    v: np.ndarray
    feasible: bool
    modified: bool  # |v - v_des| noticeably > 0: a constraint was active
    joint_bound_active: bool
    workspace_active: bool
    detail: str = ""
    released: np.ndarray | None = None  # joints whose rate band gave way to the braking bound


def braking_speed(d: np.ndarray, a: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Largest speed from which a jerk-limited stop still fits in distance d (d < 0 gives 0)."""
    tau = a / j
    d = np.maximum(d, 0.0)
    return a * (np.sqrt(tau * tau + 2.0 * d / a) - tau)


class _OsqpBackend:
    """One OSQP workspace for the fixed sparsity (P = I, A = [I; Jv] dense), updated each tick."""

    def __init__(self, n: int) -> None:
        import osqp

        self.n = n
        P = sp.identity(n, format="csc")
        A = sp.csc_matrix(np.vstack([np.eye(n), np.ones((N_TCP_ROWS, n))]))
        self._A_pattern = A
        self._prob = osqp.OSQP()
        self._prob.setup(
            P,
            np.zeros(n),
            A,
            -np.ones(n + N_TCP_ROWS),
            np.ones(n + N_TCP_ROWS),
            verbose=False,
            eps_abs=1e-7,
            eps_rel=1e-7,
            polishing=True,
            warm_starting=True,
            max_iter=400,
        )
        # CSC data order: column by column, rows 0..n-1 (identity entry, row c) then the 3 TCP rows
        self._Ax = A.data.copy()
        self._tcp_pos = np.array([[c * (1 + N_TCP_ROWS) + 1 + r for c in range(n)] for r in range(N_TCP_ROWS)])

    def solve(self, f, Jv, lb, ub, lw, uw):
        self._Ax[self._tcp_pos] = Jv
        self._prob.update(q=f, l=np.concatenate([lb, lw]), u=np.concatenate([ub, uw]), Ax=self._Ax)
        res = self._prob.solve(raise_error=False)
        status = res.info.status_val
        if status not in (1, 2):  # solved, solved inaccurate
            return None, f"osqp status {res.info.status}"
        return res.x, ""


class _DaqpBackend:
    def __init__(self, n: int) -> None:
        import daqp

        self._solve = daqp.solve
        self.n = n
        self._H = np.eye(n)
        self._sense = np.zeros(n + N_TCP_ROWS, dtype=np.int32)

    def solve(self, f, Jv, lb, ub, lw, uw):
        x, _, flag, _ = self._solve(
            self._H, f, np.ascontiguousarray(Jv), np.concatenate([ub, uw]), np.concatenate([lb, lw]), self._sense
        )
        if flag != 1:
            return None, f"daqp exit flag {flag}"
        return np.asarray(x), ""


class _QpsolversBackend:
    def __init__(self, n: int, solver: str) -> None:
        import qpsolvers

        if solver not in qpsolvers.available_solvers:
            raise ValueError(f"qpsolvers has no solver {solver!r}; available: {qpsolvers.available_solvers}")
        self._solve_qp = qpsolvers.solve_qp
        self.solver = solver
        self._P = np.eye(n)

    def solve(self, f, Jv, lb, ub, lw, uw):
        G = np.vstack([Jv, -Jv])
        h = np.concatenate([uw, -lw])
        x = self._solve_qp(self._P, f, G, h, lb=lb, ub=ub, solver=self.solver)
        if x is None:
            return None, f"qpsolvers/{self.solver} found no solution"
        return x, ""


def make_backend(name: str, n: int):
    if name == "osqp":
        return _OsqpBackend(n)
    if name == "daqp":
        return _DaqpBackend(n)
    if name.startswith("qpsolvers:"):
        return _QpsolversBackend(n, name.split(":", 1)[1])
    raise ValueError(f"safety filter solver must be osqp, daqp or qpsolvers:<name>, got {name!r}")


class SafetyFilter:
    def __init__(self, limits: FilterLimits, solver: str = "osqp", check_tol: float = 1e-6) -> None:
        self.limits = limits
        self.n = int(limits.q_min.shape[0])
        self.solver_name = solver
        self._backend = make_backend(solver, self.n)
        self._tol = check_tol
        lim = limits
        self._a_brake = lim.a_max * lim.brake_accel_fraction
        self._box_lo = lim.box_min + lim.margin_m
        self._box_hi = lim.box_max - lim.margin_m
        self._v_tcp_axis = lim.max_tcp_speed / math.sqrt(3.0)
        # the rate band: what the acceleration limit allows over one tick or one jerk ramp (a / j), the longer
        self._band = lim.a_max * np.maximum(lim.dt, lim.a_max / lim.j_max)
        # distances beyond which the braking bounds exceed the speed limits (then only the speed limits bind)
        self._neg_v = -lim.v_max
        vj = lim.v_max
        self._d_joint_free = np.maximum(
            vj * vj / (2.0 * self._a_brake) + vj * self._a_brake / lim.j_max, vj * lim.dt
        ) + 1e-9
        self._v_tcp_hi = np.full(3, self._v_tcp_axis)
        self._v_tcp_lo = -self._v_tcp_hi
        self._a_tcp = np.full(3, lim.tcp_brake_accel)
        self._j_tcp = self._a_tcp / float(np.max(lim.a_max / lim.j_max))  # so that a / j = tau
        va = self._v_tcp_axis
        self._d_tcp_free = max(
            va / lim.damper_gain, va * va / (2.0 * lim.tcp_brake_accel) + va * float(np.max(lim.a_max / lim.j_max))
        ) + 1e-9
        self._set_free_thresholds()
        self.v_prev = np.zeros(self.n)
        self.qp_solves = 0  # how often the solver ran (the rest took the clip shortcut)

    def _set_free_thresholds(self) -> None:
        """Positions strictly between these are far from every joint limit (TCP face): ``q_max - q > d_free`` and
        ``q - q_min > d_free`` hold without computing the distances (``FREE_GUARD`` covers the rounding)."""
        lim = self.limits
        self._q_free_lo = lim.q_min + self._d_joint_free + FREE_GUARD
        self._q_free_hi = lim.q_max - self._d_joint_free - FREE_GUARD
        self._p_free_lo = self._box_lo + self._d_tcp_free + FREE_GUARD
        self._p_free_hi = self._box_hi - self._d_tcp_free - FREE_GUARD

    def reset(self, v: np.ndarray | None = None) -> None:
        self.v_prev = np.zeros(self.n) if v is None else np.array(v, dtype=float)

    def joint_bounds(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lim = self.limits
        if all_true(q > self._q_free_lo) and all_true(q < self._q_free_hi):
            return self._neg_v, lim.v_max  # far from every limit: only the speed limit binds
        dt = lim.dt
        d_hi = lim.q_max - q
        d_lo = q - lim.q_min
        if all_true(d_hi > self._d_joint_free) and all_true(d_lo > self._d_joint_free):
            return self._neg_v, lim.v_max  # (the same, within FREE_GUARD of the thresholds)
        ub = np.minimum(np.minimum(lim.v_max, d_hi / dt), braking_speed(d_hi, self._a_brake, lim.j_max))
        lb = np.maximum(np.maximum(-lim.v_max, -d_lo / dt), -braking_speed(d_lo, self._a_brake, lim.j_max))
        # already past a limit (into the margin, after a stop): no further out; coming back is left to the servo
        ub = np.where(d_hi < 0.0, np.minimum(0.0, lim.v_max), ub)
        lb = np.where(d_lo < 0.0, np.maximum(0.0, -lim.v_max), lb)
        return lb, ub

    def solve(
        self, q: np.ndarray, v_des: np.ndarray, p_tcp: np.ndarray, Jv: np.ndarray, dq_now: np.ndarray | None = None
    ) -> FilterResult:
        lim = self.limits
        lb_pos, ub_pos = self.joint_bounds(q)
        lb, ub = lb_pos, ub_pos
        released = None
        maybe_empty = True  # whether some [lb_i, ub_i] may be empty (checked below)
        if dq_now is not None:
            # rate band: the velocity may move by a max(dt, a / j) per tick from the current one, so the smoother reaches it
            # within its jerk ramp and no joint's change is stretched far by time synchronization
            da = self._band
            lb = np.maximum(lb_pos, dq_now - da)
            ub = np.minimum(ub_pos, dq_now + da)
            released = lb > ub
            maybe_empty = any_true(released)  # elsewhere lb <= ub: none is empty
            if maybe_empty:
                # too fast for the braking room already: the position bound wins, that joint brakes on its own
                lb = np.where(released, lb_pos, lb)
                ub = np.where(released, ub_pos, ub)
        k = lim.damper_gain
        far = all_true(p_tcp > self._p_free_lo) and all_true(p_tcp < self._p_free_hi)
        if not far:
            d_hi = self._box_hi - p_tcp
            d_lo = p_tcp - self._box_lo
            far = all_true(d_hi > self._d_tcp_free) and all_true(d_lo > self._d_tcp_free)
        if maybe_empty and any_true(lb > ub + 1e-12):
            i = int(np.flatnonzero(lb > ub + 1e-12)[0])
            return self._infeasible(f"joint {i + 1}: velocity bounds [{lb[i]:.4f}, {ub[i]:.4f}] rad/s are empty")
        if far:
            # far from every face: only the TCP speed cap binds, and inside every face _solve_rows's adjustments
            # (pull-back, closing the rows of faces already crossed) all leave the cap as it is
            v_des = np.minimum(np.maximum(v_des, self._neg_v), lim.v_max)
            return self._qp(v_des, Jv, np.minimum(lb, ub), ub, self._v_tcp_lo, self._v_tcp_hi, lb_pos, ub_pos, released)
        uw, lw = self._tcp_rows(d_hi, d_lo, k)
        return self._solve_rows(v_des, Jv, p_tcp, lb, ub, lw, uw, d_hi, d_lo, k, lb_pos, ub_pos, released)

    def _tcp_rows(self, d_hi: np.ndarray, d_lo: np.ndarray, k: float) -> tuple[np.ndarray, np.ndarray]:
        uw = np.minimum(self._v_tcp_axis, np.minimum(k * d_hi, braking_speed(d_hi, self._a_tcp, self._j_tcp)))
        lw = np.maximum(-self._v_tcp_axis, np.maximum(-k * d_lo, -braking_speed(d_lo, self._a_tcp, self._j_tcp)))
        return uw, lw

    def _solve_rows(self, v_des, Jv, p_tcp, lb, ub, lw, uw, d_hi, d_lo, k, lb_pos, ub_pos, released) -> FilterResult:
        lim = self.limits
        lb = np.minimum(lb, ub)
        v_des = np.minimum(np.maximum(v_des, self._neg_v), lim.v_max)
        outside = any_true(d_hi < 0.0) or any_true(d_lo < 0.0)
        if outside:
            # already outside a face (into the filter's margin): come back at up to PULL_BACK_M_S (the damper's
            # k |d| when closer); if the joints cannot, at least go no further out
            back_hi = np.maximum(k * d_hi, -PULL_BACK_M_S)
            back_lo = np.maximum(k * d_lo, -PULL_BACK_M_S)
            r = self._qp(v_des, Jv, lb, ub, np.where(d_lo < 0.0, -back_lo, lw), np.where(d_hi < 0.0, back_hi, uw),
                         lb_pos, ub_pos, released)
            if r.feasible:
                return r
        uw = np.where(d_hi < 0.0, 0.0, uw)
        lw = np.where(d_lo < 0.0, 0.0, lw)
        if any_true(lw > uw + 1e-12):
            i = int(np.flatnonzero(lw > uw + 1e-12)[0])
            return self._infeasible(
                f"TCP {'xyz'[i]} = {p_tcp[i]:.4f} m is outside the workspace by more than the filter can correct"
            )
        return self._qp(v_des, Jv, lb, ub, lw, np.maximum(uw, lw), lb_pos, ub_pos, released)

    def _qp(self, v_des, Jv, lb, ub, lw, uw_, lb_pos, ub_pos, released) -> FilterResult:
        # with the simple bounds alone the optimum is the clip of v_des (P = I is separable); if the clip also meets
        # the TCP rows it is the optimum of the whole QP, and the solver is skipped (the common case)
        vc = np.minimum(np.maximum(v_des, lb), ub)
        tcp = Jv @ vc
        if all_true(tcp <= uw_) and all_true(tcp >= lw):
            self.v_prev = vc
            clipped = not all_true(vc == v_des)
            joint_active = clipped and (any_true(v_des < lb_pos - 1e-9) or any_true(v_des > ub_pos + 1e-9))
            return FilterResult(vc, True, clipped, joint_active, False, released=released)
        self.qp_solves += 1
        x, why = self._backend.solve(-v_des, Jv, lb, ub, lw, uw_)
        if x is None or not all_true(np.isfinite(x)):
            return self._infeasible(why or "non-finite solution")
        v = np.minimum(np.maximum(x, lb), ub)  # exact on the simple bounds after the solver's tolerance
        tcp = Jv @ v
        excess = max(float(np.max(tcp - uw_)), float(np.max(lw - tcp)))
        if excess > self._tol:
            return self._infeasible(f"{self.solver_name} solution leaves the TCP constraint by {excess:.2e} m/s")
        joint_active = any_true(v_des < lb_pos - 1e-9) or any_true(v_des > ub_pos + 1e-9)
        ws_active = any_true(Jv @ v_des > uw_ + 1e-9) or any_true(Jv @ v_des < lw - 1e-9)
        self.v_prev = v
        return FilterResult(v, True, bool(np.max(np.abs(v - v_des)) > 1e-6), joint_active, ws_active, released=released)

    def _infeasible(self, detail: str) -> FilterResult:
        return FilterResult(np.zeros(self.n), False, True, False, False, detail)
