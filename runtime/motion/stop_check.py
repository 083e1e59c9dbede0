"""Every command must leave a safe way to stop (the braking check, between ruckig and the final guard).

Invariant: from every state the controller commands, the jerk-limited brake (ruckig's velocity interface to zero, the
profile every stop uses) stays inside the joint range and keeps the TCP inside the workspace box. Before a new state
``S1`` is sent, this check computes its brake trajectory and tests the positions at ``samples`` fractions of its
duration (joints against the range, the TCP through forward kinematics against the box; a stop is short, so its
TCP path is close to straight and a few samples suffice). If ``S1`` fails, the controller brakes from the previous
state ``S0`` instead - whose brake was verified one tick earlier - so the arm never enters a state it cannot stop from
safely, whatever the layers before did (IK, filter and smoother work on linearizations and predictions; this is
the exact trajectory the brake would run).

The check's first row is the command itself, whose forward kinematics the next tick's safety filter needs again
(the filter works on the command state): the check computes its TCP pose and Jacobian in one pass and keeps them,
and ``kinematics_of(q)`` hands them out while ``q`` still holds the values they were computed at (a cache keyed by
the joint values, so it cannot go stale).
"""

from __future__ import annotations

import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, RuckigError, Synchronization, Trajectory

from runtime.motion.vec import all_true, any_true


class StopCheck:
    def __init__(
        self,
        kinematics,
        dt: float,
        v_max: np.ndarray,
        a_max: np.ndarray,
        j_max: np.ndarray,
        q_min: np.ndarray,
        q_max: np.ndarray,
        box_min: np.ndarray,
        box_max: np.ndarray,
        samples: tuple[float, ...] = (0.5, 1.0),
    ) -> None:
        self.kin = kinematics
        n = int(len(v_max))
        self.q_min, self.q_max = np.asarray(q_min, float), np.asarray(q_max, float)
        self.box_min, self.box_max = np.asarray(box_min, float), np.asarray(box_max, float)
        self.samples = samples
        # the bounds repeated for the rows a check tests (the command and each sample): same-shape comparisons
        # are cheaper than broadcasting ones
        rows = 1 + len(samples)
        self._q_min_rows, self._q_max_rows = np.tile(self.q_min, (rows, 1)), np.tile(self.q_max, (rows, 1))
        self._box_min_rows, self._box_max_rows = np.tile(self.box_min, (rows, 1)), np.tile(self.box_max, (rows, 1))
        self._Q = np.empty((rows, n))  # the rows a moving command's check tests, written in place each check
        self._otg = Ruckig(n, float(dt))
        self._traj = Trajectory(n)
        inp = self._inp = InputParameter(n)
        inp.control_interface = ControlInterface.Velocity
        inp.synchronization = Synchronization.Time
        inp.max_velocity = list(map(float, v_max))
        inp.max_acceleration = list(map(float, a_max))
        inp.max_jerk = list(map(float, j_max))
        inp.target_velocity = [0.0] * n
        inp.target_acceleration = [0.0] * n
        self.checks = 0
        self.failures = 0
        #: (q, T_base_tcp, 6 x n Jacobian) of the last checked command (kinematics_of)
        self._command_pose: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def kinematics_of(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """``kin.fk_and_jacobian(q)`` as the last check computed it, if ``q`` has exactly the joint values of the
        command it checked; else None (compute them afresh). The arrays are shared: read them, do not write them."""
        pose = self._command_pose
        if pose is None or q.shape != pose[0].shape or not all_true(q == pose[0]):
            return None
        return pose[1], pose[2]

    def _tcps(self, Q: np.ndarray) -> np.ndarray:
        """TCP positions of the rows of Q; row 0 (the command) with its Jacobian, kept for ``kinematics_of``."""
        # _poses_ok's joint-range test, which no NaN passes, came first: only the dtype is left to check
        T, J, P = self.kin.pose_and_tcp_positions(Q, checked=Q.dtype == np.float64)
        self._command_pose = (Q[0].copy(), T, J)
        return P

    def _poses_ok(self, Q: np.ndarray) -> tuple[int, str] | None:
        """Rows of Q (m x 7) against the joint range, then their TCPs against the box, in one comparison each:
        None, or (the first bad row, why). Written as "inside" tests, so NaN anywhere fails."""
        full = Q.shape[0] == self._q_min_rows.shape[0]
        inside = (Q >= self._q_min_rows) & (Q <= self._q_max_rows) if full else (Q >= self.q_min) & (Q <= self.q_max)
        if not all_true(inside):
            r, i = (int(x[0]) for x in np.nonzero(~inside))
            return r, f"joint {i + 1} would reach {Q[r, i]:.4f} rad (range [{self.q_min[i]:.4f}, {self.q_max[i]:.4f}])"
        P = self._tcps(Q)
        if full:
            inside = (P >= self._box_min_rows) & (P <= self._box_max_rows)
        else:
            inside = (P >= self.box_min) & (P <= self.box_max)
        if not all_true(inside):
            r = int(np.nonzero(~inside.all(axis=1))[0][0])
            p = P[r]
            return r, f"TCP would reach ({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) m, outside the workspace"
        return None

    def check(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> str | None:
        """None if braking from (q, dq, ddq) stays inside, else where it would go wrong."""
        self.checks += 1
        why = self._check(q, dq, ddq)
        if why is not None:
            self.failures += 1
        return why

    def _check(self, q, dq, ddq) -> str | None:
        if not (any_true(dq != 0.0) or any_true(ddq != 0.0)):
            bad = self._poses_ok(q[None])
            return None if bad is None else "the command itself: " + bad[1]
        inp = self._inp
        inp.current_position = q.tolist()
        inp.current_velocity = dq.tolist()
        inp.current_acceleration = ddq.tolist()
        try:
            res = self._otg.calculate(inp, self._traj)
        except RuckigError:
            res = None
        if res not in (Result.Working, Result.Finished):
            bad = self._poses_ok(q[None])  # a bad command is named as such before the missing brake
            if bad is not None:
                return "the command itself: " + bad[1]
            return "no brake trajectory from this state" + (f" ({res})" if res is not None else "")
        T = self._traj.duration
        at = self._traj.at_time
        Q = self._Q  # row 0: the command, then the brake's samples
        Q[0] = q
        for r, s in enumerate(self.samples, 1):
            Q[r] = at(s * T)[0]
        bad = self._poses_ok(Q)
        if bad is None:
            return None
        row, why = bad
        return "the command itself: " + why if row == 0 else f"a brake from here would end badly: {why}"
