"""Jerk-limited joint motion with ruckig (safety layer 5), and the braking profile every stop uses.

One ``Ruckig.update()`` per control tick (ruckig's online trajectory generation): the current state is ruckig's own
previous output (position, velocity, acceleration), so the command stream is continuous to the acceleration and each
tick's change of acceleration is at most ``j_max * dt``. Per-joint limits are the vendor's scaled by the YAML
(``RobotLimits.v_max``, ``a_max``, ``j_max``, runtime/limits.py), the position guard its margined joint range.

* tracking: ruckig's *velocity* interface, target velocity ``dq_ref + k (q_ref - (q + dq dt))`` (the reference against the predicted position at the output's time): the
  reference's velocity fed
  forward plus a proportional pull toward the reference position (``k`` = ``position_gain``, 1/s). The position
  interface with a target velocity aims at where the reference *is*, and, with the slow jerk limits of the RM75
  (0.1 s to reach full acceleration), arrives late and loiters (its time-synchronized profiles even move joints
  backwards); the velocity servo follows a moving reference with a lag that vanishes at constant speed
  (cogact-bench control and tests/motion/test_tracking.py measure it);
* position awareness: a joint whose stop distance (``stop_distance``, from its current velocity and acceleration)
  reaches its limit gets target velocity zero toward that limit, so it stops before it;
* synchronization: ``Time`` (all joints reach their new velocities together, so the joint-space direction - and the
  TCP path the safety filter checked - holds while the velocity changes), except for joints the caller ``release``s
  (``Synchronization.No`` per DoF: the filter's joints that must brake harder than their rate band allows), whose
  deceleration is then never stretched to the slowest joint's duration;
* braking: velocity interface with target velocity and acceleration zero - the time-optimal jerk-limited stop - then
  ``Finished``; the smoother then holds that position (zero velocity and acceleration).

Ruckig Community has no position limits: the IK, the filter (which limits the velocity so the arm can still brake
before a joint limit) and the final guard own them.

Result codes (``ruckig.Result``): ``Working`` (trajectory still running), ``Finished`` (target reached), and the
negative error codes (``Error``, ``ErrorInvalidInput``, ``ErrorExecutionTimeCalculation``, ...). On an error while
tracking, the smoother retries once with target velocity zero and, if that fails too, switches to braking and reports
the code to the caller.
"""

from __future__ import annotations

import enum

import numpy as np
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig, RuckigError, Synchronization

from runtime.motion.vec import all_true, any_true


class SmootherMode(str, enum.Enum):
    TRACKING = "tracking"
    BRAKING = "braking"
    HELD = "held"  # braked to a stop (or never moved): the output is constant


#: stops aim this far inside the limit (a joint restarting from rest creeps this much before its stop distance counts)
LIMIT_BUFFER_RAD = 1e-3


def default_position_gain(a_max: np.ndarray, j_max: np.ndarray) -> float:
    """``k = clip(0.4 min(j / a), 2, 16)`` 1/s: the velocity servo needs about ``a / j`` to change its acceleration,
    and a gain much above ``j / a`` overshoots. Chosen from tracking runs of both arms (RM75-B: j/a = 10 -> k = 4;
    FR3: j/a = 500 -> k = 16, where larger gains overshoot on abrupt direction changes)."""
    return float(np.clip(0.4 * float(np.min(j_max / a_max)), 2.0, 16.0))


class JointSmoother:
    """Ruckig per tick. ``state`` after each call: ``q``, ``dq``, ``ddq`` (numpy views of the newest output)."""

    def __init__(
        self,
        dt: float,
        v_max: np.ndarray,
        a_max: np.ndarray,
        j_max: np.ndarray,
        position_gain: float | None = None,
    ) -> None:
        self.dt = float(dt)
        self._q_lo: np.ndarray | None = None
        self._q_hi: np.ndarray | None = None
        self.dof = int(len(v_max))
        self.v_max = np.asarray(v_max, dtype=float).copy()
        self.a_max = np.asarray(a_max, dtype=float).copy()
        self.j_max = np.asarray(j_max, dtype=float).copy()
        self._neg_v_max = -self.v_max
        for name, a in (("velocity", self.v_max), ("acceleration", self.a_max), ("jerk", self.j_max)):
            if a.shape != (self.dof,) or not (np.isfinite(a)).all() or (a <= 0.0).any():
                raise ValueError(f"ruckig {name} limits must be {self.dof} positive finite numbers, got {a}")
        if position_gain is None:
            position_gain = default_position_gain(self.a_max, self.j_max)
        self.position_gain = float(position_gain)
        self._otg = Ruckig(self.dof, self.dt)
        self._inp = InputParameter(self.dof)
        self._out = OutputParameter(self.dof)
        self._inp.max_velocity = self.v_max.tolist()
        self._inp.max_acceleration = self.a_max.tolist()
        self._inp.max_jerk = self.j_max.tolist()
        # all joints reach their target velocities together: the joint-space direction (and the TCP path) holds
        self._inp.synchronization = Synchronization.Time
        self._no_release = np.zeros(self.dof, dtype=bool)
        self._sync_key: bytes = self._no_release.tobytes()  # the released-joint mask now set in ruckig (none)
        self._zeros = [0.0] * self.dof
        # every target acceleration is zero (tracking and braking alike): set once, nothing else writes it
        self._inp.target_acceleration = self._zeros
        self.q = np.zeros(self.dof)
        self.dq = np.zeros(self.dof)
        self.ddq = np.zeros(self.dof)
        self.mode = SmootherMode.HELD
        self.last_result: Result = Result.Finished

    def reset(self, q: np.ndarray, dq: np.ndarray | None = None, ddq: np.ndarray | None = None) -> None:
        """Start from a known state (the measured one at start-up, the last command after a fault)."""
        self.q = np.array(q, dtype=float)
        self.dq = np.zeros(self.dof) if dq is None else np.clip(np.array(dq, dtype=float), -self.v_max, self.v_max)
        self.ddq = np.zeros(self.dof) if ddq is None else np.clip(np.array(ddq, dtype=float), -self.a_max, self.a_max)
        inp = self._inp
        inp.current_position = self.q.tolist()
        inp.current_velocity = self.dq.tolist()
        inp.current_acceleration = self.ddq.tolist()
        moving = any_true(self.dq != 0.0) or any_true(self.ddq != 0.0)
        self.mode = SmootherMode.BRAKING if moving else SmootherMode.HELD
        if moving:
            self._set_brake_input()

    def _set_brake_input(self) -> None:
        inp = self._inp
        self._set_sync(self._no_release)  # every stop: all joints synchronized (the checked profile)
        inp.control_interface = ControlInterface.Velocity
        inp.target_velocity = self._zeros

    def _read_output(self) -> None:
        out = self._out
        self.q = np.array(out.new_position)
        self.dq = np.array(out.new_velocity)
        self.ddq = np.array(out.new_acceleration)
        out.pass_to_input(self._inp)

    def set_position_guard(self, q_min: np.ndarray, q_max: np.ndarray) -> None:
        """Joint range the tracking velocity respects (see ``stop_distance``); without it, no position awareness."""
        self._q_lo = np.asarray(q_min, dtype=float).copy()
        self._q_hi = np.asarray(q_max, dtype=float).copy()
        # farther than this from both limits, no stop can reach them (full speed and acceleration toward a limit)
        v, a, j = self.v_max, self.a_max, self.j_max
        v1 = v + a * a / (2.0 * j)
        self._far = v * a / j + v1 * v1 / (2.0 * a) + v1 * a / (2.0 * j) + 2.0 * v * self.dt + LIMIT_BUFFER_RAD
        self._q_lo_far = self._q_lo + self._far  # q inside (q_lo_far, q_hi_far): no limit within any stop
        self._q_hi_far = self._q_hi - self._far

    def stop_distance(self) -> np.ndarray:
        """Per joint, an upper bound on the distance a jerk-limited stop from the current (v, a) travels.

        If the acceleration points along the velocity, the velocity still grows by ``a^2 / (2j)`` while the
        acceleration is ramped down; from the peak ``v1`` a stop takes ``v1^2 / (2 a_max) + v1 a_max / (2 j)``
        (constant deceleration plus the two jerk ramps), plus ``|v| a / j`` travelled during the ramp-down.
        """
        v = np.abs(self.dq)
        a_along = np.maximum(self.ddq * np.sign(self.dq), 0.0)
        t_ramp = a_along / self.j_max
        v1 = v + a_along * a_along / (2.0 * self.j_max)
        return v * t_ramp + v1 * v1 / (2.0 * self.a_max) + v1 * self.a_max / (2.0 * self.j_max)

    def servo_velocity(self, q_ref: np.ndarray, dq_ref: np.ndarray) -> np.ndarray:
        """The velocity the servo wants: ``dq_ref + k (q_ref - (q + dq dt))``, clipped to the velocity limit and, per
        joint, to zero toward a joint limit once the stop distance reaches it."""
        # q_ref is the reference for the time of this tick's output, one dt after the current state
        v_t = dq_ref + self.position_gain * (q_ref - (self.q + self.dq * self.dt))
        v_t = np.minimum(np.maximum(v_t, self._neg_v_max), self.v_max)
        if self._q_hi is not None and not (all_true(self.q > self._q_lo_far) and all_true(self.q < self._q_hi_far)):
            d = self.stop_distance() + 2.0 * np.abs(self.dq) * self.dt
            d_hi = np.where(self.dq > 0.0, d, 0.0)  # where a stop that starts now would end
            d_lo = np.where(self.dq < 0.0, d, 0.0)
            toward_hi = self.q + d_hi >= self._q_hi - LIMIT_BUFFER_RAD
            toward_lo = self.q - d_lo <= self._q_lo + LIMIT_BUFFER_RAD
            v_t = np.where(toward_hi, np.minimum(v_t, 0.0), v_t)
            v_t = np.where(toward_lo, np.maximum(v_t, 0.0), v_t)
        return v_t

    def release(self, independent: np.ndarray | None) -> None:
        """Joints that change speed on their own (``Synchronization.No``) on the next ticks; None = all synchronized."""
        self._set_sync(self._no_release if independent is None else independent)

    def _set_sync(self, independent: np.ndarray) -> None:
        independent = np.asarray(independent, dtype=bool)
        key = independent.tobytes()  # unchanged since the last call (the common case): nothing to set
        if key == self._sync_key:
            return
        self._sync_key = key
        if not any_true(independent):
            self._inp.per_dof_synchronization = None
        else:
            self._inp.per_dof_synchronization = [
                Synchronization.No if f else Synchronization.Time for f in independent.tolist()
            ]

    def track_velocity(self, v_t: np.ndarray) -> Result:
        """One tick of ruckig's velocity interface toward ``v_t`` (within the limits). Returns ruckig's result (an
        error means the smoother now brakes)."""
        if self.mode is not SmootherMode.TRACKING:
            self._inp.control_interface = ControlInterface.Velocity
            self.mode = SmootherMode.TRACKING
        self._inp.target_velocity = np.minimum(np.maximum(v_t, self._neg_v_max), self.v_max).tolist()
        res = self._update()
        if res not in (Result.Working, Result.Finished):
            self.last_result = res
            self.brake()
            self.step_brake()
            return res
        self.last_result = res
        self._read_output()
        return res

    def track(self, q_ref: np.ndarray, dq_ref: np.ndarray) -> Result:
        """``servo_velocity`` then ``track_velocity``: one tick toward a joint reference."""
        return self.track_velocity(self.servo_velocity(q_ref, dq_ref))

    def _update(self) -> Result:
        # the Python binding raises RuckigError where the C++ API returns a negative Result
        try:
            return self._otg.update(self._inp, self._out)
        except RuckigError:
            return Result.ErrorExecutionTimeCalculation

    def brake(self) -> None:
        """Switch to the jerk-limited stop from the current output state."""
        if self.mode is SmootherMode.HELD:
            return
        self._set_brake_input()
        self.mode = SmootherMode.BRAKING

    def step_brake(self) -> Result:
        """One tick of the braking profile (or of holding still once stopped)."""
        if self.mode is SmootherMode.HELD:
            self.dq = np.zeros(self.dof)
            self.ddq = np.zeros(self.dof)
            return Result.Finished
        if self.mode is not SmootherMode.BRAKING:
            self.brake()
        res = self._update()
        self.last_result = res
        if res in (Result.Working, Result.Finished):
            self._read_output()
            if res == Result.Finished:
                self.hold_here()
        else:
            # cannot happen for valid limits; the guard sees an unchanged position and holds it
            self.hold_here()
        return res

    def hold_here(self) -> None:
        """Stand still at the current output position."""
        self.dq = np.zeros(self.dof)
        self.ddq = np.zeros(self.dof)
        inp = self._inp
        inp.current_position = self.q.tolist()
        inp.current_velocity = self._zeros
        inp.current_acceleration = self._zeros
        self.mode = SmootherMode.HELD

    @property
    def stopped(self) -> bool:
        return self.mode is SmootherMode.HELD
