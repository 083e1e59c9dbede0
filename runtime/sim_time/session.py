"""A cogact-run session on simulated time: the same parts as cogact-run, the arm and camera in process, lock-step.

What is the same as a real-time run: ControlSession (runtime/session.py), the ensembler, PolicyWorker (its thread
and schedule included), MotionController with every safety layer, GripperMapper, the task checker. What differs:

    clock       SimClock (runtime/sim_time/clock.py) instead of the monotonic clock; LockstepLoop instead of
                RealTimeLoop: tick k at k / control_hz simulated seconds, never late
    arm         the in-process MuJoCo driver (drivers/mujoco_inprocess.py): each command steps the physics by one
                control period, states stamped on the SimClock
    camera      SimTimeCamera, rendered when the policy worker takes a frame (the physics state of the last tick)
    policy      the robot YAML's policy (or --policy), in process; its chunks arrive `latency_s` of simulated time
                after the request (runtime/sim_time/latency.py), by default the policy's measured latency
    scripted    the expert plans from WorldStateHistory (the sim's privileged state at the frame's t_obs), read
                from the SimWorld directly instead of over zenoh
    gripper     sent to the arm's gripper (driver.gripper) in the control thread (InlineGripper) instead of
                GripperCommander's thread: MuJoCo's gripper does not block, and a second thread would make the
                moment it lands depend on the OS scheduler

The control rate is the profile's (realman_sim 100 Hz, franka_sim 250 Hz); real-time scheduling settings are left
alone (nothing is late in simulated time). Deterministic for a seed and a given latency: `SimTimeResult.digest`
hashes the whole joint command stream.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from drivers.mujoco_inprocess import MujocoInProcessDriver
from policy.sampler_options import sampler_options
from policy.transport.client import InProcessPolicyClient
from runtime.app import LaunchError, make_policy_client, resolve_policy_override
from runtime.config import load_robot_config
from runtime.config.schema import CameraConfig, EnsembleConfig, MujocoDriver, PolicyConfig
from runtime.contracts import JointState, Observation
from runtime.contracts.devices import Gripper
from runtime.motion.frames import ActionFrame
from runtime.session import ControlSession, SessionOutcome, format_summary
from runtime.sim_time.camera import SimTimeCamera, WorldStateHistory, crop_render_plan
from runtime.sim_time.clock import SimClock
from runtime.sim_time.latency import SimLatencyClient, measure_latency
from runtime.sim_time.task_progress import TaskProgress
from runtime.stack import build_session_parts
from runtime.status_line import StatusPrinter
from sim_mocks.tasks import TaskChecker, parse_instruction

# CogACT's input size. MuJoCo's field of view is vertical, so a square render is exactly the centre square of the
# profile camera's wider frame (640 x 480, 640 x 576): what the models' deploy framing crops from it anyway
# (policy/small_backbone.py, policy/vla/preprocess.py: centre square, then resize).
DEFAULT_IMAGE = (224, 224)


class ClockedDriver(MujocoInProcessDriver):
    """The in-process arm on the SimClock: a command sets the servo targets, and the physics integrates them over
    one command period at the start of the next tick (`advance`, a tick hook), so between ticks the world stands
    at the state of the last tick (what a camera sees then). States are stamped with that tick's simulated time."""

    def __init__(self, world, clock: SimClock, command_period: float) -> None:
        super().__init__(world, command_period=command_period, record=True)
        self.clock = clock
        self.t_state = clock.now()  # simulated time of the physics state
        self._due = 0  # MuJoCo steps owed by the last command

    def advance(self, t: float) -> None:
        """Tick hook: integrate the last command up to the tick's time t."""
        if self._due:
            self.world.step(self._due)
            self._due = 0
        self.t_state = t

    def read_state(self) -> JointState:
        s = super().read_state()
        return JointState(s.q, s.dq, self.t_state, s.gripper)

    def command(self, cmd) -> None:
        self.apply_command(cmd)
        self._due = self.substeps


def sim_time_rates(rates, control_hz: float | None = None):
    """The YAML's rates for a lock-step run: real-time scheduling left alone (nothing is late in simulated time),
    optionally another control rate."""
    update: dict[str, Any] = {"realtime": rates.realtime.model_copy(update={
        "priority": None, "cpus": None, "lock_memory": False, "switch_interval_s": None})}
    if control_hz is not None:
        update["control_hz"] = float(control_hz)
    return rates.model_copy(update=update)


class InlineGripper:
    """GripperCommander's interface over a `Gripper`, sending in the caller's thread (see the module docstring)."""

    def __init__(self, gripper: Gripper) -> None:
        self._gripper = gripper
        self.sent = 0

    def request(self, opening: float, force: float | None = None) -> None:
        self._gripper.set_opening(float(opening), force)
        self.sent += 1

    def close(self) -> None:
        pass


@dataclass
class SimTimeOptions:
    robot: str = "realman_sim"
    instruction: str | None = None  # default: the YAML's policy.instruction / sim.task
    seed: int | None = None  # default: the YAML's sim.seed
    duration_s: float = 60.0  # simulated seconds at most (the session ends earlier when the task is done)
    latency_s: float | None = None  # simulated inference latency; None: measure the policy's own
    policy: str | None = None  # override: scripted | small-model:FILE | checkpoint:DIR | tcp/HOST:PORT
    ensemble: str | None = None  # override of policy.ensemble.kind: adaptive | temporal | chunking | none
    precision: str | None = None  # override of policy.precision: fp32 | bf16 | auto
    cfg_scale: float | None = None  # override of policy.cfg_scale (classifier-free guidance; > 1 turns it on)
    ddim_steps: int | None = None  # override of policy.ddim_steps
    width: int = DEFAULT_IMAGE[0]
    height: int = DEFAULT_IMAGE[1]
    status: bool = False  # live status line (simulated seconds)
    recorder: Any = None  # the session's recorder interface (state, command, action, target, frame), e.g. demos
    prepare_world: Callable[[Any], np.ndarray | None] | None = None  # edits the SimWorld before the run; returns
    # the T_base_cam the runtime believes (a hand-eye calibration error), None: the ground truth
    whole_frame: bool = False  # ignore the profile camera's crop: the whole frame's centre square
    expert_labels: bool = False  # DAgger: the scripted expert labels every observation of the (learned) policy for
    # the recorder's expert_chunk (runtime/sim_time/expert_labels.py)
    dart: Any = None  # DART (runtime/sim_time/dart.py's DartNoise): the scripted expert drives with this noise added
    # and its clean chunks go to the recorder's expert_chunk as labels


@dataclass
class SimTimeResult:
    outcome: SessionOutcome
    instruction: str
    seed: int
    latency_s: float
    measured_latency_s: float | None
    sim_s: float
    wall_s: float
    ticks: int
    digest: str  # sha256 of every joint command (q, dq, ddq) in order
    summary: str = ""
    extras: dict = field(default_factory=dict)
    progress: dict = field(default_factory=dict)  # how far the attempt got (runtime/sim_time/task_progress.py)

    @property
    def speedup(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else 0.0


def command_digest(commands) -> str:
    """sha256 over each command's q, dq, ddq (float64 bytes), then b"None": the place of the gripper target that
    commands carried until the gripper became a channel of its own (always None), kept so that a digest stays
    comparable with the ones recorded before (runs/eval/*/eval.json)."""
    h = hashlib.sha256()
    for c in commands:
        for a in (c.q, c.dq, c.ddq):
            h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
        h.update(b"None")
    return h.hexdigest()


class SimTimeRun:
    """Builds every part for one episode (`build()` raises before anything runs) and runs it (`run()`)."""

    def __init__(self, opts: SimTimeOptions) -> None:
        self.opts = opts
        self.loaded = load_robot_config(opts.robot)
        base = resolve_policy_override(self.loaded.config, opts.policy)
        if opts.ensemble is not None:
            kinds = EnsembleConfig.model_fields["kind"].annotation.__args__
            if opts.ensemble not in kinds:
                raise LaunchError(f"ensemble {opts.ensemble!r}: expected one of {', '.join(kinds)}")
            pol = base.policy
            base = base.model_copy(update={"policy": pol.model_copy(update={
                "ensemble": pol.ensemble.model_copy(update={"kind": opts.ensemble})})})
        if opts.precision is not None:
            if opts.precision not in ("fp32", "bf16", "auto"):
                raise LaunchError(f"precision {opts.precision!r}: expected one of fp32, bf16, auto")
            base = base.model_copy(update={"policy": base.policy.model_copy(update={"precision": opts.precision})})
        sampler = {k: v for k, v in (("cfg_scale", opts.cfg_scale), ("ddim_steps", opts.ddim_steps)) if v is not None}
        if sampler:
            try:
                sampler = sampler_options(sampler)  # the checks a policy server makes of a request's settings
            except ValueError as e:
                raise LaunchError(str(e)) from None
            most = next(m.le for m in PolicyConfig.model_fields["ddim_steps"].metadata if hasattr(m, "le"))
            if sampler.get("ddim_steps", 1) > most:  # the robot YAML's own bound, read from its schema
                raise LaunchError(f"ddim_steps must be at most {most}, got {sampler['ddim_steps']}")
            base = base.model_copy(update={"policy": base.policy.model_copy(update=sampler)})
        if opts.expert_labels and (base.policy.source == "scripted"
                                   or getattr(opts.recorder, "label_period_s", None) is None):
            raise LaunchError("expert labels need a learned policy to label (not the scripted one) and a recorder "
                              "that takes them (EpisodeCollector with label_period_s)")
        if opts.dart is not None and (base.policy.source != "scripted" or opts.expert_labels
                                      or getattr(opts.recorder, "label_period_s", None) is None):
            raise LaunchError("DART noise perturbs the scripted expert (not a learned policy, nor with DAgger's expert "
                              "labels) and needs a recorder that takes its clean labels (EpisodeCollector with "
                              "label_period_s)")
        if base.sim is None:
            raise LaunchError(f"{self.loaded.path}: simulated time needs a sim profile (a `sim:` section naming the "
                              "scene), e.g. --robot realman_sim or franka_sim")
        hz = base.rates.control_hz
        crop = base.cameras[0].crop if base.cameras and not opts.whole_frame else None
        self.render_crop: tuple[int, int, int] | None = None  # what SimTimeCamera crops from its render
        self.render_size = (opts.width, opts.height)
        if crop is not None:
            if opts.width != opts.height:
                raise LaunchError(f"{self.loaded.path}: cameras[0].crop is square; the image must be too, got "
                                  f"{opts.width}x{opts.height}")
            cam = base.cameras[0]
            render_w, render_h, self.render_crop = crop_render_plan(cam.width, cam.height, crop, opts.width)
            self.render_size = (render_w, render_h)
        self.cfg = base.model_copy(update={
            "driver": MujocoDriver(type="mujoco", scene=base.sim.scene, command_period_s=1.0 / hz),
            "cameras": [CameraConfig(name="main", type="mujoco", width=opts.width, height=opts.height,
                                     fps=base.cameras[0].fps if base.cameras else 30.0)],
            "rates": sim_time_rates(base.rates),
        })
        self.instruction = opts.instruction or base.policy.instruction or base.sim.task
        self.seed = base.sim.seed if opts.seed is None else int(opts.seed)
        self.closers: list[Callable[[], None]] = []
        self._built = False

    # ------------------------------------------------------------------------------------------------ build
    def build(self) -> "SimTimeRun":
        from sim_mocks.world import SimWorld  # MuJoCo: loaded once an episode is built

        cfg, opts = self.cfg, self.opts
        self.clock = clock = SimClock()
        self.world = world = SimWorld(cfg.sim.scene, self.seed)
        self.closers.append(world.close)
        task_spec = parse_instruction(self.instruction, world.object_names)  # UnknownTaskError names the problem up front
        believed = opts.prepare_world(world) if opts.prepare_world is not None else None
        self.t_base_cam_true = world.camera_pose_in_base()
        t_base_cam = self.t_base_cam_true if believed is None else np.asarray(believed, dtype=float)
        self.t_base_cam = t_base_cam if cfg.policy.action_frame == "camera" else None

        self.checker = checker = TaskChecker(world, self.instruction)
        self.history = WorldStateHistory(world, lambda: {self.instruction: checker.success()})
        self.driver = driver = ClockedDriver(world, clock, 1.0 / cfg.rates.control_hz)
        driver.connect()
        clock.tick_hooks.append(driver.advance)
        self.progress = progress = TaskProgress(world, task_spec)
        history = self.history

        def on_world_frame(t: float) -> None:
            history.record(t)
            progress.observe(t)

        self.camera = camera = SimTimeCamera(world, *self.render_size, lambda: driver.t_state,
                                             on_frame=on_world_frame, crop=self.render_crop)
        self.closers.append(camera.close)

        pol = cfg.policy
        if pol.source == "scripted":
            inner = InProcessPolicyClient(self._expert(), unnorm_key=pol.unnorm_key or None)
        else:
            import torch

            torch.manual_seed(self.seed)  # the diffusion sampler's noise comes from torch's global generator
            inner = make_policy_client(self.loaded, cfg, None, None, self.t_base_cam)
            if isinstance(inner, InProcessPolicyClient):
                inner.timeout = None  # wall time is free here; SimLatencyClient applies the timeout in sim time

        self.measured_latency_s: float | None = None
        self.dart_client: Any = None  # the NoisyExpertClient of a DART episode (its noise process's counts)
        latency = opts.latency_s
        if latency is None:
            first = camera.grab()
            latency, self.measured_latency_s = measure_latency(inner, Observation(first.image, first.t, self.instruction))
        if opts.expert_labels:  # after the latency measurement: the expert labels the episode's requests only
            from runtime.sim_time.expert_labels import ExpertLabelClient  # light; only for DAgger episodes

            inner = ExpertLabelClient(inner, self._expert(), opts.recorder.expert_chunk)
        if opts.dart is not None:  # likewise after the latency measurement: the noise stream starts with the episode
            from runtime.sim_time.dart import NoisyExpertClient  # light; only for DART episodes

            inner = self.dart_client = NoisyExpertClient(inner, opts.dart, self.seed, opts.recorder.expert_chunk)
        client = SimLatencyClient(inner, clock, latency, needs_images=pol.source != "scripted")
        self.closers.append(client.close)
        client.timeout = pol.request_timeout_s
        self.latency_s = latency

        def task() -> tuple[bool, str]:
            st = checker.status()
            return st.success, st.detail

        # the frames the policy consumed go to the recorder, as with cogact-run --record (its chunks are not kept)
        self.parts = build_session_parts(
            cfg, camera=camera, frames=camera.grab, client=client, instruction=self.instruction, clock=clock,
            t_base_cam=self.t_base_cam, make_taps=lambda _motion, _ensembler: opts.recorder, record_chunks=False,
            connect_driver=lambda: driver, make_gripper=lambda d: InlineGripper(d.gripper), task_checker=task)
        self.session = ControlSession(self.parts, duration_s=opts.duration_s,
                                      status=StatusPrinter(enabled=opts.status), clock=clock)
        self._built = True
        return self

    def _expert(self):
        """The scripted expert on this episode's world history, in the policy's action frame and convention."""
        from sim_mocks.scripted_expert import ScriptedPolicy  # scipy.spatial: only for the scripted policy

        cfg = self.cfg
        frame = ActionFrame(cfg.policy.action_frame, cfg.policy.rotation, self.t_base_cam)
        return ScriptedPolicy(self.history, frame, cfg.rates.policy_period_s, model_id=f"scripted-simtime:{cfg.name}")

    # ------------------------------------------------------------------------------------------------ run
    def run(self) -> SimTimeResult:
        if not self._built:
            self.build()
        with self.clock.member("control"):
            outcome = self.session.run()
        st = self.session._loop.stats
        with self.world.lock:  # where the attempt ended, in the checker's word (sim_mocks/tasks.py TaskStatus.why)
            end_state = self.checker.status().why
        return SimTimeResult(
            outcome=outcome, instruction=self.instruction, seed=self.seed, latency_s=self.latency_s,
            measured_latency_s=self.measured_latency_s, sim_s=st.elapsed_s, wall_s=st.wall_s, ticks=st.ticks,
            digest=command_digest(self.driver.commands), progress={**self.progress.summary(), "end_state": end_state},
            summary=format_summary(outcome, self.parts.motion.events.events, self.parts.worker.status()))

    def close(self) -> None:
        for c in reversed(self.closers):
            c()
        self.closers.clear()

    def __enter__(self) -> "SimTimeRun":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_episode(opts: SimTimeOptions) -> SimTimeResult:
    with SimTimeRun(opts) as run:
        return run.run()
