"""The final guard (safety layer 6): an independent, simple check of every outgoing JointCommand.

It assumes every stage before it failed. It shares no code with them: its limits are plain arrays given at
construction, its checks are written out here. For a command ``(q, dq, ddq)`` at period ``dt`` after the previous
accepted command ``(q', dq', ddq')`` it requires, per joint i, with ``tol`` a small relative tolerance for rounding:

* every number finite, the right shape;
* ``q_min_i <= q_i <= q_max_i``;
* ``|dq_i| <= v_i``, ``|ddq_i| <= a_i``;
* ``|q_i - q'_i| <= v_i dt``          (the step the velocity limit allows),
* ``|dq_i - dq'_i| <= a_i dt``        (the velocity change the acceleration limit allows),
* ``|ddq_i - ddq'_i| <= j_i dt``      (the acceleration change the jerk limit allows).

``check`` returns ``None`` or a sentence naming the field, the joint and the values. What to do about a violation is
the controller's job (brake from the last good command; if the brake fails the check too, hold the last good
position).

Every rule is an "at most" test, so all of them are one comparison ``X <= L`` of a 7 x n table (a preallocated
buffer filled in place: a handful of numpy calls instead of one call per rule and joint; NaN compares False, so a
non-finite value fails it), with rows

    X = [|q - q'|, |dq - dq'|, |ddq - ddq'|, |dq|, |ddq|, q_min - q, q - q_max]
    L = [v dt,     a dt,       j dt,         v,    a,     0,         0        ]   (each with the tolerance)

(``q >= q_min`` exactly when ``q_min - q <= 0``: a rounded difference keeps the sign of the exact one.) The first
three rows apply once there is a previous command. Only a command that fails is examined rule by rule, for the
sentence.
"""

from __future__ import annotations

import math

import numpy as np

from runtime.contracts import JointCommand


class FinalGuard:
    def __init__(
        self,
        q_min: np.ndarray,
        q_max: np.ndarray,
        v_max: np.ndarray,
        a_max: np.ndarray,
        j_max: np.ndarray,
        dt: float,
        rel_tol: float = 1e-3,
        abs_tol: float = 1e-9,
    ) -> None:
        self.q_min = np.array(q_min, dtype=float)
        self.q_max = np.array(q_max, dtype=float)
        self.v_max = np.array(v_max, dtype=float)
        self.a_max = np.array(a_max, dtype=float)
        self.j_max = np.array(j_max, dtype=float)
        self.dof = int(self.q_min.shape[0])
        for name, arr in (("q_max", self.q_max), ("v_max", self.v_max), ("a_max", self.a_max), ("j_max", self.j_max)):
            if arr.shape != (self.dof,):
                raise ValueError(f"guard limit {name} needs {self.dof} values, got shape {arr.shape}")
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"guard period dt must be positive and finite, got {dt}")
        self.dt = float(dt)
        k = 1.0 + rel_tol
        self._q_lo = self.q_min - abs_tol
        self._q_hi = self.q_max + abs_tol
        self._v = self.v_max * k + abs_tol
        self._a = self.a_max * k + abs_tol
        self._step_q = self.v_max * self.dt * k + abs_tol
        self._step_dq = self.a_max * self.dt * k + abs_tol
        self._step_ddq = self.j_max * self.dt * k + abs_tol
        self._shape = (self.dof,)
        z = np.zeros(self.dof)
        self._L = np.vstack([self._step_q, self._step_dq, self._step_ddq, self._v, self._a, z, z])
        self._X = np.empty_like(self._L)
        self._ok = np.empty(self._L.shape, dtype=bool)
        self._rows = tuple(self._X)  # views, made once
        self._steps = self._X[:3]
        self._X_now, self._L_now, self._ok_now = self._X[3:], self._L[3:], self._ok[3:]  # before any command
        self._prev: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.checked = 0
        self.violations = 0

    def reset(self, q: np.ndarray, dq: np.ndarray | None = None, ddq: np.ndarray | None = None) -> None:
        """The state the next command must continue from (the measured state at start-up)."""
        z = np.zeros(self.dof)
        self._prev = (
            np.array(q, dtype=float),
            z.copy() if dq is None else np.array(dq, dtype=float),
            z.copy() if ddq is None else np.array(ddq, dtype=float),
        )

    @property
    def last_good(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        return self._prev

    def accept(self, cmd: JointCommand) -> None:
        """Record a command as sent without checking it (only for holding the last good position)."""
        self._prev = (np.array(cmd.q, dtype=float), np.array(cmd.dq, dtype=float), np.array(cmd.ddq, dtype=float))

    def check(self, cmd: JointCommand) -> str | None:
        """``None`` if the command may be sent (and it becomes the previous command), else what is wrong."""
        self.checked += 1
        arrays = self._arrays(cmd)
        if isinstance(arrays, str):
            why: str | None = arrays
        else:
            why = None if self._fine(*arrays) else self._explain(*arrays)
        if why is None:
            q, dq, ddq = arrays
            self._prev = (q.copy(), dq.copy(), ddq.copy())
        else:
            self.violations += 1
        return why

    def _arrays(self, cmd: JointCommand) -> tuple[np.ndarray, np.ndarray, np.ndarray] | str:
        """``(q, dq, ddq)`` as float64 arrays of ``dof`` numbers, or what is wrong with them."""
        q, dq, ddq = cmd.q, cmd.dq, cmd.ddq
        shape, f8 = self._shape, np.float64
        if (
            isinstance(q, np.ndarray) and isinstance(dq, np.ndarray) and isinstance(ddq, np.ndarray)
            and q.shape == shape and dq.shape == shape and ddq.shape == shape
            and q.dtype == f8 and dq.dtype == f8 and ddq.dtype == f8
        ):
            return q, dq, ddq  # what the controller sends
        n = self.dof
        out = []
        for name, v in (("q", q), ("dq", dq), ("ddq", ddq)):
            if not isinstance(v, np.ndarray) or v.shape != shape:
                return f"command.{name} must be an array of {n} numbers, got {type(v).__name__} {getattr(v, 'shape', '')}"
            if v.dtype.kind not in "biuf":
                return f"command.{name} must be real numbers, got dtype {v.dtype}"
            out.append(v.astype(float))
        return out[0], out[1], out[2]

    def _fine(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> bool:
        """All rules at once: ``X <= L`` (module docstring), X written in place."""
        r, sub, absolute = self._rows, np.subtract, np.abs
        absolute(dq, out=r[3])
        absolute(ddq, out=r[4])
        sub(self._q_lo, q, out=r[5])
        sub(q, self._q_hi, out=r[6])
        if self._prev is None:
            ok = np.count_nonzero(np.less_equal(self._X_now, self._L_now, out=self._ok_now)) == self._ok_now.size
        else:
            pq, pdq, pddq = self._prev
            sub(q, pq, out=r[0])
            sub(dq, pdq, out=r[1])
            sub(ddq, pddq, out=r[2])
            absolute(self._steps, out=self._steps)
            ok = np.count_nonzero(np.less_equal(self._X, self._L, out=self._ok)) == self._ok.size
        return ok

    def _explain(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> str | None:
        """The first rule the command breaks, in words."""
        for name, v in (("q", q), ("dq", dq), ("ddq", ddq)):
            if not (np.isfinite(v)).all():
                i = int(np.flatnonzero(~np.isfinite(v))[0])
                return f"command.{name}[{i}] is not finite ({v[i]})"
        bad = np.flatnonzero((q < self._q_lo) | (q > self._q_hi))
        if bad.size:
            i = int(bad[0])
            return f"command.q[{i}] = {q[i]:.5f} rad outside the joint range [{self.q_min[i]:.5f}, {self.q_max[i]:.5f}]"
        bad = np.flatnonzero(np.abs(dq) > self._v)
        if bad.size:
            i = int(bad[0])
            return f"command.dq[{i}] = {dq[i]:.5f} rad/s above the velocity limit {self.v_max[i]:.5f}"
        bad = np.flatnonzero(np.abs(ddq) > self._a)
        if bad.size:
            i = int(bad[0])
            return f"command.ddq[{i}] = {ddq[i]:.4f} rad/s^2 above the acceleration limit {self.a_max[i]:.4f}"
        if self._prev is not None:
            pq, pdq, pddq = self._prev
            for name, now, before, step, unit in (
                ("q", q, pq, self._step_q, "rad"),
                ("dq", dq, pdq, self._step_dq, "rad/s"),
                ("ddq", ddq, pddq, self._step_ddq, "rad/s^2"),
            ):
                d = np.abs(now - before)
                bad = np.flatnonzero(d > step)
                if bad.size:
                    i = int(bad[0])
                    return (
                        f"command.{name}[{i}] changed by {d[i]:.6f} {unit} in one tick of {self.dt * 1e3:.2f} ms; "
                        f"the limits allow {step[i]:.6f}"
                    )
        return None
