"""The arm's limits, computed once from the vendor's table and the robot YAML: ``RobotLimits.from_config(cfg)``.

Every layer of the motion core, the config's own derived-limit methods, the session's log meta and the tests' checks
of a command stream take their numbers from this object; nothing else combines the vendor's limits with the YAML.
It needs only numpy and ``runtime.vendor_limits`` (the config schema uses it too, so it must not import the motion
core).

From the vendor's ``ArmLimits`` of ``robot.model`` (``runtime/vendor_limits.py``, the ceiling) and the YAML's
``limits:`` section (which the schema only lets tighten it):

* hard joint range ``[q_min_hard, q_max_hard]``: the YAML's explicit ``limits.q_min`` / ``q_max`` where given (the
  schema refuses one outside the vendor's range), else the vendor's range. The **final guard** enforces it (and the
  command-stream check below, and the log's meta records it as the enforced range).
* margined joint range ``[q_min, q_max] = [q_min_hard + m, q_max_hard - m]``, ``m = limits.joint_margin_rad``: what
  the **IK** (placo's joint limits), the **safety filter** (braking room), the **smoother** (position-aware stops)
  and the **stop check** (every brake trajectory) keep to.

  Why two: the planning layers work on linearizations, predictions and solver tolerances, and a stop from speed
  ends where the jerk-limited brake puts it - the filter plans braking room with 80 % of ``a_max``, the stop check
  samples the brake at a few instants, and after a stop a joint may rest slightly inside the margin (the filter then
  lets it move only back out). The margin is the room between what they aim for and what the guard refuses, so a
  correct stack never trips the guard, and a guard violation - which stops the arm - means a real fault. A guard on
  the margined range would turn every such millimetre into an emergency stop; a planner on the hard range would
  leave the guard nothing to catch.
* ``v_max``, ``a_max``, ``j_max``: the vendor's ``dq_max``, ``ddq_max``, ``jerk_max`` times ``limits.velocity_scale``,
  ``acceleration_scale``, ``jerk_scale`` (each in (0, 1]). Ruckig plans within them, the filter and the IK bound the
  speed with ``v_max``, the stop check brakes with all three, and the guard refuses a command beyond them (with its
  own small rounding tolerance).
* workspace box ``[box_min, box_max]`` (base frame, m): ``limits.workspace`` with its floor raised to the table plane,
  ``box_min.z = max(workspace.min.z, table_height_m + table_clearance_m)``. The **target** clamps into it, the
  **filter** keeps the TCP inside it less its ``margin_m``, the **stop check** keeps every brake inside it less
  ``STOP_CHECK_BOX_MARGIN_M`` (the servos' tracking error). The guard has no kinematics and does not check it. (The
  schema refuses a table plane at or above ``workspace.max.z``.)
* ``max_tcp_speed_m_s``: the filter's TCP speed cap; ``max_step_translation_m`` / ``max_step_rotation_rad`` (per
  policy step) and ``max_target_lead_m`` / ``max_target_lead_rad`` (target ahead of the measured pose): the target's.

Every array is a read-only copy: one object is shared by all layers, and none of them can change another's limits
(a layer that needs derived bounds computes arrays of its own).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

import numpy as np

from runtime.vendor_limits import arm_limits

if TYPE_CHECKING:
    from runtime.config.schema import RobotConfig


def _read_only(values) -> np.ndarray:
    """A float copy that cannot be written."""
    a = np.array(values, dtype=float)
    a.setflags(write=False)
    return a


def _worst(value: np.ndarray, bound: np.ndarray, limit: np.ndarray) -> tuple[int, int, int] | None:
    """Among the entries of ``value`` (commands x joints) above ``bound``: (how many commands, command, joint) of the
    largest ``value / limit``; None if none is above (NaN never is)."""
    over = value > bound
    if not over.any():
        return None
    k, i = np.unravel_index(int(np.argmax(np.where(over, value / limit, -np.inf))), value.shape)
    return int(np.count_nonzero(over.any(axis=1))), int(k), int(i)


@dataclass(frozen=True, eq=False)
class RobotLimits:
    """One arm's limits as this stack enforces them (the module docstring says which layer uses which)."""

    model: str
    q_min_hard: np.ndarray  # rad, the YAML's explicit range or the vendor's: the final guard's
    q_max_hard: np.ndarray
    joint_margin_rad: float
    q_min: np.ndarray  # rad, the hard range less the margin: IK, filter, smoother, stop check
    q_max: np.ndarray
    v_max: np.ndarray  # rad/s
    a_max: np.ndarray  # rad/s^2
    j_max: np.ndarray  # rad/s^3
    box_min: np.ndarray  # m, base frame; the floor already includes the table plane
    box_max: np.ndarray
    max_tcp_speed_m_s: float
    max_step_translation_m: float
    max_step_rotation_rad: float
    max_target_lead_m: float
    max_target_lead_rad: float

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, (np.ndarray, list, tuple)):
                object.__setattr__(self, f.name, _read_only(value))

    @classmethod
    def from_config(cls, cfg: RobotConfig) -> RobotLimits:
        """The vendor limits of ``cfg.robot.model`` tightened by ``cfg.limits`` (module docstring)."""
        lim = cfg.limits
        vendor = arm_limits(cfg.robot.model)
        lo = np.array(lim.q_min if lim.q_min is not None else vendor.q_min, dtype=float)
        hi = np.array(lim.q_max if lim.q_max is not None else vendor.q_max, dtype=float)
        m = lim.joint_margin_rad
        box_min = np.array(lim.workspace.min, dtype=float)
        box_min[2] = max(box_min[2], lim.table_height_m + lim.table_clearance_m)
        return cls(
            model=cfg.robot.model,
            q_min_hard=lo,
            q_max_hard=hi,
            joint_margin_rad=m,
            q_min=lo + m,
            q_max=hi - m,
            v_max=vendor.dq_max * lim.velocity_scale,
            a_max=vendor.ddq_max * lim.acceleration_scale,
            j_max=vendor.jerk_max * lim.jerk_scale,
            box_min=box_min,
            box_max=lim.workspace.max,
            max_tcp_speed_m_s=lim.max_tcp_speed_m_s,
            max_step_translation_m=lim.max_step_translation_m,
            max_step_rotation_rad=lim.max_step_rotation_rad,
            max_target_lead_m=lim.max_target_lead_m,
            max_target_lead_rad=lim.max_target_lead_rad,
        )

    @property
    def dof(self) -> int:
        return int(self.q_min_hard.shape[0])

    def command_violations(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        ddq: np.ndarray,
        dt: float | None = None,
        *,
        abs_tol: float = 1e-9,
        rel_tol: float = 1e-6,
        jerk_rel_tol: float = 0.05,
    ) -> list[str]:
        """What in a stream of sent commands breaks the limits: one sentence per kind of violation, [] if none.

        ``q``, ``dq``, ``ddq``: the commands in send order (commands x dof). Per command and joint:

        * every number finite;
        * ``q_min_hard - abs_tol <= q <= q_max_hard + abs_tol`` (the hard range, as the guard: the margin is the
          planners' and may be entered after a stop);
        * ``|dq| <= v_max (1 + rel_tol) + abs_tol`` and ``|ddq| <= a_max (1 + rel_tol) + abs_tol``;
        * with ``dt`` (the command period) the jerk between consecutive commands,
          ``|ddq[k+1] - ddq[k]| / dt <= j_max (1 + jerk_rel_tol)``; without it no jerk is checked (a stream whose
          period is unknown or not constant).

        The defaults are those of the in-process session harness (sim_mocks/inprocess_session.py) and the
        end-to-end tests; a stricter caller (tests/motion/test_fuzz.py) passes its own. Each sentence names the worst offender - command index, joint (1-based),
        value, limit - and how many commands break that rule.
        """
        n = self.dof
        Q, DQ, DDQ = (np.asarray(x, dtype=float).reshape(-1, n) for x in (q, dq, ddq))
        out = []
        for name, X in (("q", Q), ("dq", DQ), ("ddq", DDQ)):
            bad = ~np.isfinite(X)
            if bad.any():
                k, i = (int(x[0]) for x in np.nonzero(bad))
                out.append(f"non-finite command: {name} of joint {i + 1} is {X[k, i]} at command {k} "
                           f"({np.count_nonzero(bad.any(axis=1))} of {len(X)} commands)")
        # distance outside the hard range (> 0 outside; a rounded difference keeps the sign of the exact one)
        outside = np.maximum(self.q_min_hard - abs_tol - Q, Q - (self.q_max_hard + abs_tol))
        w = _worst(outside, np.zeros(n), np.ones(n))
        if w is not None:
            count, k, i = w
            out.append(f"joint {i + 1} range: q = {Q[k, i]:.5f} rad at command {k}, outside the hard range "
                       f"[{self.q_min_hard[i]:.5f}, {self.q_max_hard[i]:.5f}] rad ({count} of {len(Q)} commands)")
        k_rel = 1.0 + rel_tol
        for what, X, limit, unit in (("velocity", DQ, self.v_max, "rad/s"),
                                     ("acceleration", DDQ, self.a_max, "rad/s^2")):
            w = _worst(np.abs(X), limit * k_rel + abs_tol, limit)
            if w is not None:
                count, k, i = w
                out.append(f"joint {i + 1} {what}: {X[k, i]:.5f} {unit} at command {k}, "
                           f"{abs(X[k, i]) / limit[i]:.4f} x its limit {limit[i]:.5f} {unit} "
                           f"({count} of {len(X)} commands)")
        if dt is not None:
            jerk = np.abs(np.diff(DDQ, axis=0)) / dt
            w = _worst(jerk, self.j_max * (1.0 + jerk_rel_tol), self.j_max)
            if w is not None:
                count, k, i = w
                out.append(f"joint {i + 1} jerk: {jerk[k, i]:.3f} rad/s^3 from command {k} to {k + 1} "
                           f"(dt {dt:g} s), {jerk[k, i] / self.j_max[i]:.4f} x its limit {self.j_max[i]:.3f} "
                           f"rad/s^3 ({count} of {len(jerk)} steps)")
        return out
