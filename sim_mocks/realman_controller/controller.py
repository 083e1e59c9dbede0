"""The mock Realman controller's logic: commands in, replies out, joint set-points for the MuJoCo arm.

No sockets here (server.py owns them). `handle(msg, client, now)` returns the replies to send to that client;
`tick(now, dt)` advances the set-point generators and the gripper and returns (client, message) notifications
(``current_trajectory_state``) to deliver. Units, replies and non-replies follow the vendor's JSON protocol:

- ``movej_canfd``: no reply. A frame is ignored, and the joints it would have jumped flagged with the position-step
  warning (joint code 0x4000, shown for `STEP_WARNING_S`), when a joint moves more than 10 deg from the last accepted
  frame or faster than 180 deg/s (+10 %) over the estimated send period (median of recent arrival intervals). A target
  outside the joint range sets system error 0x1002 and is ignored; 0x1002 clears with the next accepted motion
  command or ``clear_system_err``. High-follow frames are tracked over one period, then the arm holds.
- ``movej``: ``receive_state`` reply, then ``current_trajectory_state`` (device 0) when the planned move ends;
  ``movel`` the same, along a straight TCP line (cartesian.py).
- the identity, frame and limit queries the vendor's SDK sends on connect (vendor_queries.py; see
  docs/realman_mock_fidelity.md for what the SDK gets from each call).
- stops / pause / continue / delete trajectory, ``clear_system_err``, ``set_realtime_push`` / ``get_realtime_push``,
  ``get_current_arm_state`` (the 3rd-generation firmware's ``err`` list, what the vendor's SDK reads; with
  state_format="arm_err" the older ``arm_err``/``sys_err`` ints),
  ``get_joint_degree``, the gripper commands (answered as ``{"command": "set_gripper", "state": ...}``) and
  ``get_gripper_state``.
- A stopping system error (collision, e-fence, ... see errors.STOPPING_ERRORS) halts the arm; motion commands are
  refused (movej: receive_state false; movej_canfd: ignored) until ``clear_system_err``.
- Unknown commands and bad parameters get the command's usual reply with success false and an ``error`` text.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque

import numpy as np

from drivers.realman import wire
from drivers.realman.errors import JOINT_STEP_WARNING, STOPPING_ERRORS
from runtime.vendor_limits import RM75B
from sim_mocks.realman_controller.cartesian import LinearMove, Unreachable, pose_matrix
from sim_mocks.realman_controller.gripper import InspireGripperSim
from sim_mocks.realman_controller.motion import FollowSegment, Hold, HermiteStop, QuinticMove
from sim_mocks.realman_controller.vendor_queries import VendorQueries

MAX_STEP_RAD = math.radians(10.0)
MAX_SPEED_RAD_S = math.radians(180.0)
STEP_WARNING_S = 1.0
#: the speed rule is judged over the estimated period, which jitters; frames at exactly 180 deg/s over the nominal
#: period must pass (the mock's choice: the vendor does not publish a tolerance)
SPEED_TOLERANCE = 1.1
PUSH_UNIT_S = 0.005
DOF = 7

#: the success field of each command's reply
OK_FIELD = {
    "movej": "receive_state", "movel": "receive_state", "set_arm_stop": "arm_stop", "set_arm_slow_stop": "arm_slow_stop",
    "set_arm_pause": "arm_pause", "set_arm_continue": "arm_continue",
    "set_delete_current_trajectory": "delete_current_trajectory", "clear_system_err": "clear_state",
    "set_realtime_push": "state", "mock_fault": "set_state",
}
#: set-point generators the controller planned itself (movej, movel): they report completion, pause and resume
PLANNED = (QuinticMove, LinearMove)
GRIPPER_COMMANDS = ("set_gripper_position", "set_gripper_pick", "set_gripper_pick_on", "set_gripper_release")


class BadParams(ValueError):
    pass


def _ints(msg: dict, key: str, n: int) -> list[int]:
    v = msg.get(key)
    if not isinstance(v, list) or len(v) != n or not all(isinstance(x, int) and not isinstance(x, bool) for x in v):
        raise BadParams(f"{key!r} must be a list of {n} integers")
    return v


def _int(msg: dict, key: str, lo: int, hi: int, default: int | None = None) -> int:
    v = msg.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise BadParams(f"{key!r} must be an integer in [{lo}, {hi}], got {v!r}")
    return v


def rpy_from_matrix(r: np.ndarray) -> tuple[float, float, float]:
    """roll, pitch, yaw with R = Rz(yaw) Ry(pitch) Rx(roll)."""
    pitch = -math.asin(max(-1.0, min(1.0, r[2, 0])))
    return math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])


class ControllerModel(VendorQueries):
    def __init__(self, world, state_format: str = "err_list", push_ip: str = "127.0.0.1", push_port: int = 8089,
                 tool_gripper: bool = True, attached: list | None = None) -> None:
        """`tool_gripper`: the Inspire gripper on the controller's tool port; False = none there (the gripper is a
        separate device, e.g. the PiPER CAN gripper): gripper commands are refused. `attached`: devices with
        `update(dt)` stepped with the physics (sim_mocks/piper_gripper_sim.py)."""
        if state_format not in ("arm_err", "err_list"):
            raise ValueError(f"state_format must be 'arm_err' or 'err_list', got {state_format!r}")
        self.world = world
        self.state_format = state_format
        self.lock = threading.RLock()
        arm = world.arm
        self._ff = (np.asarray(arm.kv, float) + float(arm.damping)) / np.asarray(arm.kp, float)
        self.q_min, self.q_max = np.asarray(RM75B.q_min), np.asarray(RM75B.q_max)
        self.dq_max = np.asarray(RM75B.dq_max)
        self.ddq_max = np.asarray(RM75B.ddq_max)
        self._kin = None  # ArmKinematics for movel, built on first use (one thread at a time: _kin_lock)
        self._kin_lock = threading.Lock()
        q = world.joint_positions()
        self.gen = Hold(q)
        self.last_frame_q = q.copy()
        self.sys_err = 0
        self.joint_err = np.zeros(DOF, dtype=int)
        self._warn_until = np.zeros(DOF)
        self.status = "idle"
        self._arrivals: deque[float] = deque(maxlen=51)
        self._last_frame_t = -1.0
        self._move_owner: object | None = None
        self.gripper = InspireGripperSim(world) if tool_gripper else None
        self.attached = list(attached or [])
        self.push = {"enable": True, "cycle": 1, "port": int(push_port), "ip": push_ip, "force_coordinate": 0,
                     "custom": {"joint_speed": True, "lift_state": False, "expand_state": False,
                                "arm_current_status": True}}
        self.frames_accepted = 0
        self.frames_ignored = 0

    # ------------------------------------------------------------------------------------------------ timing
    def period_estimate(self) -> float:
        """The client's send period: median of recent arrival intervals, ignoring those under 1 ms (frames that
        queued up in the socket during a stall of either side arrive back to back) and gaps over 50 ms."""
        d = np.diff(np.asarray(self._arrivals))
        d = d[(d >= 0.001) & (d <= 0.05)]
        if len(d) < 3:
            return 0.01
        return float(np.clip(np.median(d), 0.002, 0.05))

    # ------------------------------------------------------------------------------------------------ physics
    def tick(self, now: float, dt: float) -> list[tuple[object, dict]]:
        """Set the servo targets for `now` and advance the gripper; the caller steps the physics."""
        out: list[tuple[object, dict]] = []
        with self.lock:
            q_sp, dq_sp = self.gen.at(now)
            # velocity feed-forward like a servo's, saturated at the joint speed limits
            dq_ff = np.clip(dq_sp, -self.dq_max, self.dq_max)
            self.world.set_joint_targets(np.clip(q_sp + self._ff * dq_ff, self.q_min, self.q_max))
            if isinstance(self.gen, PLANNED) and self.gen.done(now) and self._move_owner is not None:
                out.append((self._move_owner, {"state": "current_trajectory_state", "trajectory_state": True,
                                               "device": 0, "trajectory_connect": 0}))
                self._move_owner = None
                self.gen = Hold(self.gen.q1)
                self.status = "idle"
            if self.status == "move_through_joint" and now - self._last_frame_t > 5 * self.period_estimate():
                self.status = "idle"
            owner = self.gripper.update(dt) if self.gripper is not None else None
            for device in self.attached:
                device.update(dt)
            if owner is not None:
                out.append((owner, {"state": "current_trajectory_state", "trajectory_state": True, "device": 1,
                                    "trajectory_connect": 0}))
            expired = (self.joint_err & JOINT_STEP_WARNING).astype(bool) & (now > self._warn_until)
            self.joint_err[expired] &= ~JOINT_STEP_WARNING
        return out

    def _setpoint(self, now: float) -> tuple[np.ndarray, np.ndarray]:
        return self.gen.at(now)

    def _halt(self, now: float) -> None:
        self.gen = Hold(self.world.joint_positions())
        self._move_owner = None

    def raise_error(self, code: int, now: float) -> None:
        with self.lock:
            self.sys_err = code
            if code in STOPPING_ERRORS:
                self._halt(now)
                self.status = "stop"

    # ------------------------------------------------------------------------------------------------ replies
    def push_datagram(self) -> dict:
        with self.lock:
            w = self.world
            q, dq = w.joint_positions(), w.joint_velocities()
            tcp = w.tcp_pose()
            cur = w.joint_torques()
            js = {
                "joint_current": [int(round(c * 1e5)) for c in cur],  # an N m -> mA stand-in (0.001 mA units)
                "joint_en_flag": [1] * DOF,
                "joint_err_code": [int(c) for c in self.joint_err],
                "joint_position": wire.joints_to_wire(q),
                "joint_temperature": [38000] * DOF,
                "joint_voltage": [48000] * DOF,
            }
            if self.push["custom"].get("joint_speed", False):
                js["joint_speed"] = [wire.rad_s_to_centi_rpm(v) for v in dq]
            roll, pitch, yaw = rpy_from_matrix(tcp[:3, :3])
            msg = {"state": "realtime_arm_joint_state", "arm_err": self.sys_err, "sys_err": self.sys_err,
                   "joint_status": js,
                   "waypoint": {"position": [wire.m_to_micro(v) for v in tcp[:3, 3]],
                                "euler": [wire.rad_to_millirad(v) for v in (roll, pitch, yaw)],
                                "quat": [0, 0, 0, 1000000]}}
            if self.push["custom"].get("arm_current_status", False):
                msg["arm_current_status"] = self.status
            return msg

    def arm_state(self) -> dict:
        w = self.world
        q = w.joint_positions()
        tcp = w.tcp_pose()
        rpy = rpy_from_matrix(tcp[:3, :3])
        block = {"joint": wire.joints_to_wire(q), "pose": wire.pose_to_wire(tcp[:3, 3], rpy)}
        if self.state_format == "err_list":
            block["err"] = [self.sys_err] if self.sys_err else [0]
        else:
            block["arm_err"] = self.sys_err
            block["sys_err"] = self.sys_err
        return {"state": "current_arm_state", "arm_state": block}

    @staticmethod
    def failure(command: str, error: str) -> dict:
        if command in GRIPPER_COMMANDS:
            return {"command": "set_gripper", "state": False, "error": error}
        return {"command": command, OK_FIELD.get(command, "receive_state"): False, "error": error}

    # ------------------------------------------------------------------------------------------------ commands
    def handle(self, msg: dict, client: object, now: float) -> list[dict]:
        name = msg.get("command")
        if not isinstance(name, str):
            return [{"state": "command_error", "error": "message has no 'command' string"}]
        handler = getattr(self, f"_cmd_{name}", None)
        if handler is None and name != "movel":
            return [self.failure(name, f"unknown command {name!r}")]
        if self.gripper is None and (name in GRIPPER_COMMANDS or name == "get_gripper_state"):
            return [self.failure(name, f"{name}: no gripper on the tool port")]
        try:
            if name == "movel":
                return self._movel(msg, client, now)
            with self.lock:
                return handler(msg, client, now)
        except BadParams as e:
            return [self.failure(name, f"{name}: {e}")]

    def _motion_blocked(self) -> bool:
        return self.sys_err in STOPPING_ERRORS

    def _cmd_movej_canfd(self, msg: dict, client, now: float) -> list[dict]:
        try:
            target = np.array(wire.joints_from_wire(_ints(msg, "joint", DOF)))
        except BadParams:
            self.frames_ignored += 1
            return []  # pass-through frames are never answered, even when broken
        follow = bool(msg.get("follow", True))
        self._arrivals.append(now)
        if self._motion_blocked():
            self.frames_ignored += 1
            return []
        if np.any(target < self.q_min) or np.any(target > self.q_max):
            self.sys_err = 0x1002
            self.frames_ignored += 1
            return []
        first = self.status != "move_through_joint"
        ref = self._setpoint(now)[0] if first else self.last_frame_q
        step = np.abs(target - ref)
        period = self.period_estimate()
        bad = (step > MAX_STEP_RAD) | (step / period > MAX_SPEED_RAD_S * SPEED_TOLERANCE)
        if bad.any():
            self.joint_err[bad] |= JOINT_STEP_WARNING
            self._warn_until[bad] = now + STEP_WARNING_S
            self.frames_ignored += 1
            return []
        if self.sys_err == 0x1002:
            self.sys_err = 0
        q_now = self._setpoint(now)[0]
        self.gen = FollowSegment(q_now, target, now, period, follow)
        self._move_owner = None
        self.last_frame_q = target
        self._last_frame_t = now
        self.status = "move_through_joint"
        self.frames_accepted += 1
        return []

    def _cmd_movej(self, msg: dict, client, now: float) -> list[dict]:
        target = np.array(wire.joints_from_wire(_ints(msg, "joint", DOF)))
        v = _int(msg, "v", 0, 100)
        _int(msg, "r", 0, 100, 0)
        if self._motion_blocked():
            return [self.failure("movej", f"system error 0x{self.sys_err:04X} latched; clear_system_err first")]
        if np.any(target < self.q_min) or np.any(target > self.q_max):
            self.sys_err = 0x1002
            return [{"command": "movej", "receive_state": False}]
        if self.sys_err == 0x1002:
            self.sys_err = 0
        q0 = self._setpoint(now)[0]
        self.gen = QuinticMove(q0, target, now, v, self.dq_max)
        self._move_owner = client
        self.status = "move_J"
        return [{"command": "movej", "receive_state": True}]

    def _movel(self, msg: dict, client, now: float) -> list[dict]:
        """movel: planned by IK (tens of ms), outside the model lock so the physics thread keeps stepping."""
        pose = _ints(msg, "pose", 6)
        v = _int(msg, "v", 0, 100)
        _int(msg, "r", 0, 100, 0)
        with self.lock:
            if self._motion_blocked():
                return [self.failure("movel", f"system error 0x{self.sys_err:04X} latched; clear_system_err first")]
            q0 = self._setpoint(now)[0]
        position, rpy = wire.pose_from_wire(pose)
        with self._kin_lock:
            if self._kin is None:
                from runtime.kinematics import ArmKinematics  # pinocchio: only for Cartesian moves

                self._kin = ArmKinematics.from_model(self.world.spec.arm_model)
            try:
                move = LinearMove(self._kin, q0, pose_matrix(position, rpy), now, v, self.dq_max, self.q_min,
                                  self.q_max)
            except Unreachable as e:
                with self.lock:
                    self.sys_err = 0x1002
                return [{"command": "movel", "receive_state": False, "error": f"movel: {e}"}]
        with self.lock:
            move.t0 = time.monotonic()  # the move starts now, when it is installed
            if self.sys_err == 0x1002:
                self.sys_err = 0
            self.gen = move
            self._move_owner = client
            self.status = "move_L"
        return [{"command": "movel", "receive_state": True}]

    def _cmd_get_current_arm_state(self, msg, client, now) -> list[dict]:
        return [self.arm_state()]

    def _cmd_get_joint_degree(self, msg, client, now) -> list[dict]:
        return [{"state": "joint_degree", "joint": wire.joints_to_wire(self.world.joint_positions())}]

    def _cmd_set_arm_stop(self, msg, client, now) -> list[dict]:
        self._halt(now)
        self.status = "stop"
        return [{"command": "set_arm_stop", "arm_stop": True}]

    def _cmd_set_arm_slow_stop(self, msg, client, now) -> list[dict]:
        q, dq = self._setpoint(now)
        self.gen = HermiteStop(q, dq, now)
        self._move_owner = None
        self.status = "slow_stop"
        return [{"command": "set_arm_slow_stop", "arm_slow_stop": True}]

    def _cmd_set_arm_pause(self, msg, client, now) -> list[dict]:
        if isinstance(self.gen, PLANNED):
            self.gen.pause(now)
            self.status = "pause"
        else:
            self._halt(now)
        return [{"command": "set_arm_pause", "arm_pause": True}]

    def _cmd_set_arm_continue(self, msg, client, now) -> list[dict]:
        ok = isinstance(self.gen, PLANNED) and self.gen.paused_at is not None
        if ok:
            self.gen.resume(now)
            self.status = "move_J"
        return [{"command": "set_arm_continue", "arm_continue": ok}]

    def _cmd_set_delete_current_trajectory(self, msg, client, now) -> list[dict]:
        ok = isinstance(self.gen, PLANNED) and self.gen.paused_at is not None  # vendor: only after a pause
        if ok:
            self.gen = Hold(self._setpoint(now)[0])
            self._move_owner = None
            self.status = "idle"
        return [{"command": "set_delete_current_trajectory", "delete_current_trajectory": ok}]

    def _cmd_clear_system_err(self, msg, client, now) -> list[dict]:
        self.sys_err = 0
        self.joint_err[:] = 0
        if self.status == "stop":
            self.status = "idle"
        return [{"command": "clear_system_err", "clear_state": True}]

    def _cmd_set_realtime_push(self, msg, client, now) -> list[dict]:
        new = dict(self.push)
        if "cycle" in msg:
            new["cycle"] = _int(msg, "cycle", 1, 200)
        if "port" in msg:
            new["port"] = _int(msg, "port", 1, 65535)
        if "ip" in msg:
            if not isinstance(msg["ip"], str):
                raise BadParams("'ip' must be a string")
            new["ip"] = msg["ip"]
        if "enable" in msg:
            new["enable"] = bool(msg["enable"])
        if "force_coordinate" in msg:
            new["force_coordinate"] = _int(msg, "force_coordinate", 0, 2)
        if isinstance(msg.get("custom"), dict):
            new["custom"] = {**self.push["custom"], **{k: bool(v) for k, v in msg["custom"].items()}}
        self.push = new
        return [{"command": "set_realtime_push", "state": True}]

    def _cmd_get_realtime_push(self, msg, client, now) -> list[dict]:
        return [{"command": "get_realtime_push", **self.push}]

    # ------------------------------------------------------------------------------------------------ gripper
    def _cmd_set_gripper_position(self, msg, client, now) -> list[dict]:
        pos = _int(msg, "position", 1, 1000)
        self.gripper.position_goal(pos, bool(msg.get("block", False)), client)
        return [{"command": "set_gripper", "state": True}]

    def _pick(self, msg, client) -> list[dict]:
        speed = _int(msg, "speed", 1, 1000)
        force = _int(msg, "force", 50, 1000)
        self.gripper.command(0.0, speed, force, True, bool(msg.get("block", False)), client)
        return [{"command": "set_gripper", "state": True}]

    def _cmd_set_gripper_pick(self, msg, client, now) -> list[dict]:
        return self._pick(msg, client)

    def _cmd_set_gripper_pick_on(self, msg, client, now) -> list[dict]:
        return self._pick(msg, client)

    def _cmd_set_gripper_release(self, msg, client, now) -> list[dict]:
        speed = _int(msg, "speed", 1, 1000)
        self.gripper.command(1.0, speed, 200, False, bool(msg.get("block", False)), client)
        return [{"command": "set_gripper", "state": True}]

    def _cmd_get_gripper_state(self, msg, client, now) -> list[dict]:
        return [self.gripper.report()]
