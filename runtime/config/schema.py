"""Pydantic schema of a robot YAML.

Every model forbids unknown keys, so a typo is an error naming the key rather than a silently ignored setting.
Limits are scale factors and margins on the vendor's published limits (runtime/vendor_limits.py): a YAML can only
tighten them. Anything that would loosen one is rejected with the field path.
No number may be infinite or NaN (`.inf` / `.nan` in YAML): where a limit, a plane or a timeout is meant, either
one would turn the protection off. Ranges must be ordered, and each watchdog must fire before the one it escalates
to (RobotConfig._protections_stay_on lists the cross-field rules).
"""

from __future__ import annotations

from typing import Annotated, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from runtime.endpoint_access import check_exposure, is_mutual_tls
from runtime.limits import RobotLimits
from runtime.vendor_limits import ARMS, arm_limits

Vec3 = tuple[float, float, float]


class Strict(BaseModel):
    #: allow_inf_nan=False: every float of every section must be a finite number
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


# --------------------------------------------------------------------------------------------------- robot model
class RobotModel(Strict):
    #: the arm; its URDF (kinematics) and MJCF are the ones shipped for it in runtime/robots/models/
    model: Literal["rm75b", "panda", "fr3"]
    tcp_frame: str = "tcp"
    home_q: list[float] | None = None  # rad; None = the model's default home

    @field_validator("home_q")
    @classmethod
    def _home_len(cls, v: list[float] | None) -> list[float] | None:
        if v is not None and len(v) != 7:
            raise ValueError(f"home_q needs 7 joint angles (rad), got {len(v)}")
        return v


# --------------------------------------------------------------------------------------------------- drivers
class RealmanDriver(Strict):
    type: Literal["realman"]
    host: str = "192.168.1.18"
    port: int = Field(8080, ge=1, le=65535)
    #: local UDP port for the controller's real-time state push (set_realtime_push)
    udp_port: int = Field(8089, ge=1, le=65535)
    #: the IP the controller pushes UDP state to (this machine's address as seen by the controller)
    udp_ip: str = "192.168.1.100"
    #: UDP source port of the controller's push; 0 = the port of its first push after connecting (then fixed).
    #: Pushes from another address than `host` or another port are a fault, never the state.
    push_source_port: int = Field(0, ge=0, le=65535)
    #: movej_canfd send period; high-follow mode needs <= 0.010 s
    command_period_s: float = Field(0.01, gt=0.0, le=0.010)
    follow: bool = True
    connect_timeout_s: float = Field(2.0, gt=0)
    reply_timeout_s: float = Field(0.5, gt=0)
    #: controller: the Inspire EG2-4C2 on the tool port; can: the can_gripper: section's PiPER gripper; or none
    gripper: Literal["controller", "none", "can"] = "controller"


class FrankyDriver(Strict):
    type: Literal["franky"]
    host: str = "172.16.0.2"
    #: franky's multiplicative dynamics factor (velocity / acceleration / jerk) applied to its own motions
    relative_dynamics_factor: float = Field(0.2, gt=0.0, le=1.0)
    realtime: Literal["enforce", "ignore"] = "enforce"
    auto_recover: bool = True
    gripper: Literal["franka_hand", "none", "can"] = "franka_hand"


class MujocoDriver(Strict):
    """In-process MuJoCo arm, for unit tests only (the shipped sim profiles go through the vendors' protocols)."""

    type: Literal["mujoco"]
    scene: str = ""
    command_period_s: float = Field(0.002, gt=0.0)


DriverConfig = Annotated[Union[RealmanDriver, FrankyDriver, MujocoDriver], Field(discriminator="type")]


class CanGripper(Strict):
    """A gripper on a CAN bus (AgileX PiPER gripper protocol, drivers/can_gripper/); used when driver.gripper is can."""

    #: python-can interface: socketcan on a lab PC; udp_multicast in simulation (sim_mocks/piper_gripper_sim.py)
    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 1_000_000
    #: udp_multicast only: the group's UDP port (sim profiles: picked free at launch); null = python-can's default
    port: int | None = Field(None, ge=1, le=65535)
    max_stroke_m: float = Field(0.07, gt=0)
    timeout_s: float = Field(0.1, gt=0)


# --------------------------------------------------------------------------------------------------- cameras
class Intrinsics(Strict):
    fx: float = Field(gt=0)
    fy: float = Field(gt=0)
    cx: float
    cy: float
    distortion: list[float] = []


class CameraConfig(Strict):
    name: str = "main"
    type: Literal["mujoco", "network", "realsense", "kinect", "uvc"]
    serial: str = ""
    width: int = Field(640, gt=0)
    height: int = Field(480, gt=0)
    fps: float = Field(30.0, gt=0)
    intrinsics: Intrinsics | None = None
    #: mujoco: the scene camera name; network: the zenoh key the frames are published on; uvc: device index/path
    source: str = ""
    #: [left, top, side]: the square of the width x height frame, in its pixels, that the policy sees (and a
    #: recording keeps); none: the whole frame (drivers/cameras/crop.py)
    crop: tuple[int, int, int] | None = None

    @model_validator(mode="after")
    def _principal_point_in_image(self) -> "CameraConfig":
        i = self.intrinsics
        if i is not None and not (0.0 < i.cx < self.width and 0.0 < i.cy < self.height):
            raise ValueError(f"intrinsics: principal point ({i.cx}, {i.cy}) must lie inside the "
                             f"{self.width}x{self.height} image (cx, cy are pixels)")
        return self

    @model_validator(mode="after")
    def _crop_inside_frame(self) -> "CameraConfig":
        if self.crop is not None:
            left, top, side = self.crop
            if left < 0 or top < 0 or side < 16 or left + side > self.width or top + side > self.height:
                raise ValueError(f"crop: [left, top, side] = {list(self.crop)} must be a square of at least 16 "
                                 f"pixels inside the {self.width}x{self.height} frame")
        return self


# --------------------------------------------------------------------------------------------------- calibration
class CalibrationBoard(Strict):
    """The printed ChArUco board used by cogact-calibrate (calibration/board.py); sizes as measured on the print."""

    cols: int = Field(7, ge=3, le=30)  # squares along the board's x
    rows: int = Field(5, ge=3, le=30)  # squares along the board's y
    square_m: float = Field(0.035, gt=0.0, le=0.5)
    marker_m: float = Field(0.026, gt=0.0, le=0.5)
    dictionary: str = "DICT_5X5_100"

    @model_validator(mode="after")
    def _marker_inside_square(self) -> "CalibrationBoard":
        if not self.marker_m < self.square_m:
            raise ValueError(f"marker_m ({self.marker_m}) must be smaller than square_m ({self.square_m})")
        return self


class CalibrationRef(Strict):
    #: hand-eye calibration YAML written by cogact-calibrate; relative paths are relative to the robot YAML
    file: str = ""
    #: warn when the calibration is older than this
    max_age_hours: float = Field(24.0, gt=0)
    #: eye_to_hand: camera fixed, board on the gripper (both CogACT setups); eye_in_hand: camera on the wrist
    mode: Literal["eye_to_hand", "eye_in_hand"] = "eye_to_hand"
    board: CalibrationBoard = CalibrationBoard()
    #: number of poses the unattended wizard visits
    poses: int = Field(15, ge=3, le=100)
    #: settle time at each pose before the frame is taken
    settle_s: float = Field(0.5, ge=0.0, le=10.0)


# --------------------------------------------------------------------------------------------------- rates
class RealtimeConfig(Strict):
    """How the control-loop thread is scheduled (runtime/motion/realtime_setup.py explains each setting)."""

    #: SCHED_FIFO priority of the control loop (1..99); null: the normal scheduler. Needs CAP_SYS_NICE / rtprio.
    priority: int | None = Field(None, ge=1, le=99)
    #: pin the control loop to these CPU cores; null: wherever the kernel puts it
    cpus: list[int] | None = None
    #: mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT): no page faults on memory the loop has touched
    lock_memory: bool = False
    #: move start-up objects into the permanent GC generation (no 9 ms full collections in the loop)
    freeze_gc: bool = True
    #: GIL hand-over wait for other Python threads (CPython's default is 5 ms, a full 500 Hz period)
    switch_interval_s: float | None = Field(0.0005, gt=0.0, le=0.005)

    @field_validator("cpus")
    @classmethod
    def _cpus_exist(cls, v: list[int] | None) -> list[int] | None:
        if v is not None:
            if not v:
                raise ValueError("an empty list pins to no core; use null for no pinning")
            bad = [c for c in v if c < 0]
            if bad:
                raise ValueError(f"CPU numbers are >= 0, got {bad}")
        return v


class Rates(Strict):
    control_hz: float = Field(500.0, ge=100.0, le=1000.0)
    #: one policy step = one action = this many seconds of motion (0.2 s at 5 Hz in the paper's real-robot data)
    policy_period_s: float = Field(0.2, gt=0.0, le=2.0)
    realtime: RealtimeConfig = RealtimeConfig()


class MotionTuning(Strict):
    """How the motion core spends its tick (runtime/motion/controller.py); cogact-bench control measures each."""

    #: run the QP IK every n control ticks (the filter, ruckig and the guard run every tick)
    ik_every: int = Field(1, ge=1, le=20)
    #: safety-filter QP backend: osqp (default) or daqp (dense active-set; measured faster for this small QP)
    filter_solver: Literal["osqp", "daqp"] = "osqp"
    #: placo self-collision avoidance on the URDF's collision geometry (about 4x the IK cost)
    self_collision: bool = False
    #: measured joints further than this from the command -> brake (a stalled or saturated servo)
    following_error_rad: float = Field(0.3, gt=0.0, le=1.0)


# --------------------------------------------------------------------------------------------------- policy
class EnsembleConfig(Strict):
    kind: Literal["adaptive", "temporal", "chunking", "none"] = "adaptive"
    #: history length K; None = derived from the training statistics (K = C / std, C = 0.2)
    horizon_k: int | None = Field(None, ge=1, le=16)
    #: adaptive: w_k = exp(alpha * cos); 0 = plain mean, < 0 would favour the predictions that disagree, and
    #: beyond ~700 exp overflows (inf / inf = NaN actions); CogACT uses 0.1
    alpha: float = Field(0.1, ge=0.0, le=100.0)
    temporal_m: float = Field(0.1, ge=0.0)  # temporal (ACT): w_i = exp(-m * i), i = 0 oldest
    execute_n: int = Field(2, ge=1, le=16)  # chunking: execute the first n actions of each chunk
    c_constant: float = Field(0.2, gt=0.0)


class TlsConfig(Strict):
    root_ca_certificate: str = ""
    listen_certificate: str = ""
    listen_private_key: str = ""
    connect_certificate: str = ""
    connect_private_key: str = ""
    enable_mtls: bool = False


class PolicyConfig(Strict):
    #: scripted: sim-only chunks from object poses; small_model: the compact CPU model; checkpoint: a released
    #: CogACT checkpoint in-process; remote: cogact-serve at policy.endpoint (stream/HOST:PORT or stream-tls/...:
    #: the stream transport; tcp/, tls/, quic/...: zenoh)
    source: Literal["scripted", "small_model", "checkpoint", "remote"] = "scripted"
    endpoint: str = "tcp/127.0.0.1:7447"
    checkpoint: str = ""
    #: source checkpoint: a local LLaMA-2 tokenizer folder (tokenizer.model / tokenizer.json of Llama-2-7b-hf),
    #: relative to this file; the released CogACT folders ship none. "": the checkpoint's tokenizer/ folder.
    #: Checked on load to fit the checkpoint's LLM (32000 + <PAD>, padded to 32064 rows).
    tokenizer: str = ""
    instruction: str = ""
    unnorm_key: str = ""
    action_frame: Literal["camera", "base", "ee"] = "base"
    rotation: Literal["rpy", "axis_angle"] = "rpy"
    cfg_scale: float = Field(1.5, ge=0.0)
    ddim_steps: int = Field(10, ge=1, le=100)
    request_timeout_s: float = Field(1.0, gt=0.0)
    #: torch intra-op threads of an in-process model (small_model, checkpoint); None: torch's default (every core).
    #: On a machine the control loop and a simulator share, 1 keeps the model from spinning on every core.
    threads: int | None = Field(None, ge=1, le=256)
    #: inference precision of an in-process model's action module and small backbone (policy/inference_precision.py):
    #: fp32 (reference), bf16 (bfloat16 weights and activations, float32 DDIM state), auto (bf16 where the device
    #: computes it natively)
    precision: Literal["fp32", "bf16", "auto"] = "fp32"
    #: zenoh key prefix of the policy server
    key_prefix: str = "cogact"
    ensemble: EnsembleConfig = EnsembleConfig()
    tls: TlsConfig | None = None

    @model_validator(mode="after")
    def _stream_endpoint(self) -> "PolicyConfig":
        """policy.endpoint stream/HOST:PORT (or stream-tls/, which needs policy.tls' root CA) is checked here."""
        if self.source != "remote" or not self.endpoint.startswith(("stream/", "stream-tls/")):
            return self
        # policy.transport's package loads zenoh and the server
        # policy.transport's package loads zenoh and the server
        from policy.transport.stream_frames import parse_stream_endpoint

        try:
            parse_stream_endpoint(self.endpoint)
        except ValueError as e:
            raise ValueError(f"endpoint: {e}") from None
        if self.endpoint.startswith("stream-tls/") and not (self.tls and self.tls.root_ca_certificate):
            raise ValueError(f"endpoint {self.endpoint!r}: stream-tls needs policy.tls.root_ca_certificate (and "
                             "connect_certificate / connect_private_key when the server requires mTLS)")
        return self


# --------------------------------------------------------------------------------------------------- limits
class Workspace(Strict):
    min: Vec3
    max: Vec3

    @model_validator(mode="after")
    def _ordered(self) -> "Workspace":
        for i, axis in enumerate("xyz"):
            if not self.min[i] < self.max[i]:
                raise ValueError(f"workspace min.{axis} ({self.min[i]}) must be below max.{axis} ({self.max[i]})")
        return self


class Limits(Strict):
    """Tightenings of the vendor limits. Scales are fractions of the vendor's value, in (0, 1]."""

    joint_margin_rad: float = Field(0.05, ge=0.0, le=0.5)
    velocity_scale: float = Field(0.5, gt=0.0)
    acceleration_scale: float = Field(0.5, gt=0.0)
    jerk_scale: float = Field(0.5, gt=0.0)
    #: optional explicit joint range (rad) that must lie inside the vendor's range less nothing
    q_min: list[float] | None = None
    q_max: list[float] | None = None
    workspace: Workspace
    table_height_m: float = 0.0  # TCP z (base frame) must stay above this plus table_clearance_m
    table_clearance_m: float = Field(0.01, ge=0.0)
    #: per policy step caps on a delta action
    max_step_translation_m: float = Field(0.05, gt=0.0, le=0.2)
    max_step_rotation_rad: float = Field(0.3, gt=0.0, le=1.0)
    #: how far the accumulated Cartesian target may lead the measured pose
    max_target_lead_m: float = Field(0.08, gt=0.0, le=0.5)
    max_target_lead_rad: float = Field(0.5, gt=0.0, le=1.5)
    #: end-effector speed cap used by the safety filter
    max_tcp_speed_m_s: float = Field(0.5, gt=0.0, le=3.0)

    @field_validator("velocity_scale", "acceleration_scale", "jerk_scale")
    @classmethod
    def _tighten_only(cls, v: float) -> float:
        if v > 1.0:
            raise ValueError(f"{v} would loosen the vendor limit; a scale must be in (0, 1]")
        return v


# --------------------------------------------------------------------------------------------------- gripper
class GripperMapping(Strict):
    threshold: float = Field(0.5, ge=0.0, le=1.0)  # model g >= threshold -> open
    sticky_repeats: int = Field(0, ge=0, le=50)  # hold a changed gripper state for this many policy steps
    hysteresis: float = Field(0.0, ge=0.0, le=0.5)  # band around the threshold where the state does not change
    open_opening: float = Field(1.0, ge=0.0, le=1.0)
    closed_opening: float = Field(0.0, ge=0.0, le=1.0)
    grasp_force_n: float = Field(20.0, ge=0.0, le=140.0)

    @model_validator(mode="after")
    def _both_states_reachable(self) -> "GripperMapping":
        # the model's g lies in [0, 1]: from closed the gripper opens at g >= threshold + hysteresis, from open it
        # closes at g < threshold - hysteresis; outside [0, 1] one of the two can never happen
        if not self.threshold - self.hysteresis > 0.0:
            raise ValueError(f"threshold - hysteresis ({self.threshold} - {self.hysteresis}) must be above 0: "
                             "the gripper could never close (the model's gripper value is never below 0)")
        if not self.threshold + self.hysteresis <= 1.0:
            raise ValueError(f"threshold + hysteresis ({self.threshold} + {self.hysteresis}) must be at most 1: "
                             "the gripper could never open (the model's gripper value is never above 1)")
        if not self.closed_opening < self.open_opening:
            raise ValueError(f"closed_opening ({self.closed_opening}) must be below open_opening "
                             f"({self.open_opening})")
        return self


# --------------------------------------------------------------------------------------------------- watchdogs
class Watchdog(Strict):
    camera_stale_s: float = Field(0.5, gt=0.0)
    #: no fresh action for this long: hold the target; for brake_after_s: brake to a stop
    action_stale_s: float = Field(0.5, gt=0.0)
    brake_after_s: float = Field(1.0, gt=0.0)
    #: joint state older than this -> brake (and the driver names the link lost); at most 1 s, franky's own
    #: default without a real-time kernel: beyond it the loop steers an arm it has not seen
    driver_silence_s: float = Field(0.05, gt=0.0, le=1.0)
    max_consecutive_overruns: int = Field(10, ge=1)

    @model_validator(mode="after")
    def _escalation_order(self) -> "Watchdog":
        # HOLD (action_stale_s) escalates to BRAKE (brake_after_s); a camera older than camera_stale_s is a HOLD
        # too (camera_stale), so a frozen camera must be named before a silent policy brakes the arm
        for name in ("action_stale_s", "camera_stale_s"):
            v = getattr(self, name)
            if not v < self.brake_after_s:
                raise ValueError(f"{name} ({v}) must be below brake_after_s ({self.brake_after_s}): the hold it "
                                 "starts escalates to the brake")
        return self


#: where cogact-run listens for e-stop publishers unless the YAML says otherwise (docs/transport.md, "E-stop")
ESTOP_LISTEN_DEFAULT = "tcp/127.0.0.1:7448"


class EStop(Strict):
    keyboard: bool = True
    zenoh_key: str = "cogact/estop"
    #: cogact-run's e-stop session listens here (a session of its own: it subscribes to zenoh_key and nothing else)
    listen: list[str] = [ESTOP_LISTEN_DEFAULT]
    #: TLS settings for tls/ endpoints in listen (paths relative to the robot YAML)
    tls: TlsConfig | None = None
    #: accept "reset" on zenoh_key; only when every listen endpoint is mutual TLS. Off: reset from keyboard / CAN only
    network_reset: bool = False
    #: accept listen endpoints on a network address without mutual TLS (anyone who reaches them can stop the arm)
    allow_unauthenticated: bool = False
    can_channel: str = ""  # hardware e-stop input on CAN; empty = none
    can_interface: str = "socketcan"
    can_id: int = Field(0x0E0, ge=0, le=0x1FFFFFFF)  # 11-bit standard or 29-bit extended CAN ID

    @model_validator(mode="after")
    def _access_control(self) -> "EStop":
        tls = self.tls.model_dump() if self.tls is not None else None
        if self.zenoh_key and not self.listen:
            raise ValueError("estop.listen is empty: cogact-run would have no endpoint an e-stop publisher can reach "
                             "(default tcp/127.0.0.1:7448; set estop.zenoh_key to \"\" to turn the zenoh e-stop off)")
        if any(ep.partition("/")[0] in ("tls", "quic") for ep in self.listen) and tls is None:
            raise ValueError("estop.listen has a tls/ endpoint but estop.tls is not set (certificate and key)")
        if self.network_reset:
            open_eps = [ep for ep in self.listen if not is_mutual_tls(ep, tls)]
            if open_eps or not self.listen:
                raise ValueError(
                    f"estop.network_reset: true needs every estop.listen endpoint to be mutual TLS (tls/... with "
                    f"estop.tls.enable_mtls and its certificates); {', '.join(open_eps) or 'none is set'}: whoever "
                    f"connects there could resume the arm. Reset from the keyboard or CAN instead")
        check_exposure(self.listen, tls, "estop.listen", self.allow_unauthenticated, "estop.allow_unauthenticated")
        return self


class Transport(Strict):
    """zenoh session settings. Loopback only unless listen endpoints are named here explicitly."""

    listen: list[str] = []
    connect: list[str] = []
    #: accept listen endpoints on a network address (this session has no TLS: anyone who reaches them is a peer)
    allow_unauthenticated: bool = False

    @model_validator(mode="after")
    def _access_control(self) -> "Transport":
        check_exposure(self.listen, None, "transport.listen", self.allow_unauthenticated,
                       "transport.allow_unauthenticated")
        return self


# --------------------------------------------------------------------------------------------------- the file
class RobotConfig(Strict):
    name: str
    robot: RobotModel
    driver: DriverConfig
    can_gripper: CanGripper | None = None
    cameras: list[CameraConfig] = Field(min_length=1)
    calibration: CalibrationRef = CalibrationRef()
    rates: Rates = Rates()
    motion: MotionTuning = MotionTuning()
    policy: PolicyConfig = PolicyConfig()
    limits: Limits
    gripper: GripperMapping = GripperMapping()
    watchdog: Watchdog = Watchdog()
    estop: EStop = EStop()
    transport: Transport = Transport()
    #: sim profiles: which task scene to build and with what seed
    sim: "SimScene | None" = None

    @model_validator(mode="after")
    def _franky_does_not_undercut_the_stack(self) -> "RobotConfig":
        """franky scales its own motion limits by relative_dynamics_factor; if that is tighter than the limits this
        stack already enforces (ruckig with the YAML's scales), the arm trails the command stream."""
        if isinstance(self.driver, FrankyDriver):
            need = max(self.limits.velocity_scale, self.limits.acceleration_scale, self.limits.jerk_scale)
            if self.driver.relative_dynamics_factor < need:
                raise ValueError(
                    f"driver.relative_dynamics_factor = {self.driver.relative_dynamics_factor} is below the YAML's own "
                    f"limit scales (max {need}); franky would cap motions below what the stack plans and the arm "
                    "would trail the command stream: set it to at least that (the stack's ruckig owns the limits)")
        return self

    @model_validator(mode="after")
    def _can_gripper_section_iff_used(self) -> "RobotConfig":
        """driver.gripper: can needs the can_gripper: section, and the section is read only then."""
        gripper = getattr(self.driver, "gripper", None)
        if gripper == "can" and self.can_gripper is None:
            raise ValueError("driver.gripper is 'can' but there is no can_gripper: section (interface, channel, ...)")
        if self.can_gripper is not None and gripper != "can":
            raise ValueError(f"a can_gripper: section is given but driver.gripper is {gripper!r}: set driver.gripper "
                             "to can to use it, or remove the section")
        return self

    @model_validator(mode="after")
    def _joint_range_inside_vendor(self) -> "RobotConfig":
        vendor = arm_limits(self.robot.model)
        for name, values, inside in (
            ("q_min", self.limits.q_min, lambda v, i: v >= vendor.q_min[i] - 1e-12),
            ("q_max", self.limits.q_max, lambda v, i: v <= vendor.q_max[i] + 1e-12),
        ):
            if values is None:
                continue
            if len(values) != vendor.dof:
                raise ValueError(f"limits.{name} needs {vendor.dof} values, got {len(values)}")
            for i, v in enumerate(values):
                if not inside(v, i):
                    bound = vendor.q_min[i] if name == "q_min" else vendor.q_max[i]
                    raise ValueError(
                        f"limits.{name}[{i}] = {v} loosens the vendor's {self.robot.model} limit {bound:.4f} rad"
                    )
        return self

    @model_validator(mode="after")
    def _protections_stay_on(self) -> "RobotConfig":
        """Cross-section rules: a range that is empty, a plane above the workspace, a watchdog that fires on every
        tick or only after the one it escalates to."""
        lo, hi = self.joint_limits()
        for i in range(len(lo)):
            if not lo[i] < hi[i]:
                raise ValueError(
                    f"limits.q_min[{i}] / limits.q_max[{i}]: joint {i + 1} range is empty: lower bound {lo[i]:.4f} "
                    f"rad is not below upper bound {hi[i]:.4f} rad (after limits.joint_margin_rad = "
                    f"{self.limits.joint_margin_rad} on each side)")
        if self.robot.home_q is not None:
            for i, q in enumerate(self.robot.home_q):
                if not lo[i] <= q <= hi[i]:
                    raise ValueError(f"robot.home_q[{i}] = {q} rad lies outside joint {i + 1}'s range "
                                     f"[{lo[i]:.4f}, {hi[i]:.4f}] (vendor range less limits.joint_margin_rad)")
        floor_z = self.limits.table_height_m + self.limits.table_clearance_m
        if not floor_z < self.limits.workspace.max[2]:
            raise ValueError(
                f"limits: table_height_m + table_clearance_m ({floor_z:g} m) must be below limits.workspace.max.z "
                f"({self.limits.workspace.max[2]:g} m): no TCP height would be allowed")
        period = 1.0 / self.rates.control_hz
        wd = self.watchdog
        if not wd.action_stale_s > self.rates.policy_period_s:
            raise ValueError(
                f"watchdog.action_stale_s ({wd.action_stale_s}) must exceed rates.policy_period_s "
                f"({self.rates.policy_period_s}): the target would hold between every two chunks")
        if not wd.driver_silence_s > 2.0 * period:
            raise ValueError(
                f"watchdog.driver_silence_s ({wd.driver_silence_s}) must exceed two control periods "
                f"({2.0 * period:g} s at rates.control_hz = {self.rates.control_hz:g}): a tick or two late would "
                "count as a silent driver")
        if not wd.max_consecutive_overruns * period < wd.brake_after_s:
            raise ValueError(
                f"watchdog.max_consecutive_overruns ({wd.max_consecutive_overruns}) at rates.control_hz = "
                f"{self.rates.control_hz:g} lets the loop run late for {wd.max_consecutive_overruns * period:g} s, "
                f"not below watchdog.brake_after_s ({wd.brake_after_s})")
        return self

    # -- derived limits: runtime/limits.py's RobotLimits computes them (vendor values tightened by this file) -------
    def joint_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """The margined joint range (``RobotLimits.q_min`` / ``q_max``): the YAML's explicit range or the vendor's,
        less ``limits.joint_margin_rad`` on each side. The IK, the safety filter, the smoother and the stop check keep
        to it; the final guard enforces the range without the margin (``RobotLimits.q_min_hard`` / ``q_max_hard``,
        runtime/limits.py says why)."""
        lim = RobotLimits.from_config(self)
        return lim.q_min, lim.q_max

    def velocity_limits(self) -> np.ndarray:
        """``RobotLimits.v_max``: the vendor's joint speeds times ``limits.velocity_scale`` (rad/s)."""
        return RobotLimits.from_config(self).v_max

    def acceleration_limits(self) -> np.ndarray:
        """``RobotLimits.a_max``: the vendor's joint accelerations times ``limits.acceleration_scale`` (rad/s^2)."""
        return RobotLimits.from_config(self).a_max

    def jerk_limits(self) -> np.ndarray:
        """``RobotLimits.j_max``: the vendor's joint jerks times ``limits.jerk_scale`` (rad/s^3)."""
        return RobotLimits.from_config(self).j_max


class SimScene(Strict):
    scene: Literal["realman_table", "franka_table"]
    seed: int = Field(0, ge=0)  # numpy's generator takes non-negative seeds only
    task: str = "put the red block on the blue plate"
    #: a sim run without --duration ends after this many seconds when the task is not done by then (exit 4,
    #: TASK_FAILED): a learned policy that never finishes must not run forever; None: until done or Ctrl-C
    episode_s: float | None = Field(90.0, gt=0.0)


RobotConfig.model_rebuild()

KNOWN_MODELS = sorted(ARMS)
