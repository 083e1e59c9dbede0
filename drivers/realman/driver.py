"""RealmanDriver: the RM75-B behind its controller, over the vendor's JSON/TCP protocol and UDP state push.

Connect: open TCP, bind the UDP push port, read `current_arm_state`; if the controller reports an error, clear it
once (`clear_system_err`) and give up with the named error if it stays; configure the push (`set_realtime_push`,
cycle = command period / 5 ms) to udp_ip:udp_port and wait for the first datagram; then hold the current pose (one
`movej_canfd` frame at the measured joints).

Streaming: `command()` sends one `movej_canfd` frame (no reply). Before sending it enforces the controller's rules
and the vendor's joint ranges, and refuses (`UnsafeCommand`, naming the joint) rather than sends anything else:
- every value finite and inside [q_min, q_max] of the arm's vendor limits (checked in rad and again as wire ints);
- per frame, |q - q_previous_frame| <= 10 deg, and |q - q_previous_frame| / command_period <= min(180 deg/s, dq_max)
  (vendor: "a step larger than 10 deg per frame or 180 deg/s is ignored by the joints"). The speed uses the
  configured period, the one the controller's followers interpolate over, not the jittery send interval.

State: `read_state()` returns the newest UDP push sample, taken only from the controller's address and push source
port (driver.host, driver.push_source_port); a push from anyone else, or one that contradicts the stream, raises
`PushStreamFault` from every later `read_state()` (drivers/realman/udp_push.py). When the newest sample is older
than 2 command periods the driver polls `get_current_arm_state` with a one-period timeout; when that fails too it
raises `ConnectionLost`: a dead or hung controller is noticed within 3 command periods (`stale_after_s`, default
3 periods; a test on an overloaded shared machine may loosen it, a robot should not). A TCP connection that closes
is noticed by the reader thread at once and every call raises `ConnectionLost`. System error codes in the state raise `RealmanError` (named, e.g.
"collision"); joint error bits raise `JointFault`, except the position-step warning (a frame the joints ignored),
which is counted in `step_warnings`.

Reconnect: `reconnect()` retries with bounded exponential backoff (`ReconnectPolicy`), re-reads the state and holds.
It never resumes motion: until the runtime calls `read_state()` again, `command()` refuses, and the next frame's
step is checked against the joints measured then. The same holds after `stop()` and `clear_errors()`.
"""

from __future__ import annotations

import math
import socket
import time
from dataclasses import dataclass

import numpy as np

from drivers.realman import commands as cmds
from drivers.realman import wire
from runtime.contracts.devices import ConnectionLost, DriverError, RobotDriver
from drivers.realman.errors import (
    JOINT_STEP_WARNING,
    JointFault,
    PushStreamFault,
    RealmanError,
    ReplyTimeout,
    UnsafeCommand,
    describe_joint_errors,
    system_error_name,
)
from drivers.realman.gripper import RealmanGripper
from drivers.realman.link import RealmanLink
from drivers.realman.udp_push import PushReceiver
from runtime.config import schema
from runtime.contracts import JointCommand, JointState
from runtime.vendor_limits import RM75B, ArmLimits

#: controller rules for pass-through (movej_canfd) frames, vendor JSON protocol "movej_canfd"
MAX_STEP_RAD = math.radians(10.0)
MAX_PASSTHROUGH_SPEED_RAD_S = math.radians(180.0)
PUSH_UNIT_S = 0.005  # set_realtime_push cycle unit


@dataclass(frozen=True)
class ReconnectPolicy:
    """Bounded retries: attempt k (0-based) waits min(base_delay_s * 2**k, max_delay_s) before trying."""

    attempts: int = 5
    base_delay_s: float = 0.1
    max_delay_s: float = 1.0

    def delays(self) -> list[float]:
        return [0.0] + [min(self.base_delay_s * 2**k, self.max_delay_s) for k in range(self.attempts - 1)]


class RealmanDriver(RobotDriver):
    def __init__(
        self,
        cfg: schema.RealmanDriver,
        limits: ArmLimits = RM75B,
        reconnect_policy: ReconnectPolicy = ReconnectPolicy(),
        regrip: bool = False,
        stale_after_s: float | None = None,
    ) -> None:
        if limits.dof != 7:
            raise ValueError(f"RealmanDriver drives a 7-DoF arm, limits {limits.name!r} have {limits.dof}")
        self.cfg = cfg
        self.limits = limits
        self.reconnect_policy = reconnect_policy
        self.command_period = float(cfg.command_period_s)
        self.dof = 7
        self._q_min = np.asarray(limits.q_min, dtype=float)
        self._q_max = np.asarray(limits.q_max, dtype=float)
        self._wire_min = [math.ceil(math.degrees(v) * 1000) for v in self._q_min]
        self._wire_max = [math.floor(math.degrees(v) * 1000) for v in self._q_max]
        self._max_step = np.minimum(MAX_STEP_RAD, np.minimum(MAX_PASSTHROUGH_SPEED_RAD_S,
                                                             np.asarray(limits.dq_max)) * self.command_period)
        #: no state for this long raises ConnectionLost: 2/3 of it waiting for the push, 1/3 for a poll's reply
        self.stale_after_s = 3.0 * self.command_period if stale_after_s is None else float(stale_after_s)
        self.push_stale_s = self.stale_after_s * 2.0 / 3.0
        self.poll_timeout_s = max(0.003, self.stale_after_s / 3.0)
        self._link: RealmanLink | None = None
        self._push: PushReceiver | None = None
        self._last_q: np.ndarray | None = None  # the last frame sent (or the measured pose after (re)connect)
        self._must_read_state = True
        #: the Inspire on the tool port, through this driver's link (drivers/realman/gripper.py)
        self._gripper = RealmanGripper(lambda: self.link, regrip) if cfg.gripper == "controller" else None
        self._last_poll_q: tuple[np.ndarray, float] | None = None
        self._step_warning_on = False
        # counters, for tests, logs and the bench
        self.frames_sent = 0
        self.polls = 0
        self.step_warnings = 0
        self.send_times: list[float] = []
        self.record_send_times = False

    # ------------------------------------------------------------------------------------------------ lifecycle
    @property
    def link(self) -> RealmanLink:
        if self._link is None:
            raise ConnectionLost("Realman driver is not connected (call connect())")
        return self._link

    def _start_push(self) -> None:
        if self._push is None:
            push = PushReceiver(self.cfg.udp_ip, self.cfg.udp_port, max_joint_speed=np.asarray(self.limits.dq_max))
            push.start()  # raises DriverError naming the port when it is taken
            self._push = push
        try:
            controller_ip = socket.gethostbyname(self.cfg.host)
        except OSError as e:
            self.close()
            raise ConnectionLost(f"cannot resolve the Realman controller address driver.host={self.cfg.host!r}: "
                                 f"{e}") from None
        # only the controller's own push is the state: its address, and driver.push_source_port (0: the port of its
        # first push after this (re)connect)
        self._push.expect_source(controller_ip, self.cfg.push_source_port)

    def connect(self) -> None:
        if self._link is not None and self._link.alive:
            return
        if self._link is not None:
            self._link.close()
            self._link = None
        self._start_push()
        try:
            self._open_with_retries()
            self._bring_up()
        except BaseException:
            self.close()
            raise

    def _open_with_retries(self, delays: list[float] | None = None) -> None:
        last: Exception | None = None
        for d in delays if delays is not None else self.reconnect_policy.delays():
            time.sleep(d)
            link = RealmanLink(self.cfg.host, self.cfg.port, self.cfg.connect_timeout_s, self.cfg.reply_timeout_s)
            try:
                link.open()
            except ConnectionLost as e:
                last = e
                continue
            self._link = link
            return
        assert last is not None
        raise last

    def _bring_up(self) -> None:
        link = self.link
        state = cmds.parse_arm_state(link.request(cmds.get_current_arm_state()))
        if state.errors:
            link.request(cmds.clear_system_err())
            state = cmds.parse_arm_state(link.request(cmds.get_current_arm_state()))
            if state.errors:
                raise RealmanError(state.errors[0], "reported at connect and still present after clear_system_err")
        assert self._push is not None
        cycle = max(1, int(round(self.command_period / PUSH_UNIT_S)))
        link.request(cmds.set_realtime_push(cycle=cycle, port=self._push.port, ip=self.cfg.udp_ip))
        seq = self._push.latest().seq if self._push.latest() is not None else 0
        sample = self._push.wait_newer(seq, self.cfg.connect_timeout_s)
        self._check_push_trusted()
        if sample is None:
            raise ConnectionLost(
                f"no UDP state push from the controller arrived at {self.cfg.udp_ip}:{self._push.port} within "
                f"{self.cfg.connect_timeout_s:.1f} s (is driver.udp_ip this machine's address? firewall?)")
        q = sample.q.copy()
        self._check_range(q, "measured joint position at connect")
        self._last_q = q
        self.link.send(cmds.movej_canfd(self._to_wire(q), follow=self.cfg.follow))  # hold where it is
        self._must_read_state = True
        self._step_warning_on = False

    def reconnect(self) -> None:
        """Drop the link and connect again (bounded retries with backoff). Motion never resumes by itself:
        `command()` refuses until `read_state()` has been called."""
        if self._link is not None:
            self._link.close()
            self._link = None
        self._start_push()
        self._open_with_retries()
        self._bring_up()

    def close(self) -> None:
        if self._link is not None:
            self._link.close()
            self._link = None
        if self._push is not None:
            self._push.close()
            self._push = None

    # ------------------------------------------------------------------------------------------------ state
    def _check_push_trusted(self) -> None:
        assert self._push is not None
        if self._push.fault is not None:
            raise PushStreamFault(f"Realman UDP state push on {self.cfg.udp_ip}:{self._push.port}: {self._push.fault}")

    def read_state(self) -> JointState:
        link = self.link
        link.check_alive()
        self._check_push_trusted()
        now = time.monotonic()
        s = self._push.latest()
        if s is not None and now - s.t <= self.push_stale_s:
            self._check_errors(s.report.errors, s.report.joint_errors)
            state = JointState(q=s.q.copy(), dq=s.dq.copy(), t=s.t, gripper=self._gripper_opening())
        else:
            state = self._poll_state(now, s.t if s is not None else None)
        if self._must_read_state:  # after (re)connect, a stop or an error reset: re-anchor the step check here
            self._last_q = state.q.copy()
            self._must_read_state = False
        return state

    def _poll_state(self, now: float, t_push: float | None) -> JointState:
        silent = "never arrived" if t_push is None else f"silent for {1000 * (now - t_push):.0f} ms"
        try:
            reply = self.link.request(cmds.get_current_arm_state(), timeout_s=self.poll_timeout_s)
        except ReplyTimeout:
            raise ConnectionLost(
                f"Realman controller {self.cfg.host}:{self.cfg.port}: no state (UDP push {silent}, "
                f"get_current_arm_state unanswered after {1000 * self.poll_timeout_s:.0f} ms)") from None
        self.polls += 1
        st = cmds.parse_arm_state(reply)
        self._check_errors(st.errors, [])
        t = time.monotonic()
        q = np.asarray(st.q)
        prev = self._last_poll_q
        dq = (q - prev[0]) / (t - prev[1]) if prev is not None and t > prev[1] and t - prev[1] < 0.1 else np.zeros(7)
        self._last_poll_q = (q, t)
        return JointState(q=q, dq=dq, t=t, gripper=self._gripper_opening())

    def _gripper_opening(self) -> float:
        """JointState.gripper: the opening the gripper's last state query measured (NaN without one)."""
        return self._gripper.opening if self._gripper is not None else float("nan")

    def _check_errors(self, errors: list[int], joint_errors: list[int]) -> None:
        if errors:
            names = ", ".join(f"0x{c:04X} {system_error_name(c)}" for c in errors)
            raise RealmanError(errors[0], f"controller state reports {names}")
        warn = any(c & JOINT_STEP_WARNING for c in joint_errors)
        if warn and not self._step_warning_on:
            self.step_warnings += 1
        self._step_warning_on = warn
        faults = [c & ~JOINT_STEP_WARNING if c != 0xF000 else c for c in joint_errors]
        if any(faults):
            raise JointFault(faults)

    # ------------------------------------------------------------------------------------------------ motion
    def _check_range(self, q: np.ndarray, what: str) -> None:
        if q.shape != (7,):
            raise UnsafeCommand(f"{what}: needs 7 joint angles, got shape {q.shape}")
        bad = ~np.isfinite(q)
        if bad.any():
            i = int(np.argmax(bad))
            raise UnsafeCommand(f"{what}: joint {i + 1} is {q[i]} (not finite); nothing sent")
        out = (q < self._q_min) | (q > self._q_max)
        if out.any():
            i = int(np.argmax(out))
            raise UnsafeCommand(
                f"{what}: joint {i + 1} = {q[i]:.4f} rad is outside [{self._q_min[i]:.4f}, {self._q_max[i]:.4f}] "
                f"({self.limits.name} range); nothing sent")

    def _to_wire(self, q: np.ndarray) -> list[int]:
        ints = wire.joints_to_wire(q)
        for i, v in enumerate(ints):
            if not self._wire_min[i] <= v <= self._wire_max[i]:
                raise UnsafeCommand(f"joint {i + 1} = {v} (0.001 deg) is outside the wire range "
                                    f"[{self._wire_min[i]}, {self._wire_max[i]}]; nothing sent")
        return ints

    def check_command(self, q) -> np.ndarray:
        """The checks `command` applies (range, step, speed), without sending. Returns q as an array."""
        q = np.asarray(q, dtype=float)
        self._check_range(q, "command.q")
        if self._last_q is not None:
            step = np.abs(q - self._last_q)
            over = step > self._max_step + 1e-12
            if over.any():
                i = int(np.argmax(step / self._max_step))
                raise UnsafeCommand(
                    f"command.q: joint {i + 1} steps {math.degrees(step[i]):.3f} deg in one frame, more than "
                    f"{math.degrees(self._max_step[i]):.3f} deg (10 deg per frame and "
                    f"{math.degrees(self._max_step[i]) / self.command_period:.0f} deg/s at a "
                    f"{1000 * self.command_period:.0f} ms period); nothing sent")
        return q

    def command(self, cmd: JointCommand) -> None:
        link = self.link
        link.check_alive()
        if self._must_read_state:
            raise DriverError("Realman driver: call read_state() after connect/reconnect before streaming commands "
                              "(motion never resumes by itself)")
        q = self.check_command(cmd.q)
        frame = cmds.movej_canfd(self._to_wire(q), follow=self.cfg.follow)
        link.send(frame)
        self._last_q = q
        self.frames_sent += 1
        if self.record_send_times:
            self.send_times.append(time.perf_counter())

    def stop(self, slow: bool = False) -> None:
        """Controller-side stop: `set_arm_stop` (fastest; the trajectory is not recoverable) or `set_arm_slow_stop`."""
        self.link.request(cmds.set_arm_slow_stop() if slow else cmds.set_arm_stop())
        self._must_read_state = True  # the arm stopped somewhere else than the last frame: re-read before streaming

    def pause(self) -> None:
        self.link.request(cmds.set_arm_pause())

    def resume(self) -> None:
        self.link.request(cmds.set_arm_continue())

    def delete_current_trajectory(self) -> None:
        self.link.request(cmds.set_delete_current_trajectory())

    def clear_errors(self) -> None:
        """`clear_system_err`, then re-read the state; like a reconnect, the runtime must read_state() again."""
        self.link.request(cmds.clear_system_err())
        st = cmds.parse_arm_state(self.link.request(cmds.get_current_arm_state()))
        if st.errors:
            raise RealmanError(st.errors[0], "still present after clear_system_err")
        assert self._push is not None
        latest = self._push.latest()
        # a datagram sent before the clear may still be in flight: wait for one sent after it
        self._push.wait_newer(latest.seq if latest is not None else 0, 2.0 * self.stale_after_s)
        self._push.wait_newer(self._push.latest().seq if self._push.latest() else 0, 2.0 * self.stale_after_s)
        self._last_q = np.asarray(st.q)
        self._must_read_state = True

    def move_to(self, q, speed_percent: int = 20, timeout_s: float = 30.0) -> None:
        """Controller-planned `movej` to q (rad), waiting for its completion (for setup, not for streaming)."""
        q = np.asarray(q, dtype=float)
        self._check_range(q, "move_to q")
        t0 = time.monotonic()
        self.link.request(cmds.movej(self._to_wire(q), v=int(speed_percent)))
        self.link.wait_trajectory_done(0, t0, timeout_s)
        self._last_q = q
        self._must_read_state = True

    # ------------------------------------------------------------------------------------------------ gripper
    @property
    def gripper(self) -> RealmanGripper | None:
        """The tool-port gripper (driver.gripper: controller), else None (none, or can: a device of its own)."""
        return self._gripper

    # ------------------------------------------------------------------------------------------------ diagnostics
    def push_receiver(self) -> PushReceiver | None:
        return self._push

    def describe_joint_errors(self, codes: list[int]) -> str:
        return describe_joint_errors(codes)
