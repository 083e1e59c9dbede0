"""Gripper commands off the control thread.

Vendor gripper calls can block (Realman's gripper commands wait for the controller's reply; franky's gripper moves
are blocking calls), so the control loop only posts the newest wanted opening here and a worker thread sends it to
the `Gripper` (runtime/contracts/devices.py: the CAN gripper, or the arm driver's own, `driver.gripper`).
Only the newest request matters: an older one that was not sent yet is replaced.
"""

from __future__ import annotations

import threading
from typing import Callable

from runtime.contracts.devices import Gripper


class GripperCommander:
    def __init__(self, gripper: Gripper, on_error: Callable[[Exception], None]) -> None:
        self._gripper = gripper
        self._on_error = on_error
        self._wanted: tuple[float, float | None] | None = None
        self._cond = threading.Condition()
        self._closed = False
        self.sent = 0
        self._thread = threading.Thread(target=self._run, daemon=True, name="gripper-commander")
        self._thread.start()

    def request(self, opening: float, force: float | None = None) -> None:
        with self._cond:
            self._wanted = (float(opening), force)
            self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                while self._wanted is None and not self._closed:
                    self._cond.wait()
                if self._closed:
                    return
                opening, force = self._wanted
                self._wanted = None
            try:
                self._gripper.set_opening(opening, force)
                self.sent += 1
            except Exception as e:  # noqa: BLE001 - reported to the runtime, which decides
                self._on_error(e)

    def close(self) -> None:
        """Stop the thread (a request not sent yet is dropped); the gripper's own link stays with its owner."""
        with self._cond:
            self._closed = True
            self._cond.notify()
        self._thread.join(timeout=2.0)


class NoGripper:
    """The gripper channel of an arm without one (`driver.gripper: none`, so `driver.gripper` is None): the policy's
    gripper values have nowhere to go, and the session's requests are dropped."""

    def request(self, opening: float, force: float | None = None) -> None:
        """Nothing to move."""

    def close(self) -> None:
        """Nothing to release."""


def gripper_channel(gripper: Gripper | None, on_error: Callable[[Exception], None]) -> GripperCommander | NoGripper:
    """The session's gripper channel: a GripperCommander over `gripper` (the CAN gripper or `driver.gripper`), or
    NoGripper when there is none."""
    return GripperCommander(gripper, on_error) if gripper is not None else NoGripper()
