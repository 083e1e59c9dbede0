"""Task instructions for the sim scenes: parse them and judge success from the simulator's state.

Understood instructions (case and trailing punctuation ignored; a colour may be left out where the scene has only
one object of that kind):
    put the {color} block on the {color} plate
    stack the {color} cup into/in/on the {color} cup
    put the {color} block in/into the basket

Success (all from ground truth, base frame; object frames sit at their bottom centres):
- on a plate: the block's centre is over the plate (horizontal distance < plate radius - 1 cm), it lies flat on one
  of its faces (a cube has no up: the face nearest to facing down within 20 deg of it) with that face on the plate's
  top (within 1.5 cm), at rest, and neither finger touches it;
- cup into cup: the inner cup's axis is within 1.5 cm of the outer cup's, its bottom is above the outer cup's bottom
  and below its rim, both are upright (tilt < 20 deg), the inner cup is at rest and not held;
- in the basket: the block's centre is inside the basket's inner walls and below its rim, at rest, not held.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from sim_mocks.scenes.objects import (
    BASKET_HALF,
    BASKET_HEIGHT,
    BASKET_WALL,
    BLOCK_SIZE,
    COLORS,
    CUP_HEIGHT,
    PLATE_RADIUS,
    PLATE_THICKNESS,
    block_centre,
)

REST_SPEED = 0.02  # m/s: slower than this counts as resting
MAX_TILT_DEG = 20.0

_COLOR = "|".join(COLORS)
_PATTERNS: tuple[tuple[str, re.Pattern[str]], ...] = (
    ("block_on_plate",
     re.compile(rf"^(?:put|place) the (?:(?P<a>{_COLOR}) )?block on(?:to)? the (?:(?P<b>{_COLOR}) )?plate$")),
    ("cup_in_cup",
     re.compile(rf"^stack the (?:(?P<a>{_COLOR}) )?cup (?:into|in|on|onto) the (?:(?P<b>{_COLOR}) )?cup$")),
    ("block_in_basket", re.compile(rf"^(?:put|place|drop) the (?:(?P<a>{_COLOR}) )?block (?:in|into) the basket$")),
)
_KINDS = {"block_on_plate": ("block", "plate"), "cup_in_cup": ("cup", "cup"), "block_in_basket": ("block", "basket")}


class UnknownTaskError(ValueError):
    """The instruction is not one the sim scenes can check, or names objects the scene does not have."""


@dataclass(frozen=True)
class Task:
    instruction: str
    kind: str  # block_on_plate | cup_in_cup | block_in_basket
    obj: str  # body name of the object to move
    target: str  # body name of where it goes


# Why a task is not done, in a word each (TaskStatus.why), from the first check that fails; the order of the checks
# follows the task: get the object to the target, set it down there, let go of it, let it come to rest.
NOT_AT_TARGET = "not_at_target"  # too far from the plate's centre / the cup's axis, or not inside the basket
NOT_SET_DOWN = "not_set_down"  # over the target but not resting on / in it (too high, tipped over)
STILL_HELD = "still_held"  # in place, the gripper still holds it
STILL_MOVING = "still_moving"  # in place and released, not yet at rest
DONE = "done"


@dataclass(frozen=True)
class TaskStatus:
    why: str  # DONE, or one of the four codes above
    detail: str  # the same in words, with the numbers

    @property
    def success(self) -> bool:
        return self.why == DONE


class SceneState(Protocol):
    """What the checker reads; SimWorld implements it."""

    object_names: tuple[str, ...]
    finger_bodies: tuple[str, ...]

    def object_poses(self) -> dict[str, np.ndarray]: ...

    def object_speed(self, name: str) -> float: ...

    def contacts_between(self, body_a: str, body_b: str) -> int: ...


def _normalize(text: str) -> str:
    return " ".join(text.lower().strip().rstrip(".!").split())


def _resolve(kind: str, color: str | None, object_names: tuple[str, ...], instruction: str,
             exclude: str | None = None) -> str:
    if kind == "basket":
        if "basket" not in object_names:
            raise UnknownTaskError(f"{instruction!r}: this scene has no basket")
        return "basket"
    if color:
        name = f"{color}_{kind}"
        if name not in object_names:
            have = sorted(n for n in object_names if n.endswith(f"_{kind}"))
            raise UnknownTaskError(f"{instruction!r}: this scene has no {color} {kind}; it has {have}")
        return name
    candidates = sorted(n for n in object_names if n.endswith(f"_{kind}") and n != exclude)
    if len(candidates) != 1:
        raise UnknownTaskError(
            f"{instruction!r}: say which {kind}: the scene has {candidates or 'none'}")
    return candidates[0]


def parse_instruction(instruction: str, object_names: tuple[str, ...]) -> Task:
    """The Task an instruction names in a scene with these objects; UnknownTaskError if it cannot be checked."""
    text = _normalize(instruction)
    for kind, pattern in _PATTERNS:
        m = pattern.match(text)
        if m is None:
            continue
        obj_kind, target_kind = _KINDS[kind]
        obj = _resolve(obj_kind, m.group("a"), object_names, instruction)
        target = _resolve(target_kind, m.groupdict().get("b"), object_names, instruction, exclude=obj)
        if obj == target:
            raise UnknownTaskError(f"{instruction!r}: a cup cannot be stacked into itself")
        return Task(instruction=instruction, kind=kind, obj=obj, target=target)
    forms = ["put the {color} block on the {color} plate", "stack the {color} cup into the {color} cup",
             "put the {color} block in the basket"]
    raise UnknownTaskError(f"the sim scenes cannot check {instruction!r}; they understand: {forms} "
                           f"with colours {sorted(COLORS)}")


def _tilt_deg(t: np.ndarray) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, float(t[2, 2])))))


def _cube_tilt_deg(t: np.ndarray) -> float:
    """How far the cube is from lying flat on whichever face is lowest: its axis nearest to vertical, either way."""
    return math.degrees(math.acos(min(1.0, float(np.max(np.abs(t[2, :3]))))))


def check_task(task: Task, state: SceneState) -> TaskStatus:
    """Is the task done in this state? The detail says why not."""
    poses = state.object_poses()
    obj, target = poses[task.obj], poses[task.target]
    held = any(state.contacts_between(f, task.obj) for f in state.finger_bodies)
    moving = state.object_speed(task.obj) > REST_SPEED

    if task.kind == "block_on_plate":
        centre = block_centre(obj) - target[:3, 3]
        horizontal = float(np.hypot(centre[0], centre[1]))
        if horizontal > PLATE_RADIUS - 0.01:
            return TaskStatus(NOT_AT_TARGET,
                              f"{task.obj} is {horizontal * 100:.1f} cm from the centre of {task.target}")
        bottom = centre[2] - BLOCK_SIZE / 2  # of the lowest face, when it lies flat
        tilt = _cube_tilt_deg(obj)
        if abs(bottom - PLATE_THICKNESS) > 0.015 or tilt > MAX_TILT_DEG:
            return TaskStatus(NOT_SET_DOWN, f"{task.obj} is not resting on {task.target} (height {bottom * 100:.1f} "
                                            f"cm, {tilt:.0f} deg from lying flat)")
    elif task.kind == "cup_in_cup":
        offset = obj[:3, 3] - target[:3, 3]
        horizontal = float(np.hypot(offset[0], offset[1]))
        if _tilt_deg(obj) > MAX_TILT_DEG or _tilt_deg(target) > MAX_TILT_DEG:
            return TaskStatus(NOT_SET_DOWN, f"{task.obj} or {task.target} is tipped over")
        if horizontal > 0.015:
            return TaskStatus(NOT_AT_TARGET, f"{task.obj} is {horizontal * 100:.1f} cm off the axis of {task.target}")
        if not 0.0 < offset[2] < CUP_HEIGHT:
            return TaskStatus(NOT_SET_DOWN,
                              f"{task.obj}'s bottom is {offset[2] * 100:.1f} cm above {task.target}'s bottom")
    elif task.kind == "block_in_basket":
        local = np.linalg.inv(target) @ np.append(block_centre(obj), 1.0)
        inner = BASKET_HALF - BASKET_WALL
        if max(abs(local[0]), abs(local[1])) > inner or not 0.0 < local[2] < BASKET_HEIGHT:
            return TaskStatus(NOT_AT_TARGET, f"{task.obj} is not inside {task.target}")
    else:  # pragma: no cover - parse_instruction only makes the kinds above
        raise UnknownTaskError(f"no checker for task kind {task.kind!r}")
    if held:
        return TaskStatus(STILL_HELD, f"{task.obj} is in place but still held by the gripper")
    if moving:
        return TaskStatus(STILL_MOVING, f"{task.obj} is in place but still moving")
    return TaskStatus(DONE, f"{task.obj} is {'on' if task.kind == 'block_on_plate' else 'in'} {task.target}")


class TaskChecker:
    """Parse once, check every policy step: `TaskChecker(world, "put the red block on the blue plate").status()`."""

    def __init__(self, state: SceneState, instruction: str) -> None:
        self.state = state
        self.task = parse_instruction(instruction, tuple(state.object_names))

    def status(self) -> TaskStatus:
        return check_task(self.task, self.state)

    def success(self) -> bool:
        return self.status().success
