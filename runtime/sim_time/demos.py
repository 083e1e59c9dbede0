"""`cogact-demos`: scripted-expert demonstrations recorded through the runtime on simulated time, for cogact-train.

    cogact-demos --robot realman_sim --out DIR [--episodes 100] [--seed 0] [--instructions all | "TEXT; TEXT"]
                 [--workers 2] [--max-seconds 45] [--latency-ms 50] [--image-size 224] [--no-randomize] [--append]
                 [--format npz | lerobot] [--learner small-model:FILE]

Episode i (i = 0 .. episodes-1) uses scene seed `seed + i` (the layout of 4 blocks, 2 plates, 2 cups and a basket)
and instruction i mod n of the list, so every instruction gets its share; `all` is every instruction the scenes
understand (sim_mocks/tasks.py): each block on each plate, each cup into the other, each block in the basket.
Each episode also varies lighting, the camera's pose and the hand-eye calibration (sim_mocks/randomize.py, from the
same seed; --no-randomize turns that off). The episode runs the full stack (runtime/sim_time/session.py): the
expert's chunks go through the ensembler, the motion core and every safety layer, and what is recorded is what the
runtime applied: one row per policy step, the ensembled 7-D action in the policy's action frame (the camera frame
through the believed hand-eye calibration, plus the gripper) and the observation image it came after
(runtime/sim_time/episode_writer.py).

Only successful episodes are kept (the simulator's task check, held for half a second), written as
DIR/episode_NNNN.npz by policy/episodes.py's save_episode (what `cogact-train --episodes DIR` reads), in the order
of i, so the same command writes the same files; with --format lerobot, as episodes of a LeRobotDataset v3.0 rooted
at DIR instead (policy/lerobot_format: the action, the camera as an H.264 video, the instruction as the task; what
`cogact-train --dataset DIR` and LeRobot read), each added as it arrives. DIR/demos.json lists every attempt (seed,
instruction, success, steps, simulated seconds, variation) and the expert's own success rate, overall and per
instruction, which is also printed. Episodes run in --workers processes at once, with a progress bar.

With --learner SPEC (a learned policy, as cogact-run's --policy takes it) the command collects DAgger data instead
(runtime/sim_time/expert_labels.py): the learned policy drives the arm, the scripted expert labels every step with
the action it would have taken from the same observation, and every episode is kept whatever the learner did (the
labels are the expert's); the success rate printed and logged is the learner's. cogact-train fine-tunes on these
episodes together with the expert's own.

With --dart SIGMA_CM the command collects DART data instead (runtime/sim_time/dart.py): the scripted expert drives
with bursts of noise added to its chunks' translation (SIGMA_CM: the per-axis standard deviation of a burst's shift,
centimetres per policy step), and every step is labelled with the expert's clean action for the state the noise led
to. Only the successful episodes are kept, as for the expert's own; the success rate printed is the noisy expert's.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import defaultdict
from pathlib import Path

from runtime import child_process
from runtime.contracts.exit_codes import ExitCode
from runtime.sim_time.cli import next_index
from runtime.sim_time.episode_options import (add_episode_options, episode_option_error, report_faults,
                                              select_instructions)


def _episode(job: dict) -> dict:
    """One attempt (runs in a worker process)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from runtime.config import load_robot_config  # pydantic and yaml: loaded in the worker
    from runtime.sim_time.episode_writer import EpisodeCollector  # torch (policy.episodes): loaded in the worker
    from runtime.sim_time.session import SimTimeOptions, SimTimeRun  # placo and zenoh: loaded in the worker
    from runtime.sim_time.dart import DartNoise  # light; with the session's imports, in the worker
    from sim_mocks.randomize import SceneVariation  # MuJoCo: loaded in the worker, after MUJOCO_GL is set

    variation = SceneVariation.sample(job["seed"]) if job["randomize"] else SceneVariation.none()
    learner = job.get("learner")
    dart = DartNoise(sigma_m=job["dart_cm"] / 100.0) if job.get("dart_cm") is not None else None
    # DAgger and DART: each step labelled with the expert's row for it, at the profile's policy period (the ensembler's)
    period = load_robot_config(job["robot"]).config.rates.policy_period_s if learner or dart else None
    collector = EpisodeCollector(job["instruction"], label_period_s=period)
    opts = SimTimeOptions(robot=job["robot"], instruction=job["instruction"], seed=job["seed"],
                          duration_s=job["max_seconds"], latency_s=job["latency_s"], policy=learner or "scripted",
                          width=job["size"], height=job["size"], recorder=collector, prepare_world=variation.apply,
                          expert_labels=learner is not None, whole_frame=job.get("whole_frame", False), dart=dart)
    t0 = time.perf_counter()
    with SimTimeRun(opts) as run:
        res = run.run()
        success = bool(res.outcome.task_success)
        row = {"index": job["index"], "seed": job["seed"], "instruction": job["instruction"], "success": success,
               "steps": len(collector), "sim_s": round(res.sim_s, 3), "wall_s": round(time.perf_counter() - t0, 2),
               "end": res.outcome.reason, "exit_code": int(res.outcome.code), "variation": variation.as_dict()}
        if run.dart_client is not None:
            noise = run.dart_client.process
            row["dart_perturbed_requests"] = [noise.perturbed, noise.requests]
        episode = None
        if (success or learner) and len(collector):
            episode = collector.episode({
                "robot": run.cfg.name, "seed": job["seed"], "action_frame": run.cfg.policy.action_frame,
                "rotation": run.cfg.policy.rotation, "action_period_s": run.cfg.rates.policy_period_s,
                "control_hz": run.cfg.rates.control_hz, "latency_s": run.latency_s, "sim_time": True,
                "source": (f"{learner} driving, scripted expert labels (cogact-demos --learner, DAgger)" if learner
                           else "scripted expert with noise driving, its clean labels (cogact-demos --dart, DART)"
                           if dart else "scripted expert through the runtime (cogact-demos)"),
                "dart": None if dart is None else dart.as_dict(),
                "learner_success": success if learner else None,
                "T_base_cam": None if run.t_base_cam is None else run.t_base_cam.tolist(),
                "T_base_cam_true": run.t_base_cam_true.tolist(), "variation": variation.as_dict(),
                "image_size": [job["size"], job["size"]]})
    return {"row": row, "episode": episode}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cogact-demos", description=__doc__.split("\n\n")[0])
    p.add_argument("--robot", default="realman_sim", help="sim profile: realman_sim or franka_sim")
    p.add_argument("--out", required=True, help="episode folder (what cogact-train --episodes reads)")
    p.add_argument("--episodes", type=int, default=100, help="attempts (only the successful ones are kept)")
    p.add_argument("--seed", type=int, default=0, help="scene seed of the first attempt; attempt i uses seed + i")
    p.add_argument("--instructions", default="all", help='"all" or instructions separated by ";"')
    add_episode_options(p)
    p.add_argument("--append", action="store_true", help="add to a folder that already holds episodes")
    p.add_argument("--format", choices=("npz", "lerobot"), default="npz",
                   help="episode_NNNN.npz files (default), or a LeRobotDataset v3.0 rooted at --out")
    p.add_argument("--learner", default=None, metavar="SPEC",
                   help="DAgger: this learned policy (small-model:FILE, checkpoint:DIR) drives and the expert labels "
                        "every step; every episode is kept")
    p.add_argument("--dart", type=float, default=None, metavar="SIGMA_CM",
                   help="DART: the expert drives with bursts of noise on its translation (per-axis sigma, cm per "
                        "policy step) and labels every step with its clean action; the successful episodes are kept")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from policy.episodes import save_episode  # torch (through policy.normalization): loaded after --help
    from runtime.config import ConfigError, load_robot_config  # fast start: pydantic and yaml load after --help

    def fail(msg: str) -> int:
        print(f"cogact-demos: {msg}", file=sys.stderr)
        return int(ExitCode.BAD_CONFIG)

    try:
        cfg = load_robot_config(args.robot).config
    except ConfigError as e:
        return fail(str(e))
    if cfg.sim is None:
        return fail(f"--robot {args.robot}: not a sim profile (no `sim:` section)")
    problem = episode_option_error(args)
    if problem:
        return fail(problem)
    if args.learner is not None:
        from runtime.app import LaunchError, resolve_policy_override  # the --policy parser; after the YAML check

        try:
            learner = resolve_policy_override(cfg, args.learner).policy
        except LaunchError as e:
            return fail(f"--learner: {e}")
        if learner.source == "scripted":
            return fail("--learner: the scripted expert labels the episodes; name a learned policy to drive them")
        if learner.source in ("small_model", "checkpoint") and not Path(learner.checkpoint).exists():
            return fail(f"--learner {args.learner}: {learner.checkpoint} does not exist")
    if args.dart is not None:
        if args.learner is not None:
            return fail("--dart and --learner: DART perturbs the expert, DAgger hands the arm to a learner; pick one")
        try:
            from runtime.sim_time.dart import DartNoise  # light; only for --dart

            DartNoise(sigma_m=args.dart / 100.0)
        except ValueError as e:
            return fail(f"--dart {args.dart}: {e}")
    try:
        instructions = select_instructions(args.instructions, cfg.sim.scene)
    except ValueError as e:
        return fail(str(e))
    out = Path(args.out)
    dataset = None
    if args.format == "lerobot":  # the dataset is opened (and checked) before any episode runs
        from policy.lerobot_format.live import open_dataset  # pyarrow: only for --format lerobot

        try:
            dataset = open_dataset(out, {"policy_period_s": cfg.rates.policy_period_s, "rotation": cfg.policy.rotation,
                                         "robot": cfg.name}, None)
        except (ValueError, OSError) as e:
            return fail(f"--out {out} (LeRobot dataset): {e}")
        first = dataset.num_episodes()
        shape = dataset.camera_shape()
        if shape is not None and shape != (args.image_size, args.image_size):
            return fail(f"--image-size {args.image_size}: the LeRobot dataset in {out} holds {shape[1]}x{shape[0]} "
                        "frames (one dataset has one camera size)")
        if first and not args.append:
            return fail(f"{out} already holds a LeRobot dataset of {first} episodes: pass --append (and another "
                        "--seed), or another --out")
    else:
        first = next_index(out)
        if first and not args.append:
            return fail(f"{out} already holds episodes (up to episode_{first - 1:04d}.npz): pass --append (and another "
                        "--seed), or another --out")

    from tqdm import tqdm

    jobs = [{"index": i, "seed": args.seed + i, "instruction": instructions[i % len(instructions)],
             "robot": args.robot, "max_seconds": args.max_seconds, "latency_s": args.latency_ms / 1e3,
             "size": args.image_size, "randomize": not args.no_randomize, "learner": args.learner,
             "whole_frame": args.whole_frame, "dart_cm": args.dart}
            for i in range(args.episodes)]
    print(f"cogact-demos: {args.episodes} attempts on {cfg.name} ({len(instructions)} instructions, seeds "
          f"{args.seed}..{args.seed + args.episodes - 1}, {args.workers} processes) -> {out}", file=sys.stderr)
    rows: list[dict] = []
    kept = 0
    t0 = time.perf_counter()
    sim_total = 0.0
    with child_process.worker_pool(args.workers) as pool, tqdm(total=len(jobs), unit="ep", dynamic_ncols=True) as bar:
        for res in pool.imap(_episode, jobs):
            row = res["row"]
            if res["episode"] is not None and dataset is not None:
                ep = res["episode"]
                done = dataset.write_episode(ep.actions, ep.instruction, ep.images, dict(ep.meta))
                row["lerobot_episode"] = None if done is None else done.index
                kept += 1
            elif res["episode"] is not None:
                path = save_episode(out, first + kept, res["episode"])
                row["file"] = path.name
                kept += 1
            rows.append(row)
            sim_total += row["sim_s"]
            bar.update(1)
            bar.set_postfix(kept=kept, success=f"{100 * sum(r['success'] for r in rows) / len(rows):.0f}%",
                            speed=f"{sim_total / (time.perf_counter() - t0):.1f}x")
    wall = time.perf_counter() - t0
    per: dict[str, list[bool]] = defaultdict(list)
    for r in rows:
        per[r["instruction"]].append(r["success"])
    summary = {
        "robot": cfg.name, "episodes": len(rows), "kept": kept, "learner": args.learner, "dart_sigma_cm": args.dart,
        "expert_success_rate": None if args.learner else kept / len(rows),
        "learner_success_rate": sum(r["success"] for r in rows) / len(rows) if args.learner else None,
        "per_instruction": {k: {"attempts": len(v), "successes": sum(v)} for k, v in per.items()},
        "seeds": [args.seed, args.seed + args.episodes - 1], "latency_ms": args.latency_ms,
        "image_size": args.image_size, "whole_frame": args.whole_frame, "randomize": not args.no_randomize,
        "simulated_s": round(sim_total, 1),
        "wall_s": round(wall, 1), "attempts": rows}
    out.mkdir(parents=True, exist_ok=True)
    log = out / ("demos.json" if not args.append else f"demos_{first:04d}.json")
    log.write_text(json.dumps(summary, indent=1))
    wins = sum(r["success"] for r in rows)
    who = (f"learner ({args.learner}, expert labels)" if args.learner
           else f"expert with DART noise (sigma {args.dart} cm per step, clean labels)" if args.dart is not None
           else "expert")
    print(f"{who} success: {wins}/{len(rows)} = {100 * wins / len(rows):.1f} % "
          f"({sim_total:.0f} simulated s in {wall:.0f} s wall = {sim_total / wall:.1f}x real time)", file=sys.stderr)
    for k, v in per.items():
        print(f"  {sum(v):3d}/{len(v):<3d} {k}", file=sys.stderr)
    report_faults(rows)
    print(f"kept {kept} episodes in {out}; attempts in {log}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
