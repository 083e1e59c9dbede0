"""The motion core: from "the policy wants the TCP to move by this delta" to "this joint command leaves the process".

Two entry points with their own clocks (docs/architecture.md, "Data flow and timing"), each a pipeline of stages:

* ``apply_action(delta6, t)`` once per policy step (5 Hz): 1. the action check (6 finite numbers, and no action while
  braking or stopped; else it is rejected), 2. frames (``frames``: the delta in the base frame), 3. target
  (``target``: cap the delta, compose it with the previous target, bound its lead over the measured pose, clamp it
  into the workspace), then interpolate toward it over ``cfg.rates.policy_period_s``.
* ``tick(state, t) -> JointCommand`` once per control tick (100-1000 Hz):

  1. state check (``_check_state``): the measured state is finite, fresh (``watchdog.driver_silence_s``) and follows
     the command (``following_error_rad``); a good one becomes the measured state, a bad one is never used;
  2. target (``_goal``): the Cartesian goal, interpolated for t;
  3. IK (``_ik``, ``ik``, every ``ik_every`` ticks): one placo QP step toward the goal from the joint reference
     ``q_ref``; its velocity ``v_des`` advances ``q_ref`` every tick;
  4. servo (``JointSmoother.servo_velocity``): the velocity that pulls the command toward the reference;
  5. safety filter (``_filter``, ``safety_filter``): the nearest velocity the hard constraints allow;
  6. ruckig (``_ruckig``, ``smoothing``): one jerk-limited step toward it;
  7. stop check (``_stop_check``, ``stop_check``): the new state must have a brake that stays inside the joint range
     and the workspace;
  8. guard (``_guard``, ``guard``): the final, independent check of the command.

  While braking or stopped, stages 2-7 give way to the brake's next step (``_brake_step``).

Verdicts and reactions: a stage returns None (fine) or a ``Verdict(kind, detail)``. What is done about each kind is
one table for the whole stack, ``runtime/motion/reactions.py`` (its SafetyAction - CLAMP, REJECT, HOLD, BRAKE,
ESTOP - and its layer); ``_react`` carries it out: logs the event and, for BRAKE, starts the stop. A verdict of stage
1 comes before the tracking stages (the tick becomes a braking tick); one of stages 5-7 ends them, the stage having
put the smoother on the first step of the brake from the state that brake must start from (5: the current one; 6:
ruckig's own fallback; 7: the previous tick's, which passed the check). The limits a stage enforces itself tick after
tick (an unreachable goal; the filter at a joint limit or at the workspace boundary: CLAMP) are logged once per
streak, when they start (``_rises``). The guard's verdicts are carried out by ``_guard_fallback``: brake from the
last good command (the smoother's own state made the refused one); if that is refused too, hold the last good
position and latch the stop.

Modes (``status.mode``):

* ``tracking``: following the interpolated target (standing still once it is reached);
* ``holding``: ``hold()`` froze the target at the current goal; the next action resumes tracking;
* ``braking``: a jerk-limited stop along ruckig's velocity interface; actions are rejected; when stopped the target is
  re-anchored at the stopped pose and the mode becomes ``holding`` (or ``stopped`` after an e-stop);
* ``stopped``: e-stop (or a guard violation the brake could not fix): the last good position is held and actions are
  rejected until ``reset_estop()``.

The IK integrates a joint *reference* ``q_ref`` (it seeds from it, and its velocity advances it by ``v_des dt`` each
tick); the servo pulls ruckig's own previous output toward the reference, through the filter, so the command stream
is continuous to the acceleration. The measured state is used for the target's lead bound, the ``ee`` action frame,
and the watchdogs.

Timing (``timer``, which ``cogact-bench control`` reads): ``with`` blocks around the stages (runtime/motion/timing.py)
record ``ik`` (tick stages 1-3), ``filter`` (4-5), ``ruckig`` (6-7, or the brake's step), ``guard`` (8) and the whole
``tick``; ``stop_check`` on its own; ``frames`` (action stages 1-2) and ``target`` (3) per applied action.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from runtime.contracts import JointCommand, JointState, SafetyAction, SafetyLog
from runtime.kinematics import urdf_path
from runtime.limits import RobotLimits
from runtime.motion.frames import ActionFrame
from runtime.motion.guard import FinalGuard
from runtime.motion.ik import IKResult, PlacoIK
from runtime.motion.reactions import Verdict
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


#: the modes in which a tick runs the tracking stages (2-7)
TRACKING_MODES = (Mode.TRACKING, Mode.HOLDING)
#: an action's six numbers, for the detail that names the non-finite ones
DELTA_NAMES = ("dx", "dy", "dz", "r1", "r2", "r3")


@dataclass
class ControllerStatus:
    mode: Mode = Mode.HOLDING
    reason: str = ""  # why the last hold / brake / stop happened
    ik_result: IKResult | None = field(default=None, repr=False)  # the last IK step (ik_flags reads its flags)
    ik_position_error_m: float = 0.0
    ik_rotation_error_rad: float = 0.0
    filter_active: bool = False
    ticks: int = 0
    actions: int = 0
    estop_latched: bool = False
    last_command_t: float = float("nan")

    @property
    def ik_flags(self) -> tuple[str, ...]:
        """The last IK step's flags (IKResult.flags), computed when read: the tick itself needs none of them."""
        return () if self.ik_result is None else self.ik_result.flags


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
        self._laps = self.timer.tick_laps()
        self._step_laps = self.timer.step_laps()
        self._time_stop_check = self.timer.timed("stop_check")

        #: every layer's limits, computed once (runtime/limits.py: the margined joint range for the IK, the filter,
        #: the smoother and the stop check; the hard range for the guard)
        self.limits = lim = RobotLimits.from_config(cfg)
        self.frame = ActionFrame(cfg.policy.action_frame, cfg.policy.rotation, t_base_cam)
        self.target = CartesianTarget(TargetLimits.from_limits(lim), self._emit_target)
        self.interp = PoseInterpolator()
        if urdf is None:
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
        self._v_safe = np.zeros(n)  # the filter's velocity for ruckig (stage 5 -> 6)
        self._prev = (np.zeros(n), np.zeros(n), np.zeros(n))  # the state before ruckig's step (stage 6 -> 7)
        self._q_meas = np.zeros(n)
        self._T_goal = np.eye(4)
        self._t_last = 0.0
        self._tick_index = 0
        self._ready = False
        self._streaks: set[str] = set()

    @classmethod
    def from_config(cls, cfg, kinematics, t_base_cam: np.ndarray | None = None,
                    control_hz: float | None = None) -> "MotionController":
        """The motion core with the YAML's tuning (``motion:`` ik_every, filter_solver, self_collision,
        following_error_rad)."""
        m = cfg.motion
        return cls(cfg, kinematics, t_base_cam, control_hz=control_hz, ik_every=m.ik_every,
                   filter_solver=m.filter_solver, self_collision=m.self_collision,
                   following_error_rad=m.following_error_rad)

    # ------------------------------------------------------------------------------------------------ verdicts
    def _log(self, v: Verdict, t: float | None = None) -> None:
        """The verdict's SafetyEvent (reaction and layer from the table) at t, by default the latest time seen."""
        self.events.add(v.event(self._t_last if t is None else t))

    def _react(self, v: Verdict, t: float) -> None:
        """Carry out a verdict found inside the controller: log it and do what the table says. CLAMP and REJECT need
        nothing more (the stage clamped; the caller drops the input); BRAKE starts the jerk-limited stop if the arm
        is tracking or holding (a braking or stopped arm goes on as it is). The controller's stages give no HOLD or
        ESTOP verdicts; the guard's ESTOP is ``_guard_fallback``'s."""
        self._log(v, t)
        if v.reaction is SafetyAction.BRAKE and self.status.mode in TRACKING_MODES:
            self._start_brake(v.detail)

    def _emit_target(self, v: Verdict) -> None:
        """The target's clamps (CLAMP verdicts), at the policy step's time."""
        self._react(v, self._t_last)

    def _rises(self, kind: str, active: bool) -> bool:
        """Whether a per-tick condition starts on this tick: a stage that keeps clamping is logged once per streak.
        (Callers skip the call when the condition is off and no streak is on: then nothing starts or ends.)"""
        if not active:
            self._streaks.discard(kind)
            return False
        if kind in self._streaks:
            return False
        self._streaks.add(kind)
        return True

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
        self._log(Verdict("hold", reason), t)
        if self.status.mode in (Mode.TRACKING, Mode.HOLDING):
            p, R = self.interp.at(t)
            p, R = p.copy(), R.copy()
            self.target.p, self.target.R = p.copy(), R.copy()
            self.interp.reset(p, R, t)
            self.status.mode = Mode.HOLDING
            self.status.reason = reason

    def brake(self, reason: str, t: float | None = None) -> None:
        """Jerk-limited stop now, then hold."""
        self._log(Verdict("brake", reason), t)
        self._start_brake(reason)

    def _start_brake(self, reason: str) -> None:
        if self.status.mode is Mode.STOPPED:
            return
        self.smoother.brake()
        self.status.mode = Mode.BRAKING
        self.status.reason = reason

    def estop(self, reason: str, t: float | None = None) -> None:
        """Brake, then stay stopped until reset_estop()."""
        self._log(Verdict("estop", reason), t)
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
        laps = self._step_laps
        with laps:  # StageTimer: frames (the check included), target; a rejected action leaves no sample
            self._t_last = max(self._t_last, float(t)) if self._ready else float(t)
            if not self._ready:
                raise RuntimeError("MotionController.apply_action before reset(state)")
            self.status.actions += 1
            d = self._check_action(delta6)  # 1. action check
            if isinstance(d, Verdict):
                self._react(d, t)  # REJECT: dropped, the target kept
                return
            with laps.frames:
                dp_b, dR_b, p_meas, R_meas = self._to_base(d)  # 2. frames
            with laps.target:
                self._retarget(dp_b, dR_b, p_meas, R_meas, t)  # 3. target

    def _check_action(self, delta6: np.ndarray) -> np.ndarray | Verdict:
        """1. The delta as 6 finite numbers, or the verdict that rejects it (as any action while braking or stopped)."""
        mode = self.status.mode
        if mode is Mode.BRAKING or mode is Mode.STOPPED:
            return Verdict("action_while_stopped", f"action dropped: the arm is {mode.value}")
        try:
            d = np.asarray(delta6, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            d = np.full(1, np.nan)
        if d.shape != (6,):
            return Verdict("bad_action_shape", f"delta action needs 6 numbers, got shape {d.shape}")
        if not all_true(np.isfinite(d)):
            bad = ", ".join(f"{DELTA_NAMES[i]}={d[i]}" for i in np.flatnonzero(~np.isfinite(d)))
            return Verdict("non_finite_action", f"action rejected, target kept: {bad}")
        return d

    def _to_base(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """2. The delta in the base frame ``(dp, dR)``, and the measured TCP pose ``(p, R)`` it was turned with."""
        T_meas = self.kin.fk(self._q_meas)
        p_meas, R_meas = T_meas[:3, 3].copy(), T_meas[:3, :3].copy()
        dp_b, dR_b = self.frame.to_base(d, R_meas)
        return dp_b, dR_b, p_meas, R_meas

    def _retarget(self, dp_b: np.ndarray, dR_b: np.ndarray, p_meas: np.ndarray, R_meas: np.ndarray, t: float) -> None:
        """3. The next target (its clamps are CLAMP verdicts), interpolated toward from the current goal."""
        p0, R0 = self.interp.at(t)
        p0, R0 = p0.copy(), R0.copy()
        p1, R1 = self.target.step(dp_b, dR_b, p_meas, R_meas)
        self.interp.start(p0, R0, p1, R1, t, self.policy_period)
        self.status.mode = Mode.TRACKING

    # ------------------------------------------------------------------------------------------------ control tick
    def tick(self, state: JointState, t: float) -> JointCommand:
        """One control tick: the joint command to send now. The stages in their order (module docstring); the first
        verdict of stages 5-7 ends the tracking stages (the stage has put the smoother on the brake's first step)."""
        if not self._ready:
            raise RuntimeError("MotionController.tick before reset(state)")
        st, laps = self.status, self._laps
        with laps:  # StageTimer: ik, filter, ruckig (each from the end of the one before), guard (the rest), tick
            self._t_last = float(t)
            st.ticks += 1
            bad = self._check_state(state, t)  # 1. state check
            if bad is not None:
                self._react(bad, t)  # BRAKE: this tick is a braking one
            if st.mode in TRACKING_MODES:
                with laps.ik:
                    if self._tick_index % self.ik_every == 0:
                        self._ik(self._goal(t), t)  # 2. target -> 3. IK: v_des (every ik_every tracking ticks)
                    self._tick_index += 1
                    self.q_ref = self.q_ref + self._v_des * self.dt  # the reference follows v_des
                with laps.filter:
                    v_servo = self.smoother.servo_velocity(self.q_ref, self._v_des)  # 4. servo
                    bad = self._filter(v_servo, t)  # 5. safety filter
                with laps.ruckig:
                    bad = bad or self._ruckig() or self._stop_check()  # 6. ruckig -> 7. stop check
                    if bad is not None:
                        self._react(bad, t)  # BRAKE (stages 5-7 took the brake's first step)
            else:  # braking or stopped: stages 2-7 give way to the brake (no IK, no filter: they take no time)
                laps.ik.skip()
                laps.filter.skip()
                with laps.ruckig:
                    self._brake_step(t)  # the brake's next step
            cmd = self._guard(t)  # 8. guard
        st.last_command_t = t
        return cmd

    def _check_state(self, state: JointState, t: float) -> Verdict | None:
        """1. The measured state: finite, fresh, following the command. A good one becomes the measured state."""
        q = state.q
        err = math.nan
        if isinstance(q, np.ndarray) and q.shape == self._q_shape:
            err = float(_max(np.abs(q - self.smoother.q)))  # finite only if q is (inf and NaN propagate)
        if not math.isfinite(err):
            if not isinstance(q, np.ndarray) or q.shape != self._q_shape or not (np.isfinite(q)).all():
                return Verdict("non_finite_state", f"measured joint state is not {self.kin.dof} finite angles: {q!r}")
        if not math.isfinite(state.t) or t - state.t > self.driver_silence_s:
            return Verdict("stale_joint_state",
                           f"joint state is {t - state.t:.4f} s old (limit {self.driver_silence_s:.4f} s)")
        if err > self.following_error_rad:
            return Verdict("following_error",
                           f"measured joints {err:.4f} rad from the command (limit {self.following_error_rad:.4f})")
        self._q_meas = state.q.copy()
        return None

    def _goal(self, t: float) -> np.ndarray:
        """2. The Cartesian goal at t, interpolated toward the target (one 4x4 array, reused)."""
        T = self._T_goal
        self.interp.write_at(t, T)
        return T

    def _ik(self, T_goal: np.ndarray, t: float) -> None:
        """3. One placo QP step from the reference toward the goal: ``v_des`` for the next ``ik_every`` ticks. An
        unreachable goal gets the best pose (ik_unreachable, CLAMP: logged when it starts)."""
        res: IKResult = self.ik.solve(T_goal, self.q_ref)
        self._v_des = (res.q - self.q_ref) * (1.0 / (self.dt * self.ik_every))
        st = self.status
        st.ik_result = res
        st.ik_position_error_m = res.position_error_m
        st.ik_rotation_error_rad = res.rotation_error_rad
        if (res.unreachable or self._streaks) and self._rises("ik_unreachable", res.unreachable):
            self._react(Verdict("ik_unreachable", f"target not reachable: best pose {res.position_error_m * 1e3:.1f} "
                                                  f"mm / {res.rotation_error_rad:.3f} rad away"), t)

    def _filter(self, v_servo: np.ndarray, t: float) -> Verdict | None:
        """5. The safety filter at the command state (its TCP pose and Jacobian from the stop check's cache when the
        state is the one it checked): the velocity for ruckig, ``_v_safe``, its clamps logged when they start. If
        infeasible: the brake's first step from the current state, and the verdict."""
        sm = self.smoother
        T_c, J = self.stop_check.kinematics_of(sm.q) or self.kin.fk_and_jacobian(sm.q)
        fr = self.filter.solve(sm.q, v_servo, T_c[:3, 3], J[:3], sm.dq)
        sm.release(fr.released)
        self.status.filter_active = fr.modified
        if not fr.feasible:
            sm.step_brake()
            return Verdict("filter_infeasible", fr.detail)
        if fr.joint_bound_active or fr.workspace_active or self._streaks:  # else nothing starts or ends
            if self._rises("filter_joint_limit", fr.joint_bound_active):
                self._react(Verdict("filter_joint_limit", "joint motion limited near a joint limit"), t)
            if self._rises("filter_workspace", fr.workspace_active):
                self._react(Verdict("filter_workspace", "TCP motion limited at the workspace boundary"), t)
        self._v_safe = fr.v
        return None

    def _ruckig(self) -> Verdict | None:
        """6. One jerk-limited step toward the filter's velocity (the state before it kept for the stop check). On an
        error ruckig has already switched to its brake and taken the first step (``JointSmoother.track_velocity``)."""
        sm = self.smoother
        self._prev = sm.q, sm.dq, sm.ddq
        res = sm.track_velocity(self._v_safe)
        if sm.mode is SmootherMode.BRAKING:
            return Verdict("ruckig_error", f"ruckig returned {res}")
        return None

    def _stop_check(self) -> Verdict | None:
        """7. The new state must have a brake that stays inside the joint range and the box. If not, the smoother goes
        back to the previous state (which passed this check on the tick before) and takes the brake's first step."""
        sm = self.smoother
        with self._time_stop_check:
            why = self.stop_check.check(sm.q, sm.dq, sm.ddq)
        if why is None:
            return None
        sm.reset(*self._prev)
        sm.step_brake()
        return Verdict("stop_check", why)

    def _brake_step(self, t: float) -> None:
        """Braking or stopped: the brake's next step (standing still once stopped). When the brake ends the arm holds
        where it stopped (the target re-anchored there), or stays stopped after an e-stop."""
        sm, st = self.smoother, self.status
        sm.step_brake()
        if sm.stopped and st.mode is Mode.BRAKING:
            if st.estop_latched:
                st.mode = Mode.STOPPED
            else:
                self._anchor(sm.q, t)
                st.mode = Mode.HOLDING

    def _guard(self, t: float) -> JointCommand:
        """8. The final guard's check of the command; a refused one is replaced by ``_guard_fallback``'s."""
        sm = self.smoother
        cmd = JointCommand(sm.q, sm.dq, sm.ddq, t)
        why = self.guard.check(cmd)
        return cmd if why is None else self._guard_fallback(Verdict("guard_violation", why), t)

    def _guard_fallback(self, v: Verdict, t: float) -> JointCommand:
        """The guard refused a command (guard_violation, BRAKE): brake from the last good command - the smoother's
        own state made the refused one. If the guard refuses that too (guard_hold, ESTOP), hold the last good
        position and latch the stop."""
        self._log(v, t)
        good = self.guard.last_good
        assert good is not None
        q, dq, ddq = good
        sm, st = self.smoother, self.status
        sm.reset(q, dq, ddq)
        sm.step_brake()
        if st.mode is not Mode.STOPPED:
            st.mode = Mode.BRAKING
            st.reason = v.detail
        cmd = JointCommand(sm.q, sm.dq, sm.ddq, t)
        why = self.guard.check(cmd)
        if why is None:
            return cmd
        self._log(Verdict("guard_hold", f"brake refused too ({why}); holding the last good position"), t)
        hold = JointCommand(q.copy(), np.zeros_like(q), np.zeros_like(q), t)
        self.guard.accept(hold)
        sm.reset(q)
        st.mode = Mode.STOPPED
        st.estop_latched = True
        return hold
