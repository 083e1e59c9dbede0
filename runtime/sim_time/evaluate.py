"""`cogact-eval`: success rates of a policy on held-out layouts in simulated time, per instruction and ensemble.

    cogact-eval --robot realman_sim [--instructions all | "TEXT; TEXT"] [--episodes 20]
                [--ensembles adaptive,temporal,chunking,none] [--seeds 100000 | 100000-100019 | 5,9,12]
                [--policy small-model:FILE | scripted] [--workers 2] [--out DIR] [--max-seconds 45]
                [--latency-ms MS (default: measured)] [--image-size 224] [--no-randomize]
                [--cfg-scale S] [--ddim-steps N] [--real-time]

Every (instruction, ensemble) pair runs the same --episodes layouts: episode j uses scene seed j of --seeds (a
start S means S, S+1, ...), so the ensembles are compared on identical scenes (a paired comparison). The default
start, 100000, lies far above the seeds cogact-demos records from (0 + attempts), so the layouts are held out from
training; pass other seeds if your demonstrations used those. Each episode also varies lighting, camera pose and
hand-eye calibration from its seed (sim_mocks/randomize.py, as cogact-demos does; --no-randomize turns it off).

Each episode is a full simulated-time session (runtime/sim_time/session.py: the ensembler, the motion core and every
safety layer, the policy's latency simulated) with the ensemble kind switched per run (policy.ensemble.kind); it
succeeds when the simulator's task check holds (sim_mocks/tasks.py). Episodes run in --workers processes
(runtime.child_process.worker_pool), with a progress bar.

--real-time runs each attempt as a real-time cogact-run through the vendor protocol instead, one at a time
(runtime/sim_time/real_time_eval.py): what simulated time cannot show, at the price of wall-clock time.

Printed: the success table (rows: instructions and their pool "all", columns: ensembles) with 95 % Wilson
intervals (runtime/sim_time/eval_report.py). Written to --out: eval.csv (one line per cell), eval.png (bar chart
with the intervals), eval.json (the settings and every attempt).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from runtime import child_process
from runtime.contracts.exit_codes import ExitCode
from runtime.sim_time.episode_options import (add_episode_options, episode_option_error, report_faults,
                                              select_instructions)
from runtime.sim_time.eval_report import (format_endings, format_progress, format_table, tabulate, write_bar_chart,
                                          write_csv)

ENSEMBLES = ("adaptive", "temporal", "chunking", "none")
HELD_OUT_SEED = 100_000


def parse_seeds(text: str, count: int) -> list[int]:
    """'S' -> S .. S+count-1; 'A-B' -> A .. B; 'a,b,c' -> those. Needs at least `count` seeds (uses the first)."""
    t = text.strip()
    try:
        if "," in t:
            seeds = [int(s) for s in t.split(",") if s.strip()]
        elif "-" in t:
            a, b = t.split("-", 1)
            seeds = list(range(int(a), int(b) + 1))
        else:
            seeds = list(range(int(t), int(t) + count))
    except ValueError:
        raise ValueError(f"--seeds {text!r}: expected a start (100000), a range (100000-100019) or a list "
                         "(5,9,12)") from None
    if any(s < 0 for s in seeds):
        raise ValueError(f"--seeds {text!r}: seeds must be >= 0")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds {text!r}: a seed is repeated")
    if len(seeds) < count:
        raise ValueError(f"--seeds {text!r} gives {len(seeds)} seeds for --episodes {count}")
    return seeds[:count]


def parse_ensembles(text: str) -> list[str]:
    kinds = [k.strip() for k in text.split(",") if k.strip()]
    bad = [k for k in kinds if k not in ENSEMBLES]
    if bad or not kinds:
        raise ValueError(f"--ensembles {text!r}: each must be one of {', '.join(ENSEMBLES)}")
    if len(set(kinds)) != len(kinds):
        raise ValueError(f"--ensembles {text!r}: an ensemble is repeated")
    return kinds


def _attempt(job: dict) -> dict:
    """One evaluation episode (runs in a worker process)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    from runtime.sim_time.session import SimTimeOptions, SimTimeRun  # placo and zenoh: loaded in the worker
    from sim_mocks.randomize import SceneVariation  # MuJoCo: loaded in the worker, after MUJOCO_GL is set

    torch.set_num_threads(job["threads"])  # the workers share the cores
    variation = SceneVariation.sample(job["seed"]) if job["randomize"] else SceneVariation.none()
    opts = SimTimeOptions(robot=job["robot"], instruction=job["instruction"], seed=job["seed"],
                          duration_s=job["max_seconds"], latency_s=job["latency_s"], policy=job["policy"],
                          ensemble=job["ensemble"], precision=job["precision"],
                          cfg_scale=job.get("cfg_scale"), ddim_steps=job.get("ddim_steps"),
                          width=job["size"], height=job["size"],
                          prepare_world=variation.apply, whole_frame=job.get("whole_frame", False))
    t0 = time.perf_counter()
    with SimTimeRun(opts) as run:
        res = run.run()
    return {"instruction": job["instruction"], "ensemble": job["ensemble"], "seed": job["seed"],
            "success": bool(res.outcome.task_success), "end": res.outcome.reason,
            "exit_code": int(res.outcome.code), "sim_s": round(res.sim_s, 3),
            "wall_s": round(time.perf_counter() - t0, 2), "digest": res.digest[:16], **res.progress}


def cells_json(cells) -> list[dict]:
    """eval.json's "cells": one object per (instruction, ensemble) with its count and 95 % Wilson interval."""
    return [{"instruction": c.instruction, "ensemble": c.ensemble, "episodes": c.episodes, "successes": c.successes,
             "ci95": list(c.ci)} for c in cells]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cogact-eval", description=__doc__.split("\n\n")[0])
    p.add_argument("--robot", required=True, help="sim profile: realman_sim or franka_sim")
    p.add_argument("--instructions", default="put the red block on the blue plate",
                   help='"all" (every instruction the scene understands) or instructions separated by ";"')
    p.add_argument("--episodes", type=int, default=20, help="layouts per instruction and ensemble")
    p.add_argument("--ensembles", default=None,
                   help=f"comma list of {', '.join(ENSEMBLES)} (default adaptive,temporal,chunking; with --real-time "
                        "the robot YAML's)")
    p.add_argument("--seeds", default=str(HELD_OUT_SEED), help="held-out scene seeds: START, A-B or a,b,c")
    p.add_argument("--policy", default=None,
                   help="small-model:FILE | scripted | checkpoint:DIR (default: the robot YAML's policy)")
    p.add_argument("--precision", choices=("fp32", "bf16", "auto"), default=None,
                   help="override of the YAML's policy.precision (policy/inference_precision.py)")
    p.add_argument("--cfg-scale", type=float, default=None, metavar="S",
                   help="override of the YAML's policy.cfg_scale: classifier-free guidance, on iff > 1")
    p.add_argument("--ddim-steps", type=int, default=None, metavar="N", help="override of the YAML's policy.ddim_steps")
    p.add_argument("--out", default=None, help="folder for eval.csv / eval.png / eval.json (default runs/eval-ROBOT)")
    p.add_argument("--real-time", action="store_true",
                   help="each attempt a real-time cogact-run through the vendor protocol, one at a time "
                        "(runtime/sim_time/real_time_eval.py): the YAML's ensemble, no scene randomization, the "
                        "policy's own latency")
    add_episode_options(p)
    p.set_defaults(latency_ms=None)
    for action in p._actions:
        if action.dest == "latency_ms":
            action.help = ("simulated policy latency per chunk (default: the policy's own, measured once before the "
                           "episodes on a rendered frame with the workers' thread count, then fixed for every episode)")
    return p


def measure_policy_latency(robot: str, policy: str | None, instruction: str, seed: int, size: int,
                           threads: int, precision: str | None = None,
                           sampler: dict | None = None) -> tuple[float, float | None]:
    """(latency to simulate in s, measured median in s): the policy's own wall time
    per chunk on the first frame of one layout, as a worker computes it (`threads` torch threads), rounded up to
    1 ms (runtime/sim_time/latency.py: measure_latency). One number for the whole evaluation, so every episode is
    reproducible from its seed and the printed latency."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    from runtime.sim_time.session import SimTimeOptions, SimTimeRun  # placo and zenoh: loaded once an episode is built

    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        opts = SimTimeOptions(robot=robot, instruction=instruction, seed=seed, latency_s=None, policy=policy,
                              precision=precision, width=size, height=size, **(sampler or {}))
        with SimTimeRun(opts) as run:
            run.build()
            return run.latency_s, run.measured_latency_s
    finally:
        torch.set_num_threads(previous)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from runtime.app import LaunchError, resolve_policy_override  # fast start: placo and zenoh load after --help
    from runtime.config import ConfigError, load_robot_config  # fast start: pydantic and yaml load after --help

    def fail(msg: str) -> int:
        print(f"cogact-eval: {msg}", file=sys.stderr)
        return int(ExitCode.BAD_CONFIG)

    try:
        loaded = load_robot_config(args.robot)
        cfg = resolve_policy_override(loaded.config, args.policy)
    except (ConfigError, LaunchError) as e:
        return fail(str(e))
    if cfg.sim is None:
        return fail(f"--robot {args.robot}: not a sim profile (no `sim:` section)")
    problem = episode_option_error(args)
    if problem:
        return fail(problem)
    pol = cfg.policy
    if pol.source in ("small_model", "checkpoint") and pol.checkpoint and not loaded.resolve(pol.checkpoint).exists():
        where = "--policy" if args.policy else f"{loaded.path}: policy.checkpoint"
        return fail(f"{where}: {loaded.resolve(pol.checkpoint)} does not exist")
    if args.real_time:
        given = [a for a, v in (("--latency-ms", args.latency_ms), ("--cfg-scale", args.cfg_scale),
                                ("--ddim-steps", args.ddim_steps)) if v is not None]
        if given:
            return fail(f"--real-time: {', '.join(given)} set what a simulated-time episode simulates; a real-time "
                        "attempt runs the robot YAML's policy settings with the policy's own latency")
        if args.ensembles is not None and args.ensembles.strip() != pol.ensemble.kind:
            return fail(f"--real-time runs the robot YAML's ensemble ({pol.ensemble.kind}); --ensembles "
                        f"{args.ensembles!r} needs simulated time")
    try:
        default_ensembles = pol.ensemble.kind if args.real_time else "adaptive,temporal,chunking"
        ensembles = parse_ensembles(args.ensembles or default_ensembles)
        seeds = parse_seeds(args.seeds, args.episodes)
    except ValueError as e:
        return fail(str(e))
    try:
        instructions = select_instructions(args.instructions, cfg.sim.scene)
    except ValueError as e:
        return fail(str(e))
    if len(set(instructions)) != len(instructions):
        return fail("--instructions: an instruction is repeated")
    sampler = {k: v for k, v in (("cfg_scale", args.cfg_scale), ("ddim_steps", args.ddim_steps)) if v is not None}
    if sampler:
        if pol.source == "scripted":
            return fail("--cfg-scale / --ddim-steps set a diffusion model's sampler; the scripted policy samples nothing")
        try:
            from runtime.sim_time.session import SimTimeOptions, SimTimeRun  # placo and zenoh: only for these checks

            SimTimeRun(SimTimeOptions(robot=args.robot, policy=args.policy, **sampler))  # checks them, builds nothing
        except LaunchError as e:
            return fail(f"--{str(e).replace('_', '-', 1)}")
    out = Path(args.out) if args.out else Path("runs") / f"eval-{cfg.name}"
    out.mkdir(parents=True, exist_ok=True)

    if args.real_time:
        return _real_time(args, cfg, instructions, ensembles[0], seeds, out)

    from tqdm import tqdm

    n_jobs = len(seeds) * len(instructions) * len(ensembles)
    threads = max(1, len(os.sched_getaffinity(0)) // min(args.workers, n_jobs))  # torch threads per worker
    if args.latency_ms is None:
        latency_s, measured = measure_policy_latency(args.robot, args.policy, instructions[0], seeds[0],
                                                     args.image_size, threads, args.precision, sampler)
        args.latency_ms = latency_s * 1e3
        print(f"cogact-eval: simulated policy latency {args.latency_ms:.0f} ms (measured median "
              f"{(measured or 0.0) * 1e3:.1f} ms per chunk, {threads} torch threads)", file=sys.stderr)
    jobs = [{"instruction": ins, "ensemble": ens, "seed": seed, "robot": args.robot, "policy": args.policy,
             "max_seconds": args.max_seconds, "latency_s": args.latency_ms / 1e3, "size": args.image_size,
             "randomize": not args.no_randomize, "precision": args.precision,
             "threads": threads, "whole_frame": args.whole_frame, **sampler}
            for seed in seeds for ins in instructions for ens in ensembles]
    policy_name = (args.policy or f"{pol.source} (robot YAML)") + (f", {args.precision}" if args.precision else "")
    policy_name += "".join(f", {k.replace('_', ' ')} {v:g}" for k, v in sampler.items())
    print(f"cogact-eval: {len(jobs)} episodes on {cfg.name}, policy {policy_name}: {len(instructions)} instructions x "
          f"{len(ensembles)} ensembles x {args.episodes} layouts (seeds {seeds[0]}..{seeds[-1]}), "
          f"{args.workers} processes -> {out}", file=sys.stderr)
    rows: list[dict] = []
    t0 = time.perf_counter()
    sim_total = 0.0
    with child_process.worker_pool(args.workers) as pool, tqdm(total=len(jobs), unit="ep", dynamic_ncols=True) as bar:
        for row in pool.imap(_attempt, jobs):
            rows.append(row)
            sim_total += row["sim_s"]
            bar.update(1)
            bar.set_postfix(success=f"{100 * sum(r['success'] for r in rows) / len(rows):.0f}%",
                            speed=f"{sim_total / (time.perf_counter() - t0):.1f}x")
    wall = time.perf_counter() - t0
    cells = tabulate(rows, instructions, ensembles)
    table = format_table(cells, instructions, ensembles)
    title = f"{cfg.name}, policy {policy_name}, {args.episodes} held-out layouts per cell"
    csv_path = write_csv(cells, out / "eval.csv")
    (out / "eval.json").write_text(json.dumps({
        "robot": cfg.name, "policy": policy_name, "instructions": instructions, "ensembles": ensembles,
        "seeds": seeds, "episodes_per_cell": args.episodes, "latency_ms": args.latency_ms,
        "image_size": args.image_size, "whole_frame": args.whole_frame, "randomize": not args.no_randomize,
        "max_seconds": args.max_seconds, "cfg_scale": sampler.get("cfg_scale", pol.cfg_scale),
        "ddim_steps": sampler.get("ddim_steps", pol.ddim_steps),
        "simulated_s": round(sim_total, 1), "wall_s": round(wall, 1),
        "cells": cells_json(cells),
        "attempts": rows}, indent=1))
    print(f"success on {title} (95 % Wilson intervals):")
    print(table)
    print("how far the attempts got (runtime/sim_time/task_progress.py):")
    print(format_progress(rows, instructions, ensembles))
    print("where the unfinished attempts ended (the task checker's first failing check, sim_mocks/tasks.py):")
    print(format_endings(rows, ensembles))
    print(f"{sim_total:.0f} simulated s in {wall:.0f} s wall ({sim_total / wall:.1f}x real time)")
    report_faults(rows)
    png_path = write_bar_chart(cells, instructions, ensembles, out / "eval.png", title)  # last: the table is out
    print(f"written: {csv_path}, {png_path}, {out / 'eval.json'}")
    return 0


def _real_time(args: argparse.Namespace, cfg, instructions: list[str], ensemble: str, seeds: list[int],
               out: Path) -> int:
    """--real-time: every (layout, instruction) as one real-time cogact-run, in order (real_time_eval.py)."""
    from tqdm import tqdm

    from runtime.sim_time.real_time_eval import format_real_time_figures, run_attempts  # only with --real-time

    jobs = [{"instruction": ins, "ensemble": ensemble, "seed": seed, "robot": args.robot, "policy": args.policy,
             "precision": args.precision, "max_seconds": args.max_seconds}
            for seed in seeds for ins in instructions]
    policy_name = (args.policy or f"{cfg.policy.source} (robot YAML)") + (f", {args.precision}" if args.precision else "")
    print(f"cogact-eval: {len(jobs)} real-time attempts on {cfg.name}, policy {policy_name}, ensemble {ensemble}: "
          f"{len(instructions)} instructions x {args.episodes} layouts (seeds {seeds[0]}..{seeds[-1]}), one at a "
          f"time, up to {args.max_seconds:g} s each -> {out}", file=sys.stderr)
    t0 = time.perf_counter()
    done: list[dict] = []
    with tqdm(total=len(jobs), unit="attempt", dynamic_ncols=True) as bar:
        def on_row(row: dict) -> None:
            done.append(row)
            bar.update(1)
            bar.set_postfix(success=f"{sum(r['success'] for r in done)}/{len(done)}")

        rows = run_attempts(jobs, on_row)
    wall = time.perf_counter() - t0
    cells = tabulate(rows, instructions, [ensemble])
    title = f"{cfg.name} in real time, policy {policy_name}, {args.episodes} held-out layouts per cell"
    csv_path = write_csv(cells, out / "eval.csv")
    (out / "eval.json").write_text(json.dumps({
        "robot": cfg.name, "real_time": True, "policy": policy_name, "instructions": instructions,
        "ensembles": [ensemble], "seeds": seeds, "episodes_per_cell": args.episodes, "randomize": False,
        "max_seconds": args.max_seconds, "wall_s": round(wall, 1),
        "cells": cells_json(cells),
        "attempts": rows}, indent=1))
    print(f"success on {title} (95 % Wilson intervals):")
    print(format_table(cells, instructions, [ensemble]))
    print(format_real_time_figures(rows))
    faults = [r for r in rows if "fault" in r]
    if faults:
        print(f"{len(faults)} attempts ended in a fault (counted as failures); see eval.json", file=sys.stderr)
    png_path = write_bar_chart(cells, instructions, [ensemble], out / "eval.png", title)
    print(f"{len(rows)} attempts in {wall:.0f} s wall; written: {csv_path}, {png_path}, {out / 'eval.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
