"""`cogact-run --robot NAME|PATH --instruction TEXT [--policy ...] [--duration S] [--record DIR
[--record-format npz|lerobot|both]] [--view [URL]] [--view-save FILE.rrd]`."""

from __future__ import annotations

import argparse
import sys

from runtime.child_process import watch_lifeline
from runtime.config import ConfigError, load_robot_config
from runtime.contracts.exit_codes import ExitCode
from runtime.policy_probe import wait_seconds
from runtime.sim_time.cli import run_sim_time


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cogact-run", description="Run CogACT on a robot (or its simulation) with the safety stack.")
    p.add_argument("--robot", default="franka_sim", help="shipped robot name (franka_sim, realman_sim, franka, realman) or a YAML path")
    p.add_argument("--instruction", default=None, help="task instruction (default: the YAML's policy.instruction)")
    p.add_argument("--policy", default=None, help="override policy source: scripted | small-model:FILE | checkpoint:DIR | tcp/HOST:PORT (remote cogact-serve)")
    p.add_argument("--precision", choices=("fp32", "bf16", "auto"), default=None,
                   help="override policy.precision of an in-process model (policy/inference_precision.py)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: until the task is done, or Ctrl-C; a sim profile's sim.episode_s)")
    p.add_argument("--record", default=None, help="write an episode log to this folder")
    p.add_argument("--record-format", choices=("npz", "lerobot", "both"), default="npz",
                   help="the training episode --record adds at a clean close: npz (episode_XXXX.npz, default), lerobot "
                        "(an episode of the LeRobotDataset v3.0 rooted at the folder), or both")
    p.add_argument("--view", nargs="?", const="spawn", default=None, metavar="URL",
                   help="stream the run to the rerun viewer (the view extra): spawned here, or the one at URL "
                        "(rerun+http://HOST:9876/proxy)")
    p.add_argument("--view-save", default=None, metavar="FILE.rrd",
                   help="write the viewer's stream to this file (open it with `rerun FILE.rrd`)")
    p.add_argument("--seed", type=int, default=None, help="sim scene seed (sim profiles)")
    p.add_argument("--no-status", action="store_true", help="no live status line")
    p.add_argument("--estop-listen", action="append", default=None, metavar="ENDPOINT",
                   help="zenoh endpoint for e-stop publishers instead of the YAML's estop.listen "
                        "(default tcp/127.0.0.1:7448); repeatable")
    p.add_argument("--wait-for-policy", type=wait_seconds, default=None, metavar="S",
                   help="remote policy: wait up to S s for the server to answer (default: a few seconds, then exit 1)")
    p.add_argument("--sim-time", action="store_true", help="sim profiles: run on simulated time, in process, lock-step and faster than real time (runtime/sim_time); --duration is then simulated seconds")
    p.add_argument("--latency-ms", type=float, default=None, help="--sim-time: simulated policy latency (default: the policy's measured one)")
    p.add_argument("--image-size", type=int, default=None, help="--sim-time: camera image size in pixels (square, default 224)")
    return p


def _record_format_problem(args: argparse.Namespace, cfg) -> str | None:
    """--record-format lerobot / both: needs --record, a real-time session, and a folder whose dataset (if any)
    this robot's episodes fit; the session's recorder then writes it (runtime/recorder.py, training_format)."""
    if not args.record:
        return f"--record-format {args.record_format} needs --record DIR"
    if args.sim_time:
        return (f"--record-format {args.record_format} is for real-time sessions; for simulated time use "
                "`cogact-demos --format lerobot`")
    from policy.lerobot_format.live import check_dataset_folder  # pyarrow: only for --record-format lerobot / both

    try:
        check_dataset_folder(args.record, {"policy_period_s": cfg.rates.policy_period_s,
                                           "rotation": cfg.policy.rotation, "robot": cfg.name},
                             len(cfg.velocity_limits()))
    except (ValueError, OSError) as e:
        return f"--record {args.record} (LeRobot dataset): {e}"
    return None


def main(argv: list[str] | None = None) -> int:
    watch_lifeline()  # when a test or a supervisor started this process: die with it
    args = build_parser().parse_args(argv)
    try:
        loaded = load_robot_config(args.robot)
    except ConfigError as e:
        print(f"cogact-run: {e}", file=sys.stderr)
        return ExitCode.BAD_CONFIG
    if args.record:  # before anything starts: a folder that cannot take the recording is refused
        from runtime.recorder import RecordFolderError, check_record_folder  # torch: only for --record

        try:
            check_record_folder(args.record)
        except RecordFolderError as e:
            print(f"cogact-run: {e}", file=sys.stderr)
            return ExitCode.BAD_CONFIG
    if args.record_format != "npz":
        problem = _record_format_problem(args, loaded.config)
        if problem:
            print(f"cogact-run: {problem}", file=sys.stderr)
            return ExitCode.BAD_CONFIG
    if args.view is not None or args.view_save is not None:  # before anything starts, like --record
        # fast start: the viewer's module (with runtime.motion.frames) loads only with --view / --view-save
        from runtime.viewer.rerun_log import ViewerError, check_view_options

        try:
            check_view_options(args.view, args.view_save, args.sim_time)
        except ViewerError as e:
            print(f"cogact-run: {e}", file=sys.stderr)
            return ExitCode.BAD_CONFIG
    if args.sim_time:
        return int(run_sim_time(args))
    try:
        # placo and pinocchio: the motion core loads after the YAML and the options are checked
        from runtime.app import run_session
    except ModuleNotFoundError as e:
        if e.name == "runtime.app":
            print("cogact-run: the runtime is not built yet", file=sys.stderr)
            return ExitCode.RUNTIME_ERROR
        raise
    return int(run_session(loaded, args))


if __name__ == "__main__":
    sys.exit(main())
