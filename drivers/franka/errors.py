"""Franka controller errors by name: what each means for the runtime, and which ones may be recovered automatically.

libfranka reports errors as 41 flags (`franka::Errors`, in franky `RobotState.current_errors` /
`last_motion_errors`, `franky.Errors`); `LIBFRANKA_ERRORS` lists them in their wire order (the order of the bytes
in the robot state's `errors` / `reflex_reason` arrays; checked against franky's own binding in the tests).

Classes of error and the recovery policy (FCI documentation, "Robot errors" / "Reflexes"):
- reflex (`joint_reflex`, `cartesian_reflex`): a torque / force threshold tripped, usually a collision. The robot
  has already stopped. Automatic error recovery is allowed; the runtime must still treat it as a safety event
  (it brakes, holds, and re-plans from the measured state).
- limit violations of the commanded signal (`*_velocity_violation`, `*_discontinuity`, `*_limits_violation` of a
  motion generator, `power_limit_violation`): the command stream was too aggressive or late. Recoverable.
- start pose invalid (`*_start_pose_invalid`): a motion was started from a state it does not continue. Recoverable.
- communication (`communication_constraints_violation`): too many packets lost in a row (20). Recoverable, but it
  means the host misses its deadlines (no PREEMPT_RT kernel, overloaded CPU).
- safety (`joint_position_limits_violation`, `cartesian_position_limits_violation`,
  `self_collision_avoidance_violation`, `instability_detected`, `tau_J_range_violation`, ...): the robot is at a
  hard limit or in an unknown state. Not recovered automatically: a person checks the robot first.

Recovery is bounded (`RecoveryBudget`): at most `max_recoveries` automatic recoveries in any `window_s`, so a
robot that keeps colliding stops trying.
"""

from __future__ import annotations

import re
import time
from collections import deque
from collections.abc import Iterable, Sequence

from runtime.contracts.devices import ControllerError

#: franka::Errors in wire order (index = bit position in the robot state's error arrays); franky attribute names
LIBFRANKA_ERRORS: tuple[str, ...] = (
    "joint_position_limits_violation",
    "cartesian_position_limits_violation",
    "self_collision_avoidance_violation",
    "joint_velocity_violation",
    "cartesian_velocity_violation",
    "force_control_safety_violation",
    "joint_reflex",
    "cartesian_reflex",
    "max_goal_pose_deviation_violation",
    "max_path_pose_deviation_violation",
    "cartesian_velocity_profile_safety_violation",
    "joint_position_motion_generator_start_pose_invalid",
    "joint_motion_generator_position_limits_violation",
    "joint_motion_generator_velocity_limits_violation",
    "joint_motion_generator_velocity_discontinuity",
    "joint_motion_generator_acceleration_discontinuity",
    "cartesian_position_motion_generator_start_pose_invalid",
    "cartesian_motion_generator_elbow_limit_violation",
    "cartesian_motion_generator_velocity_limits_violation",
    "cartesian_motion_generator_velocity_discontinuity",
    "cartesian_motion_generator_acceleration_discontinuity",
    "cartesian_motion_generator_elbow_sign_inconsistent",
    "cartesian_motion_generator_start_elbow_invalid",
    "force_controller_desired_force_tolerance_violation",
    "start_elbow_sign_inconsistent",
    "communication_constraints_violation",
    "power_limit_violation",
    "cartesian_motion_generator_joint_position_limits_violation",
    "cartesian_motion_generator_joint_velocity_limits_violation",
    "cartesian_motion_generator_joint_velocity_discontinuity",
    "cartesian_motion_generator_joint_acceleration_discontinuity",
    "cartesian_position_motion_generator_invalid_frame",
    "controller_torque_discontinuity",
    "joint_p2p_insufficient_torque_for_planning",
    "tau_j_range_violation",
    "instability_detected",
    "joint_move_in_wrong_direction",
    "cartesian_spline_motion_generator_violation",
    "joint_via_motion_generator_planning_joint_limit_violation",
    "base_acceleration_initialization_timeout",
    "base_acceleration_invalid_reading",
)
ERROR_INDEX: dict[str, int] = {name: i for i, name in enumerate(LIBFRANKA_ERRORS)}
# libfranka's printed names where they differ from franky's attribute names
_PRINTED_ALIASES = {
    "cartesian_position_motion_generator_invalid_frame_flag": "cartesian_position_motion_generator_invalid_frame",
    "tau_J_range_violation": "tau_j_range_violation",
}

REFLEXES = frozenset({"joint_reflex", "cartesian_reflex"})
COMMUNICATION = frozenset({"communication_constraints_violation"})
START_POSE = frozenset({
    "joint_position_motion_generator_start_pose_invalid",
    "cartesian_position_motion_generator_start_pose_invalid",
    "cartesian_motion_generator_start_elbow_invalid",
    "start_elbow_sign_inconsistent",
})
#: the command stream broke a velocity / acceleration / continuity / power rule
COMMAND_LIMITS = frozenset({
    "joint_velocity_violation",
    "cartesian_velocity_violation",
    "max_goal_pose_deviation_violation",
    "max_path_pose_deviation_violation",
    "cartesian_velocity_profile_safety_violation",
    "joint_motion_generator_position_limits_violation",
    "joint_motion_generator_velocity_limits_violation",
    "joint_motion_generator_velocity_discontinuity",
    "joint_motion_generator_acceleration_discontinuity",
    "cartesian_motion_generator_elbow_limit_violation",
    "cartesian_motion_generator_velocity_limits_violation",
    "cartesian_motion_generator_velocity_discontinuity",
    "cartesian_motion_generator_acceleration_discontinuity",
    "cartesian_motion_generator_elbow_sign_inconsistent",
    "cartesian_motion_generator_joint_position_limits_violation",
    "cartesian_motion_generator_joint_velocity_limits_violation",
    "cartesian_motion_generator_joint_velocity_discontinuity",
    "cartesian_motion_generator_joint_acceleration_discontinuity",
    "controller_torque_discontinuity",
    "power_limit_violation",
    "joint_move_in_wrong_direction",
    "cartesian_spline_motion_generator_violation",
    "joint_via_motion_generator_planning_joint_limit_violation",
    "joint_p2p_insufficient_torque_for_planning",
})
#: safe to clear with automatic error recovery without a person looking at the robot
AUTO_RECOVERABLE = REFLEXES | COMMUNICATION | START_POSE | COMMAND_LIMITS


class FrankaError(ControllerError):
    """The Franka controller aborted a motion or refused a command.

    `name`: the primary error (the first active flag in wire order); `errors`: every active flag; `code`: the
    primary flag's wire index; `recovered`: the driver already ran automatic error recovery, so the robot accepts
    motions again (the runtime still has to handle the event: brake, hold, re-plan from the measured state).
    """

    def __init__(self, errors: Sequence[str], detail: str = "", recovered: bool = False) -> None:
        self.errors: tuple[str, ...] = tuple(errors) or ("unknown",)
        self.recovered = recovered
        self.detail = detail
        primary = self.errors[0]
        suffix = f" (+ {', '.join(self.errors[1:])})" if len(self.errors) > 1 else ""
        state = "; recovered automatically" if recovered else ""
        super().__init__(ERROR_INDEX.get(primary, 0xFFFF), primary, f"{detail}{suffix}{state}".strip())

    @property
    def auto_recoverable(self) -> bool:
        return all(e in AUTO_RECOVERABLE for e in self.errors)


class FrankaReflex(FrankaError):
    """A collision reflex (joint_reflex / cartesian_reflex): a torque or force threshold was exceeded."""


class FrankaLimitViolation(FrankaError):
    """The command stream broke a velocity / acceleration / continuity / power limit."""


class FrankaStartPoseInvalid(FrankaError):
    """A motion generator did not start from the robot's current commanded state."""


class FrankaCommunicationError(FrankaError):
    """Too many lost packets in a row (communication_constraints_violation): the host misses its 1 ms deadline."""


class FrankaSafetyError(FrankaError):
    """A hard limit or an unknown state; needs a person (no automatic recovery)."""


def error_class(errors: Iterable[str]) -> type[FrankaError]:
    """The most serious class among the active errors (safety > reflex > communication > limits > start pose)."""
    errs = set(errors)
    if not errs or errs - AUTO_RECOVERABLE:
        return FrankaSafetyError
    if errs & REFLEXES:
        return FrankaReflex
    if errs & COMMUNICATION:
        return FrankaCommunicationError
    if errs & COMMAND_LIMITS:
        return FrankaLimitViolation
    return FrankaStartPoseInvalid


def active_errors(errors_obj) -> tuple[str, ...]:
    """Names of the active flags of a franky.Errors (or any object with the flags as boolean attributes),
    in wire order."""
    if errors_obj is None:
        return ()
    return tuple(name for name in LIBFRANKA_ERRORS if bool(getattr(errors_obj, name, False)))


_QUOTED = re.compile(r'"([A-Za-z_]+)"')


def errors_in_message(message: str) -> tuple[str, ...]:
    """Error names libfranka printed in an exception message (`... ["joint_reflex", ...]`), in wire order."""
    found = {_PRINTED_ALIASES.get(m, m) for m in _QUOTED.findall(message)}
    return tuple(name for name in LIBFRANKA_ERRORS if name in found)


def make_error(errors: Sequence[str], detail: str = "", recovered: bool = False) -> FrankaError:
    return error_class(errors)(errors, detail, recovered)


class RecoveryBudget:
    """At most `max_recoveries` automatic recoveries within any sliding `window_s` seconds."""

    def __init__(self, max_recoveries: int = 3, window_s: float = 60.0, clock=time.monotonic) -> None:
        if max_recoveries < 0:
            raise ValueError(f"max_recoveries must be >= 0, got {max_recoveries}")
        if not window_s > 0:
            raise ValueError(f"window_s must be > 0, got {window_s}")
        self.max_recoveries = int(max_recoveries)
        self.window_s = float(window_s)
        self._clock = clock
        self._times: deque[float] = deque()

    def _prune(self, now: float) -> None:
        while self._times and now - self._times[0] > self.window_s:
            self._times.popleft()

    def available(self) -> bool:
        self._prune(self._clock())
        return len(self._times) < self.max_recoveries

    def spend(self) -> None:
        now = self._clock()
        self._prune(now)
        self._times.append(now)

    @property
    def used(self) -> int:
        self._prune(self._clock())
        return len(self._times)
