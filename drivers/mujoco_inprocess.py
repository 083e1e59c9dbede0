"""A RobotDriver over an in-process SimWorld, for unit tests of the motion core only.

The shipped sim profiles reach MuJoCo through the vendors' protocols (the Realman mock controller, franky-sim); this
driver skips the wire so tests can run thousands of control ticks quickly. Each ``command()`` sets the arm's
position-servo targets to the command's q and advances the physics by one command period
(``round(period / timestep)`` MuJoCo steps), so "one tick" is one command period of simulated time. Time is the
simulation clock (``world.time``), so ``JointState.t`` and the tick times of a test share one clock.

Like a real joint servo with velocity feed-forward (Franka's joint impedance controller, Realman's high-follow mode),
the driver feeds the command's velocity forward: MuJoCo's position actuator applies
``kp (u - q) - kv dq`` (plus the joint damping ``b dq``), so following a ramp at speed ``dq`` needs the set-point
``u = q_cmd + ((kv + b) / kp) dq_cmd``; without it the arm would lag by ``(kv + b) / kp`` (about 50 ms) behind the
command. (Gravity is compensated in the model, ``gravcomp``.)

The gripper is the world's finger actuator (``MujocoGripper``, the driver's ``gripper``): a position target, so a
grasp's force is not modelled.

Every command is kept in ``commands`` (when ``record=True``) so tests can check the stream.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from runtime.contracts import JointCommand, JointState
from runtime.contracts.devices import ConnectionLost, DriverError, Gripper, GripperState, RobotDriver


class MujocoGripper(Gripper):
    """The SimWorld's gripper: a normalized opening target (clipped to [0, 1]; ``force`` is ignored), ``moving``
    while the measured opening is more than 0.02 from it, never ``grasped`` (not sensed). The driver owns the world."""

    def __init__(self, world, need: Callable[[], None]) -> None:
        """``need``: raises ConnectionLost while the driver is not connected."""
        self.world = world
        self._need = need
        self._target = 1.0

    def connect(self) -> None:
        self._need()

    def set_opening(self, opening: float, force: float | None = None) -> None:
        self._need()
        if not math.isfinite(opening):
            raise DriverError(f"gripper opening must be finite, got {opening}")
        self._target = min(1.0, max(0.0, float(opening)))
        self.world.set_gripper(self._target)

    def state(self) -> GripperState:
        w = self.world
        opening = w.gripper_opening()
        return GripperState(opening, grasped=False, t=w.time, moving=abs(opening - self._target) > 0.02)

    def close(self) -> None:
        pass


class MujocoInProcessDriver(RobotDriver):
    def __init__(
        self, world, command_period: float = 0.002, record: bool = False, velocity_feedforward: bool = True
    ) -> None:
        self.world = world
        arm = world.arm
        self._ff = (np.asarray(arm.kv, dtype=float) + float(arm.damping)) / np.asarray(arm.kp, dtype=float)
        self.velocity_feedforward = velocity_feedforward
        self.command_period = float(command_period)
        ts = world.timestep
        self.substeps = max(1, int(round(self.command_period / ts)))
        if abs(self.substeps * ts - self.command_period) > 1e-9:
            raise DriverError(
                f"command period {self.command_period} s is not a multiple of the MuJoCo timestep {ts} s"
            )
        self.dof = 7
        self.record = record
        self.commands: list[JointCommand] = []
        self._connected = False
        self._gripper = MujocoGripper(world, self._need)

    @classmethod
    def for_scene(cls, scene: str, seed: int = 0, **kw) -> "MujocoInProcessDriver":
        from sim_mocks.world import SimWorld  # MuJoCo scenes: only when it builds its own world

        return cls(SimWorld(scene, seed), **kw)

    def connect(self) -> None:
        self._connected = True

    def _need(self) -> None:
        if not self._connected:
            raise ConnectionLost("MuJoCo in-process driver is not connected (call connect())")

    @property
    def time(self) -> float:
        return self.world.time

    def read_state(self) -> JointState:
        self._need()
        w = self.world
        with w.lock:
            return JointState(w.joint_positions(), w.joint_velocities(), w.time, w.gripper_opening())

    def command(self, cmd: JointCommand) -> None:
        self.apply_command(cmd)
        self.world.step(self.substeps)

    def apply_command(self, cmd: JointCommand) -> None:
        """command() without the physics step: the servo targets for the next command period."""
        self._need()
        q = np.asarray(cmd.q, dtype=float)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            raise DriverError(f"command.q must be 7 finite angles, got {cmd.q!r}")
        if self.record:
            self.commands.append(cmd)
        if self.velocity_feedforward:
            dq = np.asarray(cmd.dq, dtype=float)
            if dq.shape == (7,) and np.all(np.isfinite(dq)):
                q = q + self._ff * dq
        self.world.set_joint_targets(q)

    @property
    def gripper(self) -> MujocoGripper:
        return self._gripper

    def step_idle(self) -> None:
        """Advance one command period without a new command (a stale or dropped tick)."""
        self.world.step(self.substeps)

    def stop(self) -> None:
        if self._connected:
            self.world.set_joint_targets(self.world.joint_positions())

    def close(self) -> None:
        self._connected = False
