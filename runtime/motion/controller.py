"""The motion core: from "the policy wants the TCP to move by this delta" to "this joint command leaves the process".

Two entry points with their own clocks (docs/architecture.md, "Data flow and timing"):

* ``apply_action(delta6, t)`` once per policy step (5 Hz): reject non-finite input, convert the delta's frame
  (``frames``), cap it and compose it with the previous target, bound its lead over the measured pose and clamp it into
  the workspace (``target``), then start interpolating toward it over ``cfg.rates.policy_period_s``.
* ``tick(state, t) -> JointCommand`` once per control tick (100-1000 Hz): check the measured state (finite, fresh,
  following the commands), interpolate the Cartesian goal, one QP IK step (``ik``, every ``ik_every`` ticks), the
  safety filter QP (``safety_filter``), ruckig (``smoothing``), the braking check (``stop_check``: the new state
  must have a brake that stays inside the joint range and the workspace, else the arm brakes from the previous
  state), the final guard (``guard``).

Modes (``status.mode``):

* ``tracking``: following the interpolated target (standing still once it is reached);
* ``holding``: ``hold()`` froze the target at the current goal; the next action resumes tracking;
* ``braking``: a jerk-limited stop along ruckig's velocity interface; actions are rejected; when stopped the target is
  re-anchored at the stopped pose and the mode becomes ``holding`` (or ``stopped`` after an e-stop);
* ``stopped``: e-stop (or a guard violation the brake could not fix): the last good position is held and actions are
  rejected until ``reset_estop()``.

The IK and the filter integrate a joint *reference* ``q_ref`` (the IK seeds from it, the filter advances it by
``v dt``); ruckig follows the reference from its own previous output, so the command stream is continuous to the
acceleration. The measured state is used for the target's lead bound, the ``ee`` action frame, and the watchdogs.

Every intervention is a SafetyEvent in ``events`` (streaks of the same per-tick condition are logged once, on the
rising edge).
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass

import numpy as np

from runtime.contracts import JointCommand, JointState, SafetyAction, SafetyEvent, SafetyLog
from runtime.limits import RobotLimits
from runtime.motion.frames import ActionFrame
from runtime.motion.guard import FinalGuard
from runtime.motion.ik import IKResult, PlacoIK
from runtime.motion.safety_filter import FilterLimits, SafetyFilter
from runtime.motion.smoothing import JointSmoother, SmootherMode
from runtime.motion.stop_check import StopCheck
from runtime.motion.target import CartesianTarget, PoseInterpolator, TargetLimits
from runtime.motion.timing import StageTimer
from runtime.motion.vec import all_true


STOP_CHECK_BOX_MARGIN_M = 0.001

_max = np.maximum.reduce  # ndarray.max() without numpy's Python-level wrapper (same result, NaN propagates)


class Mode(str, enum.Enum):
    TRACKING = "tracking"
    HOLDING = "holding"
    BRAKING = "braking"
    STOPPED = "stopped"


@dataclass
class ControllerStatus:
    mode: Mode = Mode.HOLDING
    reason: str = ""  # why the last hold / brake / stop happened
    ik_flags: tuple[str, ...] = ()
    ik_position_error_m: float = 0.0
    ik_rotation_error_rad: float = 0.0
    filter_active: bool = False
    ticks: int = 0
    actions: int = 0
    estop_latched: bool = False
    last_command_t: float = float("nan")


def hard_joint_range(cfg) -> tuple[np.ndarray, np.ndarray]:
    """``RobotLimits.q_min_hard`` / ``q_max_hard``: the YAML's explicit range or the vendor's, without the margin -
    what the final guard enforces (the other layers keep to the margined range, ``cfg.joint_limits()``; why:
    runtime/limits.py)."""
    lim = RobotLimits.from_config(cfg)
    return lim.q_min_hard, lim.q_max_hard


class MotionController:
    def __init__(
        self,
        cfg,
        kinematics,
        t_base_cam: np.ndarray | None = None,
        *,
        control_hz: float | None = None,
        ik_every: int = 1,
        filter_solver: str = "osqp",
        self_collision: bool = False,
        urdf: str | None = None,
        following_error_rad: float = 0.3,
    ) -> None:
        self.cfg = cfg
        self.kin = kinematics
        self.control_hz = float(control_hz or cfg.rates.control_hz)
        self.dt = 1.0 / self.control_hz
        if ik_every < 1:
            raise ValueError(f"ik_every must be >= 1, got {ik_every}")
        self.ik_every = int(ik_every)
        self.policy_period = float(cfg.rates.policy_period_s)
        self.following_error_rad = float(following_error_rad)
        self.driver_silence_s = float(cfg.watchdog.driver_silence_s)
        self.events = SafetyLog()
        self.status = ControllerStatus()
        self.timer = StageTimer()

        #: every layer's limits, computed once (runtime/limits.py: the margined joint range for the IK, the filter,
        #: the smoother and the stop check; the hard range for the guard)
        self.limits = lim = RobotLimits.from_config(cfg)
        self.frame = ActionFrame(cfg.policy.action_frame, cfg.policy.rotation, t_base_cam)
        self.target = CartesianTarget(TargetLimits.from_limits(lim), self._emit_target)
        self.interp = PoseInterpolator()
        if urdf is None:
            from runtime.kinematics import urdf_path

            urdf = str(urdf_path(cfg.robot.model))
        self.ik = PlacoIK.from_config(cfg, urdf, self.dt * self.ik_every, self_collision=self_collision, limits=lim)
        self.filter = SafetyFilter(FilterLimits.from_limits(lim, self.dt), filter_solver)
        v, a, j = lim.v_max, lim.a_max, lim.j_max
        self.smoother = JointSmoother(self.dt, v, a, j)
        self.smoother.set_position_guard(lim.q_min, lim.q_max)
        # the box less STOP_CHECK_BOX_MARGIN_M: room for the joint servos' tracking error around the command
        self.stop_check = StopCheck(kinematics, self.dt, v, a, j, lim.q_min, lim.q_max,
                                    lim.box_min + STOP_CHECK_BOX_MARGIN_M, lim.box_max - STOP_CHECK_BOX_MARGIN_M)
        self.guard = FinalGuard(lim.q_min_hard, lim.q_max_hard, v, a, j, self.dt)

        n = kinematics.dof
        self._q_shape = (n,)
        self.q_ref = np.zeros(n)
        self._v_des = np.zeros(n)
        self._q_meas = np.zeros(n)
        self._T_goal = np.eye(4)
        self._t_last = 0.0
        self._tick_index = 0
        self._ready = False
        self._streaks: set[str] = set()

    # ------------------------------------------------------------------------------------------------ events
    def _event(self, kind: str, detail: str, action: SafetyAction, layer: str, t: float | None = None) -> None:
        self.events.add(SafetyEvent(kind, detail, self._t_last if t is None else t, action, layer))

    def _emit_target(self, kind: str, detail: str, action: SafetyAction) -> None:
        self._event(kind, detail, action, "target")

    def _edge(self, kind: str, active: bool, detail: str, action: SafetyAction, layer: str) -> None:
        """Log a per-tick condition once when it starts."""
        if active and kind not in self._streaks:
            self._streaks.add(kind)
            self._event(kind, detail, action, layer)
        elif not active:
            self._streaks.discard(kind)

    # ------------------------------------------------------------------------------------------------ lifecycle
    def reset(self, state: JointState) -> None:
        """Start from a measured state: the arm holds where it is."""
        q = np.asarray(state.q, dtype=float)
        if q.shape != (self.kin.dof,) or not (np.isfinite(q)).all():
            raise ValueError(f"reset needs a finite joint state of {self.kin.dof} angles, got {state.q!r}")
        lo, hi = self.guard.q_min, self.guard.q_max
        if (q < lo).any() or (q > hi).any():
            i = int(np.flatnonzero((q < lo) | (q > hi))[0])
            raise ValueError(f"joint {i + 1} at {q[i]:.4f} rad is outside its range [{lo[i]:.4f}, {hi[i]:.4f}]")
        self._t_last = float(state.t)
        self._q_meas = q.copy()
        self._anchor(q, float(state.t))
        self.guard.reset(q)
        self.status = ControllerStatus(mode=Mode.HOLDING)
        self._streaks.clear()
        self._ready = True

    def _anchor(self, q: np.ndarray, t: float) -> None:
        """Reference, smoother, filter, target and interpolation all at rest at q."""
        self.q_ref = np.array(q, dtype=float)
        self._v_des = np.zeros_like(self.q_ref)
        self.smoother.reset(q)
        self.filter.reset()
        T = self.kin.fk(q)
        self.target.reset(T[:3, 3], T[:3, :3])
        # the goal is the measured pose itself (even if outside the box: the filter brings it back gently)
        self.target.p = T[:3, 3].copy()
        self.interp.reset(T[:3, 3], T[:3, :3], t)

    def hold(self, reason: str, t: float | None = None) -> None:
        """Freeze the target at the current goal (the arm settles there and stays)."""
        t = self._t_last if t is None else t
        self._event("hold", reason, SafetyAction.HOLD, "controller", t)
        if self.status.mode in (Mode.TRACKING, Mode.HOLDING):
            p, R = self.interp.at(t)
            p, R = p.copy(), R.copy()
            self.target.p, self.target.R = p.copy(), R.copy()
            self.interp.reset(p, R, t)
            self.status.mode = Mode.HOLDING
            self.status.reason = reason

    def brake(self, reason: str, action: SafetyAction = SafetyAction.BRAKE, t: float | None = None) -> None:
        """Jerk-limited stop now, then hold."""
        self._event("brake" if action is SafetyAction.BRAKE else action.value, reason, action, "controller", t)
        self._start_brake(reason)

    def _start_brake(self, reason: str) -> None:
        if self.status.mode is Mode.STOPPED:
            return
        self.smoother.brake()
        self.status.mode = Mode.BRAKING
        self.status.reason = reason

    def estop(self, reason: str, t: float | None = None) -> None:
        """Brake, then stay stopped until reset_estop()."""
        self._event("estop", reason, SafetyAction.ESTOP, "controller", t)
        self.status.estop_latched = True
        self._start_brake(reason)

    def reset_estop(self) -> None:
        if not self.status.estop_latched:
            return
        if self.status.mode is Mode.BRAKING:
            raise RuntimeError("the arm is still braking; reset the e-stop once it has stopped")
        self.status.estop_latched = False
        good = self.guard.last_good
        q = good[0] if good is not None else self.smoother.q
        self._anchor(q, self._t_last)
        self.status.mode = Mode.HOLDING
        self.status.reason = "e-stop reset"

    # ------------------------------------------------------------------------------------------------ policy step
    def apply_action(self, delta6: np.ndarray, t: float) -> None:
        """One policy step: the TCP should move by delta6 (policy frame and convention) over the next policy period."""
        t0 = time.perf_counter_ns()
        self._t_last = max(self._t_last, float(t)) if self._ready else float(t)
        if not self._ready:
            raise RuntimeError("MotionController.apply_action before reset(state)")
        self.status.actions += 1
        mode = self.status.mode
        if mode in (Mode.BRAKING, Mode.STOPPED):
            self._event("action_while_stopped", f"action dropped: the arm is {mode.value}", SafetyAction.REJECT, "policy_output", t)
            return
        try:
            d = np.asarray(delta6, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            d = np.full(1, np.nan)
        if d.shape != (6,):
            self._event("bad_action_shape", f"delta action needs 6 numbers, got shape {d.shape}", SafetyAction.REJECT, "policy_output", t)
            return
        if not all_true(np.isfinite(d)):
            names = ("dx", "dy", "dz", "r1", "r2", "r3")
            bad = ", ".join(f"{names[i]}={d[i]}" for i in np.flatnonzero(~np.isfinite(d)))
            self._event("non_finite_action", f"action rejected, target kept: {bad}", SafetyAction.REJECT, "policy_output", t)
            return
        T_meas = self.kin.fk(self._q_meas)
        p_meas, R_meas = T_meas[:3, 3].copy(), T_meas[:3, :3].copy()
        dp_b, dR_b = self.frame.to_base(d, R_meas)
        t1 = time.perf_counter_ns()
        p0, R0 = self.interp.at(t)
        p0, R0 = p0.copy(), R0.copy()
        p1, R1 = self.target.step(dp_b, dR_b, p_meas, R_meas)
        self.interp.start(p0, R0, p1, R1, t, self.policy_period)
        self.status.mode = Mode.TRACKING
        t2 = time.perf_counter_ns()
        self.timer.record("frames", t1 - t0)
        self.timer.record("target", t2 - t1)

    # ------------------------------------------------------------------------------------------------ control tick
    def _check_state(self, state: JointState, t: float) -> tuple[str, str] | None:
        """(kind, sentence) of the first check the measured state fails - finite, fresh, following the command -
        or None."""
        q = state.q
        err = math.nan
        if isinstance(q, np.ndarray) and q.shape == self._q_shape:
            err = float(_max(np.abs(q - self.smoother.q)))  # finite only if q is (inf and NaN propagate)
        if not math.isfinite(err):
            if not isinstance(q, np.ndarray) or q.shape != self._q_shape or not (np.isfinite(q)).all():
                return "non_finite_state", f"measured joint state is not {self.kin.dof} finite angles: {q!r}"
        if not math.isfinite(state.t) or t - state.t > self.driver_silence_s:
            return "stale_joint_state", f"joint state is {t - state.t:.4f} s old (limit {self.driver_silence_s:.4f} s)"
        if err > self.following_error_rad:
            return "following_error", f"measured joints {err:.4f} rad from the command (limit {self.following_error_rad:.4f})"
        return None

    def tick(self, state: JointState, t: float) -> JointCommand:
        """One control tick: the joint command to send now."""
        if not self._ready:
            raise RuntimeError("MotionController.tick before reset(state)")
        t0 = time.perf_counter_ns()
        self._t_last = float(t)
        st = self.status
        st.ticks += 1
        bad = self._check_state(state, t)
        if bad is None:
            self._q_meas = state.q.copy()
        else:
            # every bad input is an event; the command stream continues from its own state (never the bad one)
            self._event(bad[0], bad[1], SafetyAction.BRAKE, "watchdog", t)
            if st.mode in (Mode.TRACKING, Mode.HOLDING):
                self._start_brake(bad[1])

        t_ik = t_filter = t_ruckig = t0
        if st.mode in (Mode.TRACKING, Mode.HOLDING):
            p, R = self.interp.at(t)
            T = self._T_goal
            T[:3, :3] = R
            T[:3, 3] = p
            if self._tick_index % self.ik_every == 0:
                res: IKResult = self.ik.solve(T, self.q_ref)
                self._v_des = (res.q - self.q_ref) * (1.0 / (self.dt * self.ik_every))
                self.q_ref = self.q_ref + self._v_des * self.dt
                st.ik_flags = res.flags
                st.ik_position_error_m = res.position_error_m
                st.ik_rotation_error_rad = res.rotation_error_rad
                if res.unreachable or "ik_unreachable" in self._streaks:  # (the sentence only when it is logged)
                    self._edge(
                        "ik_unreachable",
                        res.unreachable,
                        f"target not reachable: best pose {res.position_error_m * 1e3:.1f} mm / "
                        f"{res.rotation_error_rad:.3f} rad away",
                        SafetyAction.CLAMP,
                        "ik",
                    )
            else:
                self.q_ref = self.q_ref + self._v_des * self.dt
            self._tick_index += 1
            t_ik = time.perf_counter_ns()
            sm = self.smoother
            v_servo = sm.servo_velocity(self.q_ref, self._v_des)
            T_c, J = self.stop_check.kinematics_of(sm.q) or self.kin.fk_and_jacobian(sm.q)
            fr = self.filter.solve(sm.q, v_servo, T_c[:3, 3], J[:3], sm.dq)
            sm.release(fr.released)
            t_filter = time.perf_counter_ns()
            st.filter_active = fr.modified
            if not fr.feasible:
                self._event("filter_infeasible", fr.detail, SafetyAction.BRAKE, "filter", t)
                self._start_brake(fr.detail)
                sm.step_brake()
            else:
                self._edge("filter_joint_limit", fr.joint_bound_active, "joint motion limited near a joint limit",
                           SafetyAction.CLAMP, "filter")
                self._edge("filter_workspace", fr.workspace_active, "TCP motion limited at the workspace boundary",
                           SafetyAction.CLAMP, "filter")
                q0, dq0, ddq0 = sm.q, sm.dq, sm.ddq
                res_r = sm.track_velocity(fr.v)
                if sm.mode is SmootherMode.BRAKING:
                    self._event("ruckig_error", f"ruckig returned {res_r}", SafetyAction.BRAKE, "ruckig", t)
                    self._start_brake(f"ruckig returned {res_r}")
                else:
                    t_sc = time.perf_counter_ns()
                    why = self.stop_check.check(sm.q, sm.dq, sm.ddq)
                    self.timer.record("stop_check", time.perf_counter_ns() - t_sc)
                    if why is not None:
                        # the new state could not stop safely: brake from the previous one (checked last tick)
                        self._event("stop_check", why, SafetyAction.BRAKE, "stop_check", t)
                        sm.reset(q0, dq0, ddq0)
                        self._start_brake(why)
                        sm.step_brake()
            t_ruckig = time.perf_counter_ns()
        else:
            t_ik = t_filter = time.perf_counter_ns()
            self.smoother.step_brake()
            t_ruckig = time.perf_counter_ns()
            if self.smoother.stopped and st.mode is Mode.BRAKING:
                if st.estop_latched:
                    st.mode = Mode.STOPPED
                else:
                    self._anchor(self.smoother.q, t)
                    st.mode = Mode.HOLDING

        sm = self.smoother
        cmd = JointCommand(sm.q, sm.dq, sm.ddq, t)
        why = self.guard.check(cmd)
        if why is not None:
            cmd = self._guard_fallback(why, t)
        t_end = time.perf_counter_ns()
        self.timer.record_tick(t0, t_ik, t_filter, t_ruckig, t_end)
        st.last_command_t = t
        return cmd

    def _guard_fallback(self, why: str, t: float) -> JointCommand:
        """The guard refused a command: brake from the last good command; if that is refused too, hold it."""
        self._event("guard_violation", why, SafetyAction.BRAKE, "guard", t)
        good = self.guard.last_good
        assert good is not None
        q, dq, ddq = good
        self.smoother.reset(q, dq, ddq)
        self.smoother.step_brake()
        if self.status.mode is not Mode.STOPPED:
            self.status.mode = Mode.BRAKING
            self.status.reason = why
        sm = self.smoother
        cmd = JointCommand(sm.q, sm.dq, sm.ddq, t)
        why2 = self.guard.check(cmd)
        if why2 is None:
            return cmd
        self._event("guard_hold", f"brake refused too ({why2}); holding the last good position", SafetyAction.ESTOP, "guard", t)
        hold = JointCommand(q.copy(), np.zeros_like(q), np.zeros_like(q), t)
        self.guard.accept(hold)
        self.smoother.reset(q)
        self.status.mode = Mode.STOPPED
        self.status.estop_latched = True
        return hold
