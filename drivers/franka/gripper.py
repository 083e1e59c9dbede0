"""The Franka Hand through franky.Gripper, in normalized openings (1 = open, 0 = closed).

opening = width / max_width (max_width from the gripper state, ~0.08 m; before homing it may read 0, then the
nominal 0.08 m is used). Opening commands use `move(width, speed)`; closing commands with a force use
`grasp(width, speed, force, epsilon_inner, epsilon_outer)` with a wide outer tolerance, so the grasp succeeds
wherever the fingers stop on an object between the target and fully open. libfranka then reports `is_grasped`
while the object is held; fingers that closed on nothing (width below `EMPTY_WIDTH_M`) do not count as a grasp.

libfranka's gripper calls block until the fingers stop (up to seconds), so commands go out with franky's
`*_async` variants and the state is read by a poll thread at `poll_hz`: neither the control tick nor
`state()` ever waits for the gripper.

`FrankaDriver.gripper` is a `FrankaHandGripper`: the driver's hand (opened by the driver's connect, closed by its
close, as libfranka's gripper connection belongs with the robot's) as runtime/contracts/devices.py's `Gripper`.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Callable

import franky

from runtime.contracts.devices import DriverError, Gripper, GripperState

log = logging.getLogger(__name__)

NOMINAL_MAX_WIDTH_M = 0.08
MAX_FORCE_N = 140.0  # Franka Hand: 70 N continuous, 140 N peak
EMPTY_WIDTH_M = 0.003


class FrankaHand:
    def __init__(self, host: str, speed_m_s: float = 0.1, poll_hz: float = 20.0) -> None:
        if not speed_m_s > 0:
            raise DriverError(f"gripper speed must be > 0 m/s, got {speed_m_s}")
        self.speed = float(speed_m_s)
        try:
            self._gripper = franky.Gripper(host)
        except Exception as e:  # franky raises its own NetworkException / IncompatibleVersionException types
            raise DriverError(f"Franka Hand at {host}: {type(e).__name__}: {e}") from e
        self._target: tuple[float, float | None] | None = None
        self._future = None
        self._lock = threading.Lock()
        self._state = self._read()
        self._stop = threading.Event()
        self._period = 1.0 / poll_hz
        self._thread = threading.Thread(target=self._poll, name="franka-hand-state", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------------------------------------ state
    def _read(self) -> GripperState:
        s = self._gripper.state
        max_w = float(s.max_width) if s.max_width > 1e-3 else NOMINAL_MAX_WIDTH_M
        width = float(s.width)
        future = self._future
        moving = future is not None and not future.wait(0.0)
        grasped = bool(s.is_grasped) and width > EMPTY_WIDTH_M
        return GripperState(opening=min(1.0, max(0.0, width / max_w)), grasped=grasped, t=time.monotonic(),
                            moving=moving)

    def _poll(self) -> None:
        while not self._stop.wait(self._period):
            try:
                state = self._read()
            except Exception as e:  # connection gone: keep the last state, its `t` shows its age
                log.debug("gripper state read failed: %s", e)
                continue
            with self._lock:
                self._state = state

    def state(self) -> GripperState:
        with self._lock:
            return self._state

    @property
    def max_width(self) -> float:
        w = float(self._gripper.max_width)
        return w if w > 1e-3 else NOMINAL_MAX_WIDTH_M

    # --------------------------------------------------------------------------------------------- commands
    def command(self, opening: float, force: float | None = None) -> bool:
        """Start moving to `opening` (grasp with `force` N when given). Returns False if it repeats the running
        command (nothing is sent)."""
        if not isinstance(opening, (int, float)) or not math.isfinite(opening) or not 0.0 <= opening <= 1.0:
            raise DriverError(f"gripper opening must be a finite number in [0, 1], got {opening!r}")
        if force is not None and (not math.isfinite(force) or not 0.0 < force <= MAX_FORCE_N):
            raise DriverError(f"gripper force must be in (0, {MAX_FORCE_N:g}] N, got {force!r}")
        target = (round(float(opening), 4), None if force is None else round(float(force), 2))
        if target == self._target and self._future is not None and (not self._future.wait(0.0) or force is not None):
            return False  # same command still running, or a grasp that already holds
        max_w = self.max_width
        width = float(opening) * max_w
        if force is None:
            self._future = self._gripper.move_async(width, self.speed)
        else:
            self._future = self._gripper.grasp_async(width, self.speed, float(force), epsilon_inner=0.005,
                                                     epsilon_outer=max_w)
        self._target = target
        return True

    def wait(self, timeout: float) -> bool | None:
        """Wait for the last command; its success (None if it is still running after `timeout` s)."""
        future = self._future
        if future is None:
            return True
        if not future.wait(timeout):
            return None
        return bool(future.get())

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self._future = None
        self._gripper = None


class FrankaHandGripper(Gripper):
    """The connected FrankaDriver's hand as a `Gripper`; `force` (N) makes a command a grasp (FrankaHand.command)."""

    def __init__(self, hand: Callable[[], FrankaHand]) -> None:
        """`hand`: the driver's hand (raises ConnectionLost when the driver is not connected)."""
        self._hand = hand

    def connect(self) -> None:
        self._hand()

    def set_opening(self, opening: float, force: float | None = None) -> None:
        self._hand().command(opening, force)

    def state(self) -> GripperState:
        return self._hand().state()

    def close(self) -> None:
        pass
