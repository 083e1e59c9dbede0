"""FrankaDriver: a RobotDriver for the Franka FR3 / Panda on franky-control (libfranka over FCI, or franky-sim).

Streaming: `command()` hands each tick's (q, dq) to franky as an asynchronous, preemptive motion (streaming.py).
The default, "joint_velocity", issues `JointVelocityMotion(dq + k (q - q_measured))` every tick: franky's Ruckig
ramps libfranka's commanded velocity within the acceleration and jerk limits, so the 1 kHz signal stays continuous
when the runtime's ticks jitter, and the short hold of each motion stops the arm if the ticks stop.
drivers/bench/franka.py measured it against re-issued JointMotions and franky's impedance tracking motion (figures
in streaming.py); `stream=` picks another mode.

Dynamics limits: franky's joint velocity / acceleration / jerk limits are set to min(franky's maximum, `limits`),
and all of franky's own motions are scaled by `cfg.relative_dynamics_factor` (franky multiplies it with each
motion's factor). `dynamics_limits()` returns the effective values; the runtime's own profile should stay inside
them, or franky's velocity ramps lag behind the stream. (franky 2.0 uses the Panda's joint limits as its maximum
also for an FR3, e.g. 2.175 rad/s on joints 1-4 where the FR3 allows 2.62: the smaller value wins.)

Errors: franky raises a ControlException from the next `move()` after the robot aborted a motion. The driver reads
the error flags (`last_motion_errors` / `current_errors`, or the names in the exception text), raises the matching
drivers.franka.errors class, and - with `cfg.auto_recover`, when every flag is auto-recoverable and the
RecoveryBudget allows - runs `recover_from_errors()` first, so the raised error has `recovered=True` and the next
command starts a fresh motion from where the robot stopped. An unrecovered error is sticky: every later
`command()` raises it again until `recover()` succeeds.
"""

from __future__ import annotations

import gc
import logging
import math
import time

import numpy as np

import franky

from runtime.contracts.devices import ConnectionLost, DriverError, RobotDriver
from drivers.franka.errors import (
    FrankaError,
    RecoveryBudget,
    active_errors,
    errors_in_message,
    make_error,
)
from drivers.franka.gripper import FrankaHand, FrankaHandGripper
from drivers.franka.streaming import make_stream
from runtime.config import schema
from runtime.contracts import JointCommand, JointState
from runtime.thread_scheduling import scheduling_kept
from runtime.vendor_limits import ArmLimits

log = logging.getLogger(__name__)

#: joint-limit slack for commands (rad): targets the runtime computed inside its margins never get close to it
Q_TOLERANCE_RAD = 1e-6
DQ_TOLERANCE = 1.0 + 1e-6  # factor on dq_max


def _franky_exceptions() -> tuple[type[BaseException], ...]:
    names = ("Exception", "NetworkException", "ProtocolException", "IncompatibleVersionException",
             "RealtimeException", "CommandException", "InvalidOperationException")
    return tuple(getattr(franky, n) for n in names if hasattr(franky, n))


class FrankaDriver(RobotDriver):
    dof = 7

    def __init__(self, cfg: schema.FrankyDriver, limits: ArmLimits, *, stream: str = "joint_velocity",
                 command_period: float = 0.002, gripper_speed_m_s: float = 0.1,
                 stale_after_s: float | None = None, recovery_budget: RecoveryBudget | None = None) -> None:
        if limits.dof != 7:
            raise DriverError(f"FrankaDriver needs 7-joint limits, got {limits.name} with {limits.dof}")
        if not 0 < command_period <= 0.01:
            raise DriverError(f"command_period must be in (0, 0.01] s, got {command_period}")
        self.cfg = cfg
        self.limits = limits
        self.command_period = float(command_period)
        self.gripper_speed = float(gripper_speed_m_s)
        # state silence that counts as a lost link: a real FR3 streams at 1 kHz (0.1 s = 100 lost states); the
        # simulator (realtime: ignore) is a Python loop that can stall for a few hundred ms on a loaded host
        if stale_after_s is None:
            stale_after_s = 0.1 if cfg.realtime == "enforce" else 1.0
        self.stale_after_s = float(stale_after_s)
        # the most one gap between two read_state calls adds to the silence: a gap longer than a few control periods
        # means this process did not run (the OS or a VM host stopped it), not that the robot went quiet, and the
        # robot's own communication watchdog stops the arm when commands stop. Silence is therefore counted in the
        # time this process was reading: a dead link is still named after stale_after_s of reads.
        self._silence_gap_cap_s = max(4.0 * self.command_period, 0.02)
        self.recovery = recovery_budget or RecoveryBudget()
        self._stream = make_stream(stream, limits.dq_max, command_period)
        self.stream_mode = stream
        self.robot: franky.Robot | None = None
        self.hand: FrankaHand | None = None  # opened by connect() when cfg.gripper is franka_hand
        self._gripper = FrankaHandGripper(self._connected_hand) if cfg.gripper == "franka_hand" else None
        self._fault: FrankaError | None = None
        self._last_robot_ms: int | None = None
        self._last_read_t = 0.0
        self._silence_s = 0.0
        self.errors_seen: list[FrankaError] = []

    # --------------------------------------------------------------------------------------------- connect
    def connect(self) -> None:
        if self.robot is not None:
            return
        realtime = franky.RealtimeConfig.Enforce if self.cfg.realtime == "enforce" else franky.RealtimeConfig.Ignore
        try:
            # libfranka raises the connecting thread to SCHED_FIFO 99 (for RealtimeConfig.Ignore too), and every
            # thread or process started from it afterwards would inherit that: put it back right after the connect
            with scheduling_kept("connecting franky"):
                robot = franky.Robot(self.cfg.host, relative_dynamics_factor=franky.RelativeDynamicsFactor(
                    self.cfg.relative_dynamics_factor), realtime_config=realtime)
        except _franky_exceptions() as e:
            raise ConnectionLost(f"franky could not connect to the Franka at {self.cfg.host}: "
                                 f"{type(e).__name__}: {e}") from e
        self.robot = robot
        try:
            self._apply_limits()
            if robot.has_errors:
                names = active_errors(robot.state.current_errors)
                err = self._recover_or_raise(make_error(names, "robot reported errors at connect"))
                log.warning("%s", err)
            if self.cfg.gripper == "franka_hand":
                self.hand = FrankaHand(self.cfg.host, speed_m_s=self.gripper_speed)
            self._stale_reset()
        except BaseException:
            self.close()
            raise

    def _apply_limits(self) -> None:
        r = self.robot
        for limit, ours in ((r.joint_velocity_limit, self.limits.dq_max),
                            (r.joint_acceleration_limit, self.limits.ddq_max),
                            (r.joint_jerk_limit, self.limits.jerk_max)):
            limit.set(np.minimum(np.asarray(limit.max, dtype=float), np.asarray(ours, dtype=float)))

    def dynamics_limits(self) -> dict[str, np.ndarray]:
        """The limits franky's planner uses (its joint limits x the relative dynamics factor)."""
        self._need()
        f = self.robot.relative_dynamics_factor
        return {"dq": self.robot.joint_velocity_limit.get() * f.velocity,
                "ddq": self.robot.joint_acceleration_limit.get() * f.acceleration,
                "jerk": self.robot.joint_jerk_limit.get() * f.jerk}

    def set_relative_dynamics_factor(self, velocity: float, acceleration: float | None = None,
                                     jerk: float | None = None) -> None:
        """Change franky's global dynamics factors (each in (0, 1]); only while no motion runs."""
        self._need()
        values = [velocity, velocity if acceleration is None else acceleration, velocity if jerk is None else jerk]
        for name, v in zip(("velocity", "acceleration", "jerk"), values):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 < v <= 1.0):
                raise DriverError(f"relative dynamics factor {name} must be in (0, 1], got {v!r}")
        self.robot.relative_dynamics_factor = franky.RelativeDynamicsFactor(*values)

    def _need(self) -> None:
        if self.robot is None:
            raise ConnectionLost("Franka driver is not connected (call connect())")

    # ------------------------------------------------------------------------------------------------ state
    def _stale_reset(self) -> None:
        self._last_robot_ms = None
        self._last_read_t = time.monotonic()
        self._silence_s = 0.0


    def read_state(self) -> JointState:
        self._need()
        try:
            s = self.robot.state
        except _franky_exceptions() as e:
            raise ConnectionLost(f"Franka state read failed: {type(e).__name__}: {e}") from e
        now = time.monotonic()
        gap = min(now - self._last_read_t, self._silence_gap_cap_s)
        self._last_read_t = now
        ms = int(s.time.to_msec())
        if ms != self._last_robot_ms:
            self._last_robot_ms, self._silence_s = ms, 0.0
        else:
            self._silence_s += gap
            if self._silence_s > self.stale_after_s:
                raise ConnectionLost(f"Franka state has not advanced for {self._silence_s:.3f} s of reads "
                                     f"(robot time stuck at {ms} ms)")
        gripper = self.hand.state().opening if self.hand is not None else float("nan")
        return JointState(q=np.array(s.q, dtype=float), dq=np.array(s.dq, dtype=float), t=now, gripper=gripper)

    def tcp_pose(self) -> np.ndarray:
        """The robot's own O_T_EE (base -> end effector, 4x4): libfranka's forward kinematics with its F_T_EE."""
        self._need()
        return np.array(self.robot.state.O_T_EE.matrix, dtype=float)

    # --------------------------------------------------------------------------------------------- commands
    def _checked(self, cmd: JointCommand) -> tuple[np.ndarray, np.ndarray]:
        q = np.asarray(cmd.q, dtype=float)
        dq = np.asarray(cmd.dq, dtype=float)
        for name, v in (("q", q), ("dq", dq)):
            if v.shape != (7,):
                raise DriverError(f"command.{name} must have 7 values, got shape {v.shape}")
            bad = np.flatnonzero(~np.isfinite(v))
            if bad.size:
                raise DriverError(f"command.{name}[{bad[0]}] is not finite ({v[bad[0]]})")
        lim = self.limits
        out = np.flatnonzero((q < lim.q_min - Q_TOLERANCE_RAD) | (q > lim.q_max + Q_TOLERANCE_RAD))
        if out.size:
            i = out[0]
            raise DriverError(f"command.q[{i}] = {q[i]:.4f} rad is outside {lim.name} joint {i + 1}'s range "
                              f"[{lim.q_min[i]:.4f}, {lim.q_max[i]:.4f}]")
        fast = np.flatnonzero(np.abs(dq) > lim.dq_max * DQ_TOLERANCE)
        if fast.size:
            i = fast[0]
            raise DriverError(f"command.dq[{i}] = {dq[i]:.4f} rad/s exceeds {lim.name} joint {i + 1}'s "
                              f"velocity limit {lim.dq_max[i]:.4f}")
        return q, dq

    def command(self, cmd: JointCommand) -> None:
        self._need()
        q, dq = self._checked(cmd)
        if self._fault is not None:
            raise self._fault
        self._send(q, dq, retry=True)

    def _send(self, q: np.ndarray, dq: np.ndarray, retry: bool) -> None:
        # franky's exceptions are turned into ours *outside* the except blocks: a franky exception's traceback holds
        # the frame that called robot.move(robot=...), and chaining it (__context__) to an error the runtime keeps
        # would keep the franky.Robot, and with it the libfranka connection, alive after close()
        failure: tuple[str, str] | None = None
        try:
            self._stream.send(self.robot, q, dq)
        except franky.ControlException as e:
            failure = ("control", str(e))
        except getattr(franky, "NetworkException", ()) as e:
            failure = ("network", f"{type(e).__name__}: {e}")
        except _franky_exceptions() as e:
            failure = ("refused", f"{type(e).__name__}: {e}")
        except RuntimeError as e:  # franky's own argument checks (e.g. a waypoint beyond its velocity limit)
            failure = ("rejected", str(e))
        if failure is None:
            return
        self._stream.reset()
        kind, message = failure
        if kind == "network":
            raise ConnectionLost(f"Franka connection lost: {message}")
        if kind == "refused":
            raise DriverError(f"franky refused the command: {message}")
        if kind == "rejected":
            raise DriverError(f"franky rejected the target: {message}")
        names = self._error_names(message)
        if not names and retry:
            # the previous motion ended without an error flag (e.g. preempted by stop()): start a new one
            log.info("franky motion ended (%s); restarting the stream", message)
            self._send(q, dq, retry=False)
            return
        raise self._on_error(make_error(names or ("unknown",), message))

    def _error_names(self, message: str) -> tuple[str, ...]:
        names: list[str] = []
        try:
            s = self.robot.state
            for errs in (s.last_motion_errors, s.current_errors):
                names += [n for n in active_errors(errs) if n not in names]
        except _franky_exceptions():
            pass
        return tuple(names) or errors_in_message(message)

    def _on_error(self, err: FrankaError) -> FrankaError:
        self.errors_seen.append(err)
        try:
            return self._recover_or_raise(err)
        except FrankaError as final:
            return final

    def _recover_or_raise(self, err: FrankaError) -> FrankaError:
        """Recover automatically when allowed; return the (recovered) error, or raise it as the sticky fault."""
        if self.cfg.auto_recover and err.auto_recoverable and self.recovery.available():
            self.recovery.spend()
            try:
                self.robot.recover_from_errors()
                ok = self._errors_cleared()
            except _franky_exceptions() as e:
                log.warning("automatic error recovery failed: %s", e)
                ok = False
            if ok:
                self._stale_reset()
                return type(err)(err.errors, err.detail, recovered=True)
        why = ("auto_recover is off" if not self.cfg.auto_recover else
               "needs a person to check the robot" if not err.auto_recoverable else
               f"recovery budget spent ({self.recovery.used} in {self.recovery.window_s:g} s)"
               if not self.recovery.available() else "automatic recovery failed")
        self._fault = type(err)(err.errors, f"{err.detail}; not recovered: {why}")
        raise self._fault

    def _errors_cleared(self, timeout_s: float = 2.0) -> bool:
        """After an accepted recovery command, wait until the state stream shows no errors. franky's own return
        value of recover_from_errors() is not used: it is computed from the last cached state, which can predate the
        recovery, so it reads False on a robot that did recover (seen under load). A refusal raises instead.
        Generous: franky-sim on a loaded machine runs below real time, and this is an operator action, not a
        control-loop call."""
        deadline = time.monotonic() + timeout_s
        while self.robot.has_errors:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.002)
        return True

    def recover(self) -> bool:
        """Operator-triggered error recovery (after a person checked the robot); clears the sticky fault.
        False if the robot refuses (e.g. "manual error recovery required": fix the cause at the robot first)."""
        self._need()
        refused = None
        try:
            self.robot.recover_from_errors()
            ok = self._errors_cleared()
        except getattr(franky, "CommandException", ()) as e:
            refused, ok = str(e), False
        except _franky_exceptions() as e:
            raise DriverError(f"error recovery failed: {type(e).__name__}: {e}") from e
        if refused is not None:
            log.warning("error recovery refused: %s", refused)
        if ok:
            self._fault = None
            self._stream.reset()
            self._stale_reset()
        return ok

    @property
    def fault(self) -> FrankaError | None:
        return self._fault

    # ---------------------------------------------------------------------------------------------- gripper
    @property
    def gripper(self) -> FrankaHandGripper | None:
        """The Franka Hand (cfg.gripper: franka_hand), else None (none, or can: a device of its own)."""
        return self._gripper

    def _connected_hand(self) -> FrankaHand:
        self._need()
        if self.hand is None:
            raise DriverError(f"no gripper on this driver (gripper: {self.cfg.gripper})")
        return self.hand

    # -------------------------------------------------------------------------------------------- stop/close
    def stop(self, timeout_s: float = 2.0) -> None:
        """Brake with franky's stop motion (jerk-limited, within the robot's limits) and wait for it; if that
        fails, stop all motions (libfranka's stop)."""
        if self.robot is None:
            return
        self._stream.reset()
        try:
            if self.robot.is_in_control:
                self.robot.move(self._stream.stop_motion(1.0), asynchronous=True)
                self.robot.join_motion(timeout_s)
        except _franky_exceptions() + (franky.ControlException,) as e:
            log.warning("stop motion failed (%s); stopping all motions", e)
            try:
                self.robot.stop()
            except _franky_exceptions() + (franky.ControlException,) as e2:
                log.warning("robot.stop() failed: %s", e2)

    def close(self) -> None:
        if self.robot is not None:
            self.stop()
        if self.hand is not None:
            self.hand.close()
            self.hand = None
        self.robot = None
        # libfranka closes its connection when the franky.Robot is destroyed; collect reference cycles that may
        # still hold it (e.g. a caller keeping a franky exception), so the controller accepts the next connection
        gc.collect()
