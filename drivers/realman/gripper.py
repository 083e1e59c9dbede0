"""The Inspire EG2-4C2 on the RM75-B's tool port, driven through the arm controller: `RealmanDriver.gripper`.

A `Gripper` (runtime/contracts/devices.py) over the arm driver's JSON/TCP link (vendor JSON protocol,
drivers/realman/commands.py):

- `set_opening(opening)`: `set_gripper_position` at the opening's Inspire position (1..1000 of the stroke);
- `set_opening(opening, force)`: a grasp: closing (opening < 0.5) is `set_gripper_pick` at the force's Inspire
  setting (50..1000 over 0..140 N), or `set_gripper_pick_on` (it keeps gripping) with `regrip`; opening is
  `set_gripper_release`; both at speed GRIPPER_SPEED;
- each waits for the controller's reply (`{"command": "set_gripper", "state": true}`; a refusal raises
  `CommandRejected`, silence `ReplyTimeout`): the runtime calls it from its gripper thread, never from the tick;
- `state()`: `get_gripper_state`; error bits raise DriverError. The opening it measured is kept in `opening`, which
  the driver reports as `JointState.gripper`.

The arm driver owns the link: `connect()` only checks it is up, `close()` leaves it alone.
"""

from __future__ import annotations

import time
from typing import Callable

from drivers.realman import commands as cmds
from drivers.realman.link import RealmanLink
from runtime.contracts.devices import DriverError, Gripper, GripperState

GRIPPER_SPEED = 500  # Inspire speed setting 1..1000 used for moves and grasps


class RealmanGripper(Gripper):
    def __init__(self, link: Callable[[], RealmanLink], regrip: bool = False) -> None:
        """`link`: the arm driver's connected link (raises ConnectionLost when the driver is not connected)."""
        self._link = link
        self.regrip = regrip
        self.opening = float("nan")  # the opening the last state() measured; NaN before the first

    def connect(self) -> None:
        self._link().check_alive()

    def _command(self, opening: float, force: float | None) -> dict:
        if force is None:
            return cmds.set_gripper_position(cmds.opening_to_gripper(opening))
        if opening >= 0.5:
            return cmds.set_gripper_release(GRIPPER_SPEED)
        builder = cmds.set_gripper_pick_on if self.regrip else cmds.set_gripper_pick
        return builder(GRIPPER_SPEED, cmds.force_to_gripper(force))

    def set_opening(self, opening: float, force: float | None = None) -> None:
        self._link().request(self._command(opening, force))

    def state(self) -> GripperState:
        rep = cmds.parse_gripper_state(self._link().request(cmds.get_gripper_state()))
        if rep.error:
            raise DriverError(f"gripper reports error bits 0x{rep.error:02X} (bit0 stall, bit1 over-temperature, "
                              f"bit2 over-current, bit3 driver, bit4 communication)")
        self.opening = cmds.gripper_to_opening(rep.position)
        return GripperState(opening=self.opening, grasped=rep.grasped, t=time.monotonic(), moving=rep.moving)

    def close(self) -> None:
        pass
