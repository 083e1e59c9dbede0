"""Realman controller error codes decoded to names, and the driver's Realman-specific exceptions.

Source: the vendor's JSON protocol appendix "error codes" (system error codes, joint error codes). The system code is
one value (`sys_err` / `arm_err`, or an entry of the `err` list on newer firmware); a joint code is a bit field per
joint (`joint_err_code`), except 0xF000, which the vendor lists as its own code (frame loss) although it overlaps
the bits 0x1000..0x8000: a joint reporting exactly 0xF000 is decoded as frame loss, any other value bit by bit.
"""

from __future__ import annotations

from runtime.contracts.devices import ControllerError, DriverError

#: system error codes -> stable machine names (vendor table; 0x0000 = normal)
SYSTEM_ERRORS: dict[int, str] = {
    0x1001: "joint_communication",
    0x1002: "target_beyond_limit",
    0x1003: "singular",
    0x1004: "realtime_kernel_communication",
    0x1005: "joint_bus",
    0x1006: "planner_kernel",
    0x1007: "joint_overspeed",
    0x1008: "tool_board_unreachable",
    0x1009: "speed_limit",
    0x100A: "acceleration_limit",
    0x100B: "brake_not_released",
    0x100C: "drag_teach_overspeed",
    0x100D: "collision",
    0x100E: "no_such_work_frame",
    0x100F: "no_such_tool_frame",
    0x1010: "joint_disabled",
    0x1011: "arc_planning",
    0x1012: "self_collision",
    0x1013: "electronic_fence",
    0x1014: "soft_limit",
    0x2001: "gripper",
    0x2002: "dexterous_hand",
    0x2003: "six_axis_force_sensor",
    0x2004: "one_axis_force_sensor",
    0x2005: "output_current",
    0x5003: "controller_overtemperature",
    0x5005: "controller_overcurrent",
    0x5006: "controller_undercurrent",
    0x5007: "controller_overvoltage",
    0x5008: "controller_undervoltage",
    0x5009: "realtime_kernel_communication",
}

#: joint error bits -> names (vendor table)
JOINT_ERROR_BITS: dict[int, str] = {
    0x0001: "foc",
    0x0002: "overvoltage",
    0x0004: "undervoltage",
    0x0008: "overtemperature",
    0x0010: "start_failed",
    0x0020: "encoder",
    0x0040: "overcurrent",
    0x0080: "software",
    0x0100: "temperature_sensor",
    0x0200: "position_out_of_range",
    0x0400: "invalid_joint_id",
    0x0800: "position_tracking",
    0x1000: "current_sensing",
    0x2000: "brake_release_failed",
    0x4000: "position_step_warning",
    0x8000: "multiturn_count_lost",
}
JOINT_FRAME_LOSS = 0xF000
JOINT_STEP_WARNING = 0x4000
JOINT_TRACKING_ERROR = 0x0800

#: system errors after which the controller has stopped the arm (motion needs clear_system_err first)
STOPPING_ERRORS = frozenset({0x1001, 0x1005, 0x1007, 0x100D, 0x1010, 0x1012, 0x1013, 0x1014})


def system_error_name(code: int) -> str:
    """The name of a system error code ("ok" for 0, "unknown_0xNNNN" for a code the table lacks)."""
    if code == 0:
        return "ok"
    return SYSTEM_ERRORS.get(code, f"unknown_0x{code:04X}")


def joint_error_names(code: int) -> list[str]:
    """Names of the conditions in one joint's error code ([] for 0)."""
    if code == 0:
        return []
    if code == JOINT_FRAME_LOSS:
        return ["frame_loss"]
    names = [name for bit, name in JOINT_ERROR_BITS.items() if code & bit]
    rest = code & ~sum(JOINT_ERROR_BITS)
    if rest:
        names.append(f"unknown_bits_0x{rest:04X}")
    return names


def describe_joint_errors(codes: list[int]) -> str:
    """e.g. "joint 2: position_step_warning; joint 5: position_tracking" (1-based joint numbers)."""
    parts = [f"joint {i + 1}: {', '.join(joint_error_names(c))}" for i, c in enumerate(codes) if c]
    return "; ".join(parts)


class RealmanError(ControllerError):
    """The controller reported a system error code (decoded name in `.name`)."""

    def __init__(self, code: int, detail: str = "") -> None:
        super().__init__(code, system_error_name(code), detail)


class JointFault(ControllerError):
    """One or more joints report error bits; `.joint_codes` holds the raw codes, `.name` the first condition."""

    def __init__(self, joint_codes: list[int]) -> None:
        self.joint_codes = list(joint_codes)
        first = next(c for c in joint_codes if c)
        super().__init__(first, joint_error_names(first)[0], describe_joint_errors(joint_codes))


class ReplyTimeout(DriverError):
    """A command's reply did not arrive in time; `.command` names the command."""

    def __init__(self, command: str, timeout_s: float) -> None:
        self.command = command
        self.timeout_s = timeout_s
        super().__init__(f"no reply to {command!r} within {timeout_s:.3f} s")


class CommandRejected(DriverError):
    """The controller answered a command with failure (e.g. receive_state false) or an error reply."""

    def __init__(self, command: str, reply: dict) -> None:
        self.command = command
        self.reply = reply
        super().__init__(f"controller rejected {command!r}: {reply}")


class ProtocolError(DriverError):
    """A reply that does not have the documented shape."""


class UnsafeCommand(DriverError):
    """The driver refused to send a command that breaks the controller's rules or the joint limits."""


class PushStreamFault(DriverError):
    """The UDP state push cannot be trusted: a datagram from a sender that is not the controller, or one that
    contradicts the stream (drivers/realman/udp_push.py). The state is unknown: the session must stop."""
