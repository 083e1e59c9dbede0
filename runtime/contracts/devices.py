"""The one interface every robot, gripper and camera adapter implements.

A driver knows nothing about policies. It converts SI units at its edge (Realman: 0.001 deg / 0.001 mm on the wire)
and raises a `DriverError` subclass with a readable message for every failure it can name.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from runtime.contracts.data import CameraFrame, JointCommand, JointState


class DriverError(RuntimeError):
    """A driver-level failure (connection, protocol, controller error)."""


class ConnectionLost(DriverError):
    """The controller stopped answering or the link dropped."""


class ControllerError(DriverError):
    """The controller reported an error code; `code` is the raw value, `name` its decoded name."""

    def __init__(self, code: int, name: str, detail: str = "") -> None:
        self.code = code
        self.name = name
        super().__init__(f"controller error 0x{code:04X} ({name}){': ' + detail if detail else ''}")


@dataclass(frozen=True)
class GripperState:
    opening: float  # normalized, 1 = fully open, 0 = closed
    grasped: bool
    t: float
    moving: bool = False


class RobotDriver(abc.ABC):
    """An arm behind a controller. The runtime calls `command` once per control tick (`command_period` seconds)."""

    #: the period the controller expects commands at, seconds (e.g. 0.01 for Realman movej_canfd high-follow)
    command_period: float = 0.01
    dof: int = 7

    @abc.abstractmethod
    def connect(self) -> None:
        """Open the link, check the controller is healthy, and leave the arm holding its current pose."""

    @abc.abstractmethod
    def read_state(self) -> JointState:
        """The newest measured joint state. Raises ConnectionLost if the state is older than the driver allows."""

    @abc.abstractmethod
    def command(self, cmd: JointCommand) -> None:
        """Send one joint command (already limited and checked by the runtime's safety layers)."""

    @property
    @abc.abstractmethod
    def gripper(self) -> Gripper | None:
        """The gripper this arm's controller drives, as a `Gripper` (the same object on every call), or None: the
        arm has none, or the robot YAML puts it on a device of its own (`driver.gripper: none` / `can`)."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Controller-side stop (after the runtime braked along its own profile, or when it cannot)."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release the link. Safe to call twice."""

    def __enter__(self) -> "RobotDriver":
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass(frozen=True)
class CameraIntrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = ()

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


class Camera(abc.ABC):
    """A camera that yields timestamped RGB frames."""

    serial: str = ""

    @abc.abstractmethod
    def start(self) -> None: ...

    @abc.abstractmethod
    def read(self, timeout: float = 1.0) -> CameraFrame:
        """The newest frame (blocking up to `timeout` s for the first one). Raises DriverError on timeout."""

    def latest(self) -> CameraFrame | None:
        """The newest frame without waiting (None before the first one)."""
        try:
            return self.read(timeout=0.0)
        except DriverError:
            return None

    @abc.abstractmethod
    def intrinsics(self) -> CameraIntrinsics: ...

    @abc.abstractmethod
    def close(self) -> None: ...


class Gripper(abc.ABC):
    """A gripper, the session's one way to it: a device of its own (the CAN gripper, drivers/can_gripper/) or the
    one an arm controller drives (`RobotDriver.gripper`: Realman's tool-port gripper, the Franka Hand, MuJoCo's).

    The runtime posts its openings through runtime/gripper/commander.py (a thread of its own: some vendors' calls
    block until the fingers stop). An arm's own gripper shares the arm driver's link: its `connect()` only checks
    that the driver is connected, and its `close()` leaves the link to the driver."""

    @abc.abstractmethod
    def connect(self) -> None:
        """Open the gripper's link (an arm's own gripper: check the arm driver is connected)."""

    @abc.abstractmethod
    def set_opening(self, opening: float, force: float | None = None) -> None:
        """Move to a normalized opening (1 open, 0 closed); with `force`, grasp (in the device's unit: N, or the
        CAN gripper's protocol effort in N m)."""

    @abc.abstractmethod
    def state(self) -> GripperState:
        """The gripper's latest state."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release the gripper's link (an arm's own gripper: nothing, the arm driver owns it). Safe to call twice."""
