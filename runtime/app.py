"""cogact-run: build every part a robot YAML names, run the session, stop safely, print the summary.

Build order (each step fails with a clear message before the arm is touched):
    simulator process (sim profiles only) -> zenoh session -> camera -> calibration (T_base_cam, warnings)
    -> policy client -> runtime/stack.py's build_session_parts (kinematics + MotionController -> ensembler +
    gripper mapping -> recorder / viewer -> policy worker -> driver.connect() -> gripper channel)
    -> e-stop sources -> ControlSession.run()
(the zenoh e-stop endpoint, estop.listen, and the check that a remote policy answers come before all of it)
Tear-down runs in reverse whatever happened, so the driver always gets its stop and disconnect.
"""

from __future__ import annotations

import signal
import sys
import threading
from contextlib import ExitStack
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from drivers.cameras.crop import CroppedCamera
from drivers.cameras.factory import make_camera
from drivers.realman.driver import RealmanDriver
from policy.transport.stream_client import StreamPolicyClient
from runtime.config.load import ConfigError, LoadedConfig
from runtime.config.schema import RobotConfig
from runtime.contracts.devices import DriverError, Gripper, RobotDriver
from runtime.contracts.exit_codes import ExitCode
from runtime.estop import CanEStop, EStopLatch, KeyboardEStop, ZenohEStop
from runtime.estop_session import EStopEndpointError, estop_config_with_listen, open_estop_endpoint
from runtime.gripper import gripper_channel
from runtime.limits import RobotLimits
from runtime.motion.frames import ActionFrame
from runtime.policy_probe import PolicyNotAnswering, wait_for_policy
from runtime.preflight import preflight
from runtime.record_format import LogWriteError
from runtime.session import ControlSession, format_summary
from runtime.sim_launcher import SimLaunchError
from runtime.sim_pace import SimPace
from runtime.stack import GripperChannel, build_session_parts
from runtime.status_line import StatusPrinter
from runtime.teardown_deadline import TeardownDeadline, dump_stacks_on_sigusr1, run_then_unwind
from runtime.vendor_limits import arm_limits
from runtime.viewer.attach import start_viewer
from runtime.viewer.rerun_log import ViewerError
from runtime.viewer.tap import combine_taps
from sim_mocks.sim_state import SimStateSubscriber

if TYPE_CHECKING:  # the parts' types, for the reader and the type checker
    from runtime.ensemble.base import Ensembler
    from runtime.motion.controller import MotionController
    from runtime.viewer.tap import SessionTap


class LaunchError(RuntimeError):
    """A part could not be started; the message says which and why."""


# ------------------------------------------------------------------------------------------------------ parts
#: a remote policy endpoint: the stream transport (policy/transport/stream_client.py) or a zenoh locator
STREAM_POLICY_PREFIXES = ("stream/", "stream-tls/")
REMOTE_POLICY_PREFIXES = STREAM_POLICY_PREFIXES + ("tcp/", "tls/", "udp/", "quic/")


def resolve_policy_override(cfg: RobotConfig, override: str | None) -> RobotConfig:
    """--policy scripted | small-model:FILE | checkpoint:DIR | tcp/HOST:PORT (or tls/...) -> a config copy."""
    if not override:
        return cfg
    pol = cfg.policy
    if override == "scripted":
        new = pol.model_copy(update={"source": "scripted"})
    elif override.startswith(("small-model:", "checkpoint:")):
        kind, path = override.split(":", 1)
        # a path on the command line is relative to the working directory, not to the YAML's folder
        path = str(Path(path).expanduser().resolve()) if path else ""
        new = pol.model_copy(update={"source": "small_model" if kind == "small-model" else "checkpoint", "checkpoint": path})
    elif override.startswith(REMOTE_POLICY_PREFIXES):
        new = pol.model_copy(update={"source": "remote", "endpoint": override})
    else:
        raise LaunchError(f"--policy {override!r}: expected scripted, small-model:FILE, checkpoint:DIR, "
                          "stream/HOST:PORT or tcp/HOST:PORT")
    return cfg.model_copy(update={"policy": new})


def load_t_base_cam(loaded: LoadedConfig, cfg: RobotConfig, camera_serial: str, warn: Callable[[str], None]) -> np.ndarray | None:
    """The hand-eye transform the camera-frame actions go through (calibration/for_robot.py), as a LaunchError."""
    # scipy.spatial (calibration.transforms): loaded once a session reads its hand-eye calibration
    from calibration.for_robot import HandEyeSetupError, load_t_base_cam as read_t_base_cam

    try:
        return read_t_base_cam(loaded, cfg, camera_serial, warn)
    except HandEyeSetupError as e:
        raise LaunchError(str(e)) from None


def make_driver(cfg: RobotConfig, overrides: dict) -> RobotDriver:
    dcfg = cfg.driver.model_copy(update=overrides) if overrides else cfg.driver
    limits = arm_limits(cfg.robot.model)
    if dcfg.type == "realman":
        return RealmanDriver(dcfg, limits, stale_after_s=cfg.watchdog.driver_silence_s)
    if dcfg.type == "franky":
        from drivers.franka.driver import FrankaDriver  # franky: only for a Franka arm

        return FrankaDriver(dcfg, limits, command_period=1.0 / cfg.rates.control_hz,
                            stale_after_s=cfg.watchdog.driver_silence_s)
    if dcfg.type == "mujoco":
        raise LaunchError("driver.type 'mujoco' is the in-process test driver; run a sim profile (realman_sim, franka_sim) instead")
    raise LaunchError(f"unknown driver.type {dcfg.type!r}")


def make_policy_client(loaded: LoadedConfig, cfg: RobotConfig, zenoh_session, sim, t_base_cam, preloaded=None):
    """`preloaded`: the small_model / checkpoint model runtime.preflight already loaded (else it is loaded here)."""
    # looked up at each call: tests/policy_transport/test_policy_probe.py replaces ZenohPolicyClient in its module
    from policy.transport.client import InProcessPolicyClient, ZenohPolicyClient, sampler_from_config, tls_settings

    pol = cfg.policy
    unnorm = pol.unnorm_key or None
    sampler = sampler_from_config(pol)  # policy.cfg_scale / ddim_steps: with every request, in-process or remote
    if pol.source == "remote":
        tls = tls_settings(pol.tls, loaded.resolve)  # certificate paths relative to the robot YAML
        if pol.endpoint.startswith(STREAM_POLICY_PREFIXES):
            return StreamPolicyClient(pol.endpoint, timeout=pol.request_timeout_s, unnorm_key=unnorm, tls=tls,
                                      sampler=sampler)
        return ZenohPolicyClient(connect=[pol.endpoint], prefix=pol.key_prefix, timeout=pol.request_timeout_s, unnorm_key=unnorm, tls=tls,
                                 sampler=sampler)
    if pol.source == "scripted":
        if sim is None:
            raise LaunchError(f"{loaded.path}: policy.source 'scripted' works only in simulation (it reads the sim's object poses)")
        # scipy.spatial (through calibration.for_robot): only for the scripted policy
        from sim_mocks.scripted_expert import ScriptedPolicy, SimStateHistory

        history = SimStateHistory(zenoh_session, sim.state_key)
        frame = ActionFrame(pol.action_frame, pol.rotation, t_base_cam)
        policy = ScriptedPolicy(history, frame, cfg.rates.policy_period_s, model_id=f"scripted-sim:{cfg.name}", on_close=history.close)
        return InProcessPolicyClient(policy, unnorm_key=unnorm, timeout=pol.request_timeout_s)
    if pol.source in ("small_model", "checkpoint") and pol.threads is not None:
        import torch

        torch.set_num_threads(pol.threads)  # policy.threads: the in-process model's intra-op threads
    if pol.source == "small_model":
        from policy.small_backbone import load_small_policy  # torch: only for a small model

        if not pol.checkpoint:
            raise LaunchError(f"{loaded.path}: policy.source 'small_model' needs policy.checkpoint (the small model file)")
        model = preloaded if preloaded is not None else load_small_policy(str(loaded.resolve(pol.checkpoint)))
        _apply_precision(model, pol.precision)
        return InProcessPolicyClient(model, unnorm_key=unnorm, timeout=pol.request_timeout_s, sampler=sampler)
    if pol.source == "checkpoint":
        from policy.vla.checkpoint import load_cogact  # torch and the 7B model's code: only for a checkpoint

        if not pol.checkpoint:
            raise LaunchError(f"{loaded.path}: policy.source 'checkpoint' needs policy.checkpoint (a released checkpoint folder)")
        tokenizer = str(loaded.resolve(pol.tokenizer)) if pol.tokenizer else None
        model = preloaded if preloaded is not None else load_cogact(str(loaded.resolve(pol.checkpoint)),
                                                                    tokenizer_path=tokenizer)
        _apply_precision(model, pol.precision)
        return InProcessPolicyClient(model, unnorm_key=unnorm, timeout=pol.request_timeout_s, sampler=sampler)
    raise LaunchError(f"unknown policy.source {pol.source!r}")


_PRECISION_NOTES_SAID: set[str] = set()


def _apply_precision(model, precision: str) -> None:
    """policy.precision: fp32 leaves the model as loaded; bf16 / auto as policy/inference_precision.py says.

    The note goes to stderr once per process: a cogact-eval worker builds a policy for each attempt and would repeat
    the same line a hundred times."""
    if precision == "fp32":
        return
    from policy.inference_precision import apply_inference_precision  # torch: only for an in-process model

    line = f"policy.precision {precision}: {apply_inference_precision(model, precision)}"
    if line not in _PRECISION_NOTES_SAID:
        _PRECISION_NOTES_SAID.add(line)
        print(line, file=sys.stderr, flush=True)


def sim_task_checker(zenoh_session, sim) -> Callable[[], tuple[bool, str]]:
    """Success of the sim task, as judged by the simulator from its own state (published with the sim state), and how
    fast the simulator's clock runs against this machine's (runtime/sim_pace.py)."""
    sub = SimStateSubscriber(zenoh_session, sim.state_key)
    pace = SimPace()

    def check() -> tuple[bool, str]:
        s = sub.latest()
        if s is None:
            return False, "waiting for sim state"
        pace.add(s)
        success = s.extra.get("success", {})
        done = bool(success) and all(success.values())
        detail = "done" if done else "in progress"
        return done, detail if pace.ratio() is None else f"{detail}; simulator at {pace.ratio():.2f}x real time"

    return check


def session_limits(cfg: RobotConfig) -> dict[str, list[float]]:
    """The joint range and speed limits the motion core enforces (rad, rad/s), as recorded in a log's meta: the hard
    range, the final guard's (runtime/limits.py)."""
    lim = RobotLimits.from_config(cfg)
    return {"q_min": lim.q_min_hard.tolist(), "q_max": lim.q_max_hard.tolist(), "dq_max": lim.v_max.tolist()}


def ensemble_facts(cfg: RobotConfig, ensembler: Any) -> dict[str, Any]:
    """The ensemble the session runs: the YAML's kind and alpha, and the horizon K the ensembler was built with."""
    e = cfg.policy.ensemble
    k = getattr(ensembler, "horizon_k", e.horizon_k)
    return {"kind": e.kind, "horizon_k": None if k is None else int(k), "alpha": float(e.alpha)}


# ------------------------------------------------------------------------------------------------------ the stack
# The steps every session takes, in build_and_run's order; cogact-calibrate (calibration/wizard_cli.py) builds its
# session from the same steps, with the calibration wizard as the motion source instead of the policy.
def start_simulator(cfg: RobotConfig, seed: int | None, sim_args: list[str], stack: ExitStack, log: Callable[[str], None]):
    """The simulator process of a sim profile (runtime/sim_launcher.py), stopped when `stack` closes."""
    from runtime.sim_launcher import launch_sim  # looked up at each call: tests/test_preflight.py puts a tripwire

    log(f"starting simulator for {cfg.name} (seed {seed if seed is not None else cfg.sim.seed})")
    sim = launch_sim(cfg, seed=seed, extra_args=sim_args)
    stack.callback(sim.stop)
    return sim


def open_transport(cfg: RobotConfig, sim, stack: ExitStack):
    """The zenoh session: the YAML's transport endpoints, plus the simulator's."""
    from runtime.zenoh_session import open_session  # looked up at each call: tests/test_preflight.py puts a tripwire

    connect = list(cfg.transport.connect) + ([sim.zenoh_endpoint] if sim else [])
    zsession = open_session(listen=cfg.transport.listen, connect=connect)
    stack.callback(zsession.close)
    return zsession


def start_camera(cfg: RobotConfig, zsession, stack: ExitStack, log: Callable[[str], None], crop: bool = True):
    """The YAML's first camera, started, and its first frame (10 s to come). With `crop` (the policy's view) its
    frames are the YAML's `cameras[0].crop` square; without (the hand-eye calibration, which needs the whole frame
    and its intrinsics; a crop leaves the camera's pose as it is) the whole frame."""
    camera = make_camera(cfg.cameras[0], zenoh_session=zsession)
    if crop and cfg.cameras[0].crop is not None:
        camera = CroppedCamera(camera, cfg.cameras[0].crop, cfg.cameras[0].name)
    camera.start()
    stack.callback(camera.close)
    first = camera.read(timeout=10.0)
    log(f"camera {cfg.cameras[0].name}: {first.image.shape[1]}x{first.image.shape[0]} serial {first.camera_serial or '-'}")
    return camera, first


def connect_driver(cfg: RobotConfig, sim, stack: ExitStack, log: Callable[[str], None]) -> RobotDriver:
    driver = make_driver(cfg, sim.driver_overrides if sim else {})
    driver.connect()
    stack.callback(driver.close)
    log(f"driver {cfg.driver.type} connected")
    return driver


def open_estop(cfg: RobotConfig, resolve: Callable, estop_listen: str | None, stack: ExitStack,
               log: Callable[[str], None]) -> EStopLatch:
    """The e-stop latch, and the e-stop's own loopback endpoint (estop.listen, or --estop-listen), opened first of all:
    a stop published during start-up holds from the first tick (runtime/estop_session.py, docs/transport.md)."""
    latch = EStopLatch()
    if cfg.estop.zenoh_key:
        try:
            open_estop_endpoint(estop_config_with_listen(cfg.estop, estop_listen), resolve, latch, stack, log)
        except EStopEndpointError as e:
            raise LaunchError(str(e)) from None
    return latch


def start_estop_sources(cfg: RobotConfig, zsession, latch: EStopLatch, stack: ExitStack,
                        log: Callable[[str], None]) -> None:
    """The other e-stop sources the YAML names: the zenoh key on the main session too (stops only: it has no access
    control, so it never resets), keys on a terminal, CAN."""
    if cfg.estop.zenoh_key:
        stack.callback(ZenohEStop(zsession, cfg.estop.zenoh_key, latch, on_refused_reset=log).close)
    if cfg.estop.keyboard and sys.stdin is not None and sys.stdin.isatty():
        stack.callback(KeyboardEStop(latch).close)
        log("keys: e / space = e-stop, r = reset, q = quit")
    if cfg.estop.can_channel:
        stack.callback(CanEStop(cfg.estop.can_interface, cfg.estop.can_channel, cfg.estop.can_id, latch).close)


def stop_session_on_signals(session: ControlSession) -> None:
    """SIGINT and SIGTERM ask the session to brake and end (exit 130). Installed explicitly, so a process started in
    the background (where the shell leaves SIGINT ignored) stops on SIGINT too."""

    def on_signal(signum, _frame):
        session.request_stop(f"signal {signal.Signals(signum).name}", ExitCode.INTERRUPTED)

    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, on_signal)


# ------------------------------------------------------------------------------------------------------ session
def start_recorder(args, cfg: RobotConfig, instruction: str, t_base_cam: np.ndarray | None,
                   motion: MotionController, ensembler: Ensembler | None, stack: ExitStack):
    """--record: the episode log (runtime/recorder.py), with what the session enforces and ensembles with."""
    from runtime.recorder import EpisodeRecorder  # torch (through policy.normalization): only with --record

    try:
        recorder = EpisodeRecorder(args.record, instruction, {
            "robot": cfg.name, "model": cfg.robot.model, "action_frame": cfg.policy.action_frame,
            "rotation": cfg.policy.rotation, "policy_period_s": cfg.rates.policy_period_s,
            "control_hz": cfg.rates.control_hz,
            "T_base_cam": None if t_base_cam is None else np.asarray(t_base_cam).tolist(),
            # what the session enforced and ensembled with, for cogact-report (runtime/report/settings.py)
            "limits": session_limits(cfg), "ensemble": ensemble_facts(cfg, ensembler),
        }, dof=len(cfg.velocity_limits()), safety_log=motion.events,
            training_format=getattr(args, "record_format", "npz"))  # --record-format
    except LogWriteError as e:
        raise LaunchError(f"--record {args.record}: {e}") from None
    stack.callback(recorder.close)  # an exception below still ends the log cleanly (idempotent)
    return recorder


def session_gripper(cfg: RobotConfig, driver: RobotDriver, sim, stack: ExitStack, log: Callable[[str], None],
                    on_error: Callable[[Exception], None]) -> GripperChannel:
    """The gripper channel: the arm controller's own gripper (driver.gripper), or the CAN gripper, a device of its
    own (driver.gripper: can, which the schema ties to can_gripper), or none."""
    device: Gripper | None = driver.gripper  # None when the arm has none
    if cfg.can_gripper is not None:
        from drivers.can_gripper.driver import CanGripper  # python-can: only for a CAN gripper

        device = CanGripper.from_config(cfg.can_gripper, sim.can_gripper_overrides if sim else None)
        device.connect()
        stack.callback(device.close)
        log(f"CAN gripper on {cfg.can_gripper.interface}:{cfg.can_gripper.channel} connected")
    gripper = gripper_channel(device, on_error)
    stack.callback(gripper.close)
    return gripper


def build_and_run(loaded: LoadedConfig, args, stack: ExitStack, log: Callable[[str], None]) -> int:
    checked = preflight(loaded, args)  # every input, before anything starts (PreflightError: exit 2)
    cfg, instruction = checked.cfg, checked.instruction

    latch = open_estop(cfg, loaded.resolve, getattr(args, "estop_listen", None), stack, log)

    remote_client = None
    if cfg.policy.source == "remote":  # before anything starts: a policy that does not answer ends the run here
        remote_client = make_policy_client(loaded, cfg, None, None, None)
        stack.callback(remote_client.close)
        try:
            wait_for_policy(remote_client, cfg.policy.endpoint, cfg.policy.request_timeout_s,
                            getattr(args, "wait_for_policy", None), log)
        except PolicyNotAnswering as e:
            raise LaunchError(str(e)) from None

    sim = None
    if cfg.sim is not None:
        sim_args = ["--task", instruction]
        if cfg.policy.source == "remote" and not cfg.policy.endpoint.startswith(STREAM_POLICY_PREFIXES):
            # a scripted cogact-serve plans from the sim's privileged state: let the simulator reach it too (a zenoh
            # endpoint; over the stream transport a scripted server reaches the sim with its own --connect)
            sim_args += ["--zenoh-connect", cfg.policy.endpoint]
        sim = start_simulator(cfg, args.seed, sim_args, stack, log)
    zsession = open_transport(cfg, sim, stack)
    camera, first = start_camera(cfg, zsession, stack, log)

    t_base_cam = load_t_base_cam(loaded, cfg, first.camera_serial, lambda w: log(f"warning: {w}"))

    client = remote_client
    if client is None:
        client = make_policy_client(loaded, cfg, zsession, sim, t_base_cam, preloaded=checked.policy)
        stack.callback(client.close)

    taps: dict[str, Any] = {"recorder": None, "viewer": None}

    def make_taps(motion: MotionController, ensembler: Ensembler | None) -> SessionTap | None:
        """--record and --view: the recorder and / or the viewer, at the same hand-over points (runtime/viewer/tap.py)."""
        if args.record:
            taps["recorder"] = start_recorder(args, cfg, instruction, t_base_cam, motion, ensembler, stack)
        if getattr(args, "view", None) is not None or getattr(args, "view_save", None) is not None:
            try:
                taps["viewer"] = start_viewer(cfg, t_base_cam, motion.events, args.view, args.view_save, log)
            except ViewerError as e:
                raise LaunchError(str(e)) from None
            stack.callback(taps["viewer"].close)  # idempotent, like the recorder's
        return combine_taps(taps["recorder"], taps["viewer"])  # the recorder alone is attached as itself

    gripper_errors: list[Exception] = []
    parts = build_session_parts(
        cfg, camera=camera, client=client, instruction=instruction, t_base_cam=t_base_cam, make_taps=make_taps,
        connect_driver=lambda: connect_driver(cfg, sim, stack, log),
        make_gripper=lambda driver: session_gripper(cfg, driver, sim, stack, log, gripper_errors.append),
        estop_latch=latch, task_checker=sim_task_checker(zsession, sim) if sim else None, sim=sim, zenoh=zsession)
    motion, worker = parts.motion, parts.worker
    recorder, viewer = taps["recorder"], taps["viewer"]
    start_estop_sources(cfg, zsession, latch, stack, log)

    duration = args.duration if args.duration is not None else (cfg.sim.episode_s if cfg.sim is not None else None)
    session = ControlSession(parts, duration_s=duration, status=StatusPrinter(enabled=not args.no_status))

    if recorder is not None:  # a failing disk ends the run: brake, stop, summary (runtime/recorder.py)
        recorder.on_failure(lambda why: session.request_stop(why, ExitCode.RUNTIME_ERROR))

    stop_session_on_signals(session)
    log(f"running: {instruction!r} with policy {cfg.policy.source}, control {cfg.rates.control_hz:g} Hz, policy every {cfg.rates.policy_period_s:g} s")
    outcome = session.run()
    if recorder is not None:  # closed before the summary: the summary and the log hold the same events
        recorded = recorder.close()
        log(f"recorded: {recorded.describe()}")
        if recorded.error and outcome.code == ExitCode.TASK_DONE:  # asked for a recording and did not get all of it
            outcome.code, outcome.reason = ExitCode.RUNTIME_ERROR, f"{outcome.reason}, but {recorded.error}"
    if viewer is not None:  # after the recorder: the viewer's events include the recorder's last ones
        log(f"viewer: {viewer.close().describe()}")
    for e in gripper_errors[:3]:
        log(f"gripper error: {e}")
    print(format_summary(outcome, motion.events.events, worker.status()), file=sys.stderr)
    return int(outcome.code)


def run_session(loaded: LoadedConfig, args) -> int:
    def log(msg: str) -> None:
        print(f"cogact-run: {msg}", file=sys.stderr, flush=True)

    def body(stack: ExitStack) -> int:
        try:
            return build_and_run(loaded, args, stack, log)
        except ConfigError as e:  # runtime.preflight: a bad input, found before anything started
            log(f"error: {e}")
            return int(ExitCode.BAD_CONFIG)
        except (LaunchError, DriverError, SimLaunchError) as e:
            log(f"error: {e}")
            return int(ExitCode.RUNTIME_ERROR)
        except KeyboardInterrupt:
            log("interrupted during start-up; nothing was moving")
            return int(ExitCode.INTERRUPTED)

    dump_stacks_on_sigusr1()
    # the stack unwinds under a deadline: a teardown that hangs is reported and ends (runtime/teardown_deadline.py)
    return run_then_unwind(body, ExitCode.RUNTIME_ERROR, TeardownDeadline(log=log))
