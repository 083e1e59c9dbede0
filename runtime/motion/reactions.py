"""The reaction table: what the stack does about each problem any of its layers finds, in one place.

A layer that finds a problem says *what* and *why* - a ``Verdict(kind, detail)`` - and nothing else; the table says
what is done about it: the reaction, a ``SafetyAction`` (runtime/contracts/data.py; the scale is the one the SafetyLog
records, mildest to strongest), and the layer the event is filed under. So a layer cannot pick its own reaction,
and every event of a kind carries the same action (tests, recordings and summaries read them).

=========  ==========================================================================================================
reaction   what is done
=========  ==========================================================================================================
CLAMP      the layer changed the value to lie inside its limits and goes on (logged; per-tick ones once per streak)
REJECT     the input is dropped, the previous target kept
HOLD       the Cartesian target holds at the current goal (``MotionController.hold``)
BRAKE      jerk-limited stop, then hold (``MotionController.brake``, or the tick's own brake: docstring of
           runtime/motion/controller.py)
ESTOP      stop and stay stopped until reset (``MotionController.estop``); a lost driver ends the session instead
=========  ==========================================================================================================

Who carries a reaction out:

* inside the controller (its tick's stages, ``apply_action``, the target's clamps): ``MotionController._react`` logs
  the verdict and, for BRAKE, starts the stop; the guard's two verdicts are carried out by its fallback (brake from
  the last good command, then hold it);
* outside it (the policy worker's action watchdog, the loop's overrun watchdog): the finder logs its verdict and
  ``carry_out`` gives the controller the command for the reaction (which logs its own ``hold`` / ``brake`` /
  ``estop`` event, as an operator's command would);
* the session's driver faults end the loop (the driver's own stop follows).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from runtime.contracts import SafetyAction, SafetyEvent

if TYPE_CHECKING:
    from runtime.motion.controller import MotionController

CLAMP, REJECT, HOLD, BRAKE, ESTOP = (SafetyAction.CLAMP, SafetyAction.REJECT, SafetyAction.HOLD, SafetyAction.BRAKE,
                                     SafetyAction.ESTOP)


@dataclass(frozen=True)
class Rule:
    """What is done about one kind of verdict, and which layer's event it is."""

    reaction: SafetyAction
    layer: str


#: verdict kind -> rule, grouped by the layer that finds it (docs/architecture.md, "Safety layers")
REACTIONS: dict[str, Rule] = {
    # 1 policy output: the controller's action check (apply_action) and the session's ensembled action
    "action_while_stopped": Rule(REJECT, "policy_output"),
    "bad_action_shape": Rule(REJECT, "policy_output"),
    "non_finite_action": Rule(REJECT, "policy_output"),
    # 2 Cartesian target (runtime/motion/target.py)
    "delta_capped": Rule(CLAMP, "target"),
    "target_lead": Rule(CLAMP, "target"),
    "target_lead_rotation": Rule(CLAMP, "target"),
    "target_workspace": Rule(CLAMP, "target"),
    "target_table_plane": Rule(CLAMP, "target"),
    # 3 IK: the best pose instead (per tick, once per streak)
    "ik_unreachable": Rule(CLAMP, "ik"),
    # 4 safety filter
    "filter_joint_limit": Rule(CLAMP, "filter"),
    "filter_workspace": Rule(CLAMP, "filter"),
    "filter_infeasible": Rule(BRAKE, "filter"),
    # 5 ruckig, 5b stop check
    "ruckig_error": Rule(BRAKE, "ruckig"),
    "stop_check": Rule(BRAKE, "stop_check"),
    # 6 final guard: brake from the last good command; if that is refused too, hold it and latch
    "guard_violation": Rule(BRAKE, "guard"),
    "guard_hold": Rule(ESTOP, "guard"),
    # 7 watchdogs: the measured state (the tick's state check), the policy worker, the control loop
    "non_finite_state": Rule(BRAKE, "watchdog"),
    "stale_joint_state": Rule(BRAKE, "watchdog"),
    "following_error": Rule(BRAKE, "watchdog"),
    "camera_stale": Rule(HOLD, "watchdog"),  # no request for an old frame: the chunks age into action_stale
    "action_stale": Rule(HOLD, "watchdog"),
    "action_timeout": Rule(BRAKE, "watchdog"),
    "loop_overrun": Rule(BRAKE, "watchdog"),
    # 7 the driver link: the session ends (the arm's own controller stops a lost link)
    "driver_lost": Rule(ESTOP, "driver"),
    "driver_command_failed": Rule(ESTOP, "driver"),
    "driver_stop_failed": Rule(ESTOP, "driver"),
    # the controller's commands (an operator, the session ending, carry_out): the record that it acted
    "hold": Rule(HOLD, "controller"),
    "brake": Rule(BRAKE, "controller"),
    "estop": Rule(ESTOP, "controller"),
}

_RANK = {a: i for i, a in enumerate(SafetyAction)}  # SafetyAction is declared mildest first


@dataclass(frozen=True)
class Verdict:
    """A problem one layer found: ``kind`` (a stable machine name, a key of ``REACTIONS``) and ``detail`` (for people).
    What is done about it is the table's: ``reaction`` and ``layer``. A kind the table lacks is refused when the
    verdict is made, not when it is logged."""

    kind: str
    detail: str

    def __post_init__(self) -> None:
        if self.kind not in REACTIONS:
            raise KeyError(f"verdict kind {self.kind!r} has no reaction: add it to REACTIONS in {__name__}")

    @property
    def reaction(self) -> SafetyAction:
        return REACTIONS[self.kind].reaction

    @property
    def layer(self) -> str:
        return REACTIONS[self.kind].layer

    def event(self, t: float) -> SafetyEvent:
        """The SafetyEvent that records this verdict at time t."""
        rule = REACTIONS[self.kind]
        return SafetyEvent(self.kind, self.detail, t, rule.reaction, rule.layer)


def stronger(reaction: SafetyAction, than: SafetyAction | None) -> bool:
    """Whether ``reaction`` goes further than ``than`` (None: nothing done yet). A watchdog whose finding persists
    acts again only when it escalates (a hold, then a brake; never a hold after the brake)."""
    return than is None or _RANK[reaction] > _RANK[than]


def carry_out(motion: MotionController, kind: str, reason: str, t: float | None = None) -> None:
    """The controller's command for a verdict of ``kind`` found outside it (its finder has logged the verdict):
    HOLD holds the target, BRAKE brakes, ESTOP e-stops, each for ``reason`` (``t``: the controller's latest time
    when None); CLAMP and REJECT ask nothing of the arm."""
    reaction = REACTIONS[kind].reaction
    if reaction is HOLD:
        motion.hold(reason, t)
    elif reaction is BRAKE:
        motion.brake(reason, t=t)
    elif reaction is ESTOP:
        motion.estop(reason, t)
