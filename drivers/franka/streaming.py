"""Three ways to stream joint targets (q, dq) at 100-1000 Hz into franky, and how each one stops.

franky runs libfranka's 1 kHz loop in its own thread; Python only hands it motions. A *motion* is either re-issued
every tick (franky preempts the running motion with the new one "seamlessly": same control signal type, no new
libfranka Move command) or started once and fed a new reference.

- `ReissuedJointMotion` ("joint_motion"): every tick `robot.move(JointMotion(JointState(q, dq),
  return_when_finished=False), asynchronous=True)`. franky's Ruckig replans from the current commanded state to
  reach (q, dq) time-optimally within the robot's dynamics limits x relative_dynamics_factor, then holds it. The
  commanded signal is jerk-limited whatever the stream does (late ticks, jumps), which is what the robot's
  joint_motion_generator_*_discontinuity checks want. Cost: one motion object + a planner call per tick.
- `VelocityServo` ("joint_velocity"): every tick a `JointVelocityMotion(dq + k (q - q_measured))` held for a few
  ticks: a P position loop with velocity feed-forward closed on the measured joints, franky's Ruckig ramping the
  commanded velocity within the acceleration / jerk limits. If ticks stop, the velocity is held for `hold_ms`,
  then franky brings the arm to rest.
- `ImpedanceTracking` ("impedance"): one `JointImpedanceTrackingMotion` (franky's client-side joint impedance
  torque controller) whose reference is set each tick with `set_reference(JointReference(q, dq))`. Cheapest per
  tick, but torque control: tracking depends on the gains and the robot's model, and nothing smooths a jumping
  reference except the controller's `max_delta_tau` rate limit.

drivers/bench/franka.py measures all three against franky-sim (per-call cost, command -> state latency, tracking
error). Measured (500 Hz, 0.15 rad / 0.5 Hz sine on joints 1 and 4, rdf 0.5, robot-clock trajectory; loaded 2-core
host, franky-sim at 0.45-0.5x real time): tracking error of q_d, median / p99 - joint_motion 0.11 / 0.25 rad (each
re-issued JointMotion restarts its profile: the longer the tick, the larger the lag, 0.31 rad at 100 Hz),
joint_velocity 0.0034 / 0.0035 rad, impedance 0.019 / 0.042 rad; command -> q_d reacts to a step: joint_motion
~500 ms, joint_velocity ~38 ms, impedance ~10 ms (robot time). So the driver streams "joint_velocity" by default:
it tracks best, keeps libfranka's jerk-limited velocity generator between ticks, and its short hold is a dead-man
switch (the arm decelerates to rest `hold` after the last tick). "impedance" reacts fastest and is the choice
where contact compliance matters.
"""

from __future__ import annotations

import numpy as np

import franky

STREAM_MODES = ("joint_motion", "joint_velocity", "impedance")


class JointTargetStream:
    """Sends one (q, dq) target per tick into a franky.Robot."""

    name = ""
    #: franky's control signal type of this stream (a running motion can only be preempted by the same type)
    signal = franky.ControlSignalType.JointPositions

    def send(self, robot: franky.Robot, q: np.ndarray, dq: np.ndarray) -> None:
        raise NotImplementedError

    def reset(self) -> None:
        """Forget the running motion (after an error or a stop): the next send starts a new one."""

    def stop_motion(self, relative_dynamics_factor: float):
        """franky's stop motion for this stream's control signal type."""
        return franky.JointStopMotion(relative_dynamics_factor)


class ReissuedJointMotion(JointTargetStream):
    name = "joint_motion"

    def send(self, robot: franky.Robot, q: np.ndarray, dq: np.ndarray) -> None:
        target = franky.JointState(q, dq)
        robot.move(franky.JointMotion(target, return_when_finished=False), asynchronous=True)


class VelocityServo(JointTargetStream):
    """dq_cmd = dq + gain (q - q_measured), clipped to dq_max; held for `hold_ms` if the stream pauses."""

    name = "joint_velocity"
    signal = franky.ControlSignalType.JointVelocities

    def __init__(self, dq_max: np.ndarray, gain: float = 5.0, hold_ms: int = 20) -> None:
        self.dq_max = 0.95 * np.asarray(dq_max, dtype=float)
        self.gain = float(gain)
        self.hold = franky.Duration(int(hold_ms))

    def send(self, robot: franky.Robot, q: np.ndarray, dq: np.ndarray) -> None:
        q_meas = np.asarray(robot.current_joint_positions, dtype=float)
        cap = np.minimum(self.dq_max, 0.95 * np.asarray(robot.joint_velocity_limit.get(), dtype=float))
        v = np.clip(dq + self.gain * (q - q_meas), -cap, cap)
        robot.move(franky.JointVelocityMotion(v, duration=self.hold), asynchronous=True)

    def stop_motion(self, relative_dynamics_factor: float):
        return franky.JointVelocityStopMotion(relative_dynamics_factor)


class ImpedanceTracking(JointTargetStream):
    name = "impedance"
    signal = franky.ControlSignalType.Torques

    def __init__(self, stiffness=None, damping=None) -> None:
        self._stiffness = None if stiffness is None else np.asarray(stiffness, dtype=float)
        self._damping = None if damping is None else np.asarray(damping, dtype=float)
        self._motion = None

    def send(self, robot: franky.Robot, q: np.ndarray, dq: np.ndarray) -> None:
        reference = franky.JointReference(q=q, dq=dq)
        if self._motion is None or not robot.is_in_control:
            self._motion = franky.JointImpedanceTrackingMotion(stiffness=self._stiffness, damping=self._damping)
            self._motion.set_reference(reference)
            robot.move(self._motion, asynchronous=True)
        else:
            self._motion.set_reference(reference)

    def reset(self) -> None:
        self._motion = None

    def stop_motion(self, relative_dynamics_factor: float):
        return franky.TorqueStopMotion()


def make_stream(mode: str, dq_max: np.ndarray, command_period: float = 0.002) -> JointTargetStream:
    if mode == "joint_motion":
        return ReissuedJointMotion()
    if mode == "joint_velocity":
        # hold each velocity for a few ticks (a late tick must not stop the arm), at least 20 ms
        return VelocityServo(dq_max, hold_ms=max(20, int(round(4 * command_period * 1000))))
    if mode == "impedance":
        return ImpedanceTracking()
    raise ValueError(f"unknown stream mode {mode!r}; known: {', '.join(STREAM_MODES)}")
