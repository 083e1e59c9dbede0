"""Gripper adapter for the AgileX PiPER gripper protocol over python-can (see piper_protocol.py).

Lost frames: control frames carry an absolute target, so the adapter simply re-sends the current target every
`resend_period_s` until the feedback shows it reached (an idempotent command survives any single lost frame).
Silence: `state()` raises ConnectionLost when no feedback frame arrived for `timeout_s`.
Connect: wait for the gripper's first feedback, then enable it (clearing any error) with its measured stroke as the
target, so that enabling never moves the fingers.
The runtime builds it from the robot YAML's `can_gripper:` section (`from_config`) when `driver.gripper` is `can`.
"""

from __future__ import annotations

import threading
import time
from typing import TYPE_CHECKING

import can

from runtime.contracts.devices import ConnectionLost, DriverError, Gripper, GripperState
from drivers.can_gripper.piper_protocol import (
    CONTROL_ID,
    FEEDBACK_ID,
    GripperControl,
    GripperFeedback,
    decode_feedback,
    encode_control,
)

if TYPE_CHECKING:
    from runtime.config.schema import CanGripper as CanGripperConfig

REACHED_TOL_M = 0.0015


class CanGripper(Gripper):
    def __init__(
        self,
        interface: str = "socketcan",
        channel: str = "can0",
        bitrate: int = 1_000_000,
        max_stroke_m: float = 0.07,
        timeout_s: float = 0.1,
        default_effort_nm: float = 1.0,
        resend_period_s: float = 0.02,
        port: int | None = None,
    ) -> None:
        self._bus_args = dict(interface=interface, channel=channel, bitrate=bitrate)
        if port is not None:  # python-can's udp_multicast interface: the UDP port of the group
            self._bus_args["port"] = port
        self.max_stroke_m = max_stroke_m
        self.timeout_s = timeout_s
        self.default_effort_nm = default_effort_nm
        self.resend_period_s = resend_period_s
        self._bus: can.BusABC | None = None
        self._feedback: GripperFeedback | None = None
        self._t_feedback = float("-inf")
        self._target: GripperControl | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.frames_sent = 0
        self.bad_frames = 0

    @classmethod
    def from_config(cls, section: "CanGripperConfig", overrides: dict | None = None) -> "CanGripper":
        """From a robot YAML's `can_gripper:` section (runtime/config/schema.py CanGripper); `overrides` replace
        fields (the sim launcher's bus port)."""
        c = section.model_copy(update=overrides) if overrides else section
        return cls(interface=c.interface, channel=c.channel, bitrate=c.bitrate, max_stroke_m=c.max_stroke_m,
                   timeout_s=c.timeout_s, port=c.port)

    # ------------------------------------------------------------------------------------------------ lifecycle
    def connect(self) -> None:
        try:
            self._bus = can.Bus(**self._bus_args)
        except (can.CanError, OSError, ValueError) as e:
            raise DriverError(f"CAN gripper: cannot open {self._bus_args['interface']}:{self._bus_args['channel']}: {e}") from e
        self._stop.clear()
        self._thread = threading.Thread(target=self._io_loop, name="can-gripper", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + max(1.0, 10 * self.timeout_s)
        while self._feedback is None:
            if time.monotonic() > deadline:
                self.close()
                raise ConnectionLost(f"CAN gripper on {self._bus_args['channel']}: no feedback frame 0x{FEEDBACK_ID:03X}")
            time.sleep(0.005)
        hold = self._feedback.stroke_m  # enable where it is: enabling must not move the fingers
        self._send(GripperControl(hold, self.default_effort_nm, enable=True, clear_error=True), remember=False)
        with self._lock:
            self._target = GripperControl(hold, self.default_effort_nm, enable=True)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None

    # ------------------------------------------------------------------------------------------------ commands
    def set_opening(self, opening: float, force: float | None = None) -> None:
        """Normalized opening (1 open, 0 closed). `force` is the effort limit in N m (protocol unit), clamped."""
        if not (0.0 <= opening <= 1.0):
            raise ValueError(f"gripper opening {opening} outside [0, 1]")
        effort = self.default_effort_nm if force is None else min(max(force, 0.0), 5.0)
        self._send(GripperControl(opening * self.max_stroke_m, effort, enable=True))

    def state(self) -> GripperState:
        age = time.monotonic() - self._t_feedback
        if self._feedback is None or age > self.timeout_s:
            raise ConnectionLost(f"CAN gripper: no feedback for {age:.3f} s (timeout {self.timeout_s} s)")
        fb = self._feedback
        if fb.faults:
            raise DriverError(f"CAN gripper reports faults: {', '.join(sorted(fb.faults))}")
        target = self._target
        moving = target is not None and abs(target.stroke_m - fb.stroke_m) > REACHED_TOL_M
        # holding force while not at the commanded stroke = an object between the fingers
        grasped = moving and abs(fb.effort_nm) > 0.5 * (target.effort_nm if target else 1.0)
        return GripperState(opening=min(max(fb.stroke_m / self.max_stroke_m, 0.0), 1.0), grasped=grasped, t=self._t_feedback, moving=moving and not grasped)

    # ------------------------------------------------------------------------------------------------ bus I/O
    def _send(self, control: GripperControl, remember: bool = True) -> None:
        if self._bus is None:
            raise DriverError("CAN gripper: not connected")
        if remember:
            with self._lock:
                self._target = control
        self._bus.send(can.Message(arbitration_id=CONTROL_ID, data=encode_control(control), is_extended_id=False))
        self.frames_sent += 1

    def _io_loop(self) -> None:
        next_resend = time.monotonic() + self.resend_period_s
        while not self._stop.is_set():
            msg = self._bus.recv(timeout=self.resend_period_s / 2) if self._bus else None
            if msg is not None and msg.arbitration_id == FEEDBACK_ID:
                try:
                    self._feedback = decode_feedback(msg.data)
                    self._t_feedback = time.monotonic()
                except ValueError:
                    self.bad_frames += 1
            now = time.monotonic()
            if now >= next_resend:
                next_resend = now + self.resend_period_s
                target, fb = self._target, self._feedback
                if target is not None and (fb is None or abs(target.stroke_m - fb.stroke_m) > REACHED_TOL_M):
                    try:
                        self._send(target, remember=False)
                    except (can.CanError, DriverError):
                        pass
