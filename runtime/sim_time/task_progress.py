"""How far an attempt got, when it did not finish: partial progress of a sim task, read from the simulator's state.

A success rate of 0 % says nothing about whether a policy is close; the stages of a pick-and-place do. At each camera
frame (the session's own sampling of the world, so nothing extra runs in the physics loop) it records

    closest_cm     the closest the TCP came to the object to move (its centre);
    touched        a finger body was in contact with the object at some frame;
    lift_cm        the highest the object rose above where it started;
    to_target_cm   the object's final horizontal distance from its target's centre (plate, cup, basket).

and the stages they imply: reached (closest_cm <= REACH_CM), grasped (touched and lifted >= LIFT_CM), placed (the
task checker's success). Thresholds are in the scene's terms: a block is 4 cm, so a TCP within 3 cm of its centre
is at it, and 2 cm of lift is off the table.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sim_mocks.tasks import Task

REACH_CM = 3.0
LIFT_CM = 2.0


class TaskProgress:
    def __init__(self, world: Any, task: Task) -> None:
        self.world = world
        self.task = task
        self.closest_m = float("inf")
        self.touched = False
        self.start_z: float | None = None
        self.max_z = -float("inf")
        self.to_target_m = float("nan")
        self.frames = 0

    def observe(self, t: float) -> None:
        w, task = self.world, self.task
        with w.lock:
            poses = w.object_poses()
            tcp = w.tcp_pose()[:3, 3]
            touching = any(w.contacts_between(f, task.obj) for f in w.finger_bodies)
        obj = poses[task.obj][:3, 3]
        if self.start_z is None:
            self.start_z = float(obj[2])
        self.closest_m = min(self.closest_m, float(np.linalg.norm(tcp - obj)))
        self.touched = self.touched or bool(touching)
        self.max_z = max(self.max_z, float(obj[2]))
        offset = obj - poses[task.target][:3, 3]
        self.to_target_m = float(np.hypot(offset[0], offset[1]))
        self.frames += 1

    def summary(self) -> dict[str, Any]:
        if not self.frames:
            return {"closest_cm": None, "touched": False, "lift_cm": None, "to_target_cm": None,
                    "reached": False, "grasped": False}
        lift_cm = 100.0 * (self.max_z - (self.start_z or 0.0))
        closest_cm = 100.0 * self.closest_m
        return {"closest_cm": round(closest_cm, 2), "touched": self.touched, "lift_cm": round(lift_cm, 2),
                "to_target_cm": round(100.0 * self.to_target_m, 2), "reached": closest_cm <= REACH_CM,
                "grasped": self.touched and lift_cm >= LIFT_CM}
