"""`cogact-bench train`: training speed of the small model (end to end, backbone + DiT), fp32 against bf16 autocast.

    cogact-bench train [--image-size 128] [--batch-size 32] [--steps 6] [--warmup 2] [--repeats 4] [--threads N]

All runs train the same SmallPolicy (seed 0) on the same synthetic episodes (random 224 x 224 frames, smooth
actions, 3 instructions) through policy/train.py's TrainingRun, the step cogact-train runs: fp32 and bf16 with the
frame cache, and (unless --no-baseline) the path before it, fp32 with every batch's images framed and resized by
PIL in the step and the default (flash) attention kernel. The timed steps alternate between the runs (so all see
the same machine load); samples/s = batch / median step time.
The load average is printed before and after: on a shared machine compare only figures of the same run.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


BASELINE = "fp32, PIL per step"


def synthetic_episodes(folder: Path, episodes: int = 3, length: int = 40, size: int = 224, seed: int = 0) -> Path:
    from policy.episodes import Episode, save_episode  # torch (through policy.normalization): loaded after --help

    rng = np.random.default_rng(seed)
    for i in range(episodes):
        t = np.arange(length)[:, None]
        motion = 0.01 * rng.normal(size=(1, 6)) * np.sin(0.2 * t + i)
        gripper = (t < length // 2).astype(np.float64)
        images = rng.integers(0, 255, (length, size, size, 3), dtype=np.uint8)
        save_episode(folder, i, Episode(np.concatenate([motion, gripper], 1),
                                        f"put the block {i} on the plate", images=images), compress=False)
    return folder


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cogact-bench train", description=__doc__.split("\n\n")[0])
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--repeats", type=int, default=4, help="repeated diffusion steps per example (cogact-train's)")
    p.add_argument("--steps", type=int, default=6, help="timed steps per precision")
    p.add_argument("--warmup", type=int, default=2, help="untimed steps per precision first")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--no-baseline", action="store_true", help="skip the per-step image decoding baseline")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import torch

    from policy.cpu_precision import bf16_support  # torch: loaded after --help
    from policy.small_backbone import SmallPolicyConfig, build_small_policy  # torch and PIL: likewise
    from policy.train import TrainConfig, TrainingRun  # torch: likewise

    for name in ("image_size", "batch_size", "steps", "repeats"):
        if getattr(args, name) < 1:
            print(f"cogact-bench train: --{name.replace('_', '-')} must be >= 1", file=sys.stderr)
            return 2
    ok, why = bf16_support()
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="cogact-bench-train-") as tmp:
        data = synthetic_episodes(Path(tmp) / "episodes")
        runs = {}
        variants = [("fp32", "fp32", True), ("bf16", "bf16", True)]
        if not args.no_baseline:
            variants.insert(0, (BASELINE, "fp32", False))
        for n, (name, precision, cached) in enumerate(variants):
            policy = build_small_policy(seed=0, statistics={}, config=SmallPolicyConfig(image_size=args.image_size))
            cfg = TrainConfig(episodes=data, output=Path(tmp) / f"run{n}", steps=1, batch_size=args.batch_size,
                              repeated_diffusion_steps=args.repeats, lr=1e-4, full_finetune=True,
                              precision=precision, threads=args.threads, seed=0, frame_cache=cached,
                              math_attention=cached)
            runs[name] = TrainingRun(cfg, vla=policy)
        try:
            for run in runs.values():
                for _ in range(args.warmup):
                    run.step()
            times: dict[str, list[float]] = {k: [] for k in runs}
            for _ in range(args.steps):
                for k, run in runs.items():
                    t0 = time.perf_counter()
                    run.step()
                    times[k].append(time.perf_counter() - t0)
        finally:
            for run in runs.values():
                run.close()
    load1 = os.getloadavg()
    print(f"small model end-to-end training step, {args.image_size}x{args.image_size}, batch {args.batch_size}, "
          f"{args.repeats} diffusion repeats, {torch.get_num_threads()} torch threads, {os.cpu_count()} CPUs")
    print(f"bf16: {why}{'' if ok else ' (measured anyway; cogact-train --precision auto would use fp32)'}")
    print(f"load average (1/5/15 min): before {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}, "
          f"after {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}")
    rate = {}
    width = max(len(k) for k in times)
    for k, ts in times.items():
        med = statistics.median(ts)
        rate[k] = args.batch_size / med
        print(f"  {k:<{width}}: median step {1e3 * med:7.1f} ms (min {1e3 * min(ts):.1f}, max {1e3 * max(ts):.1f}, "
              f"{len(ts)} steps) = {rate[k]:6.1f} samples/s")
    print(f"  speed-up bf16 / fp32: {rate['bf16'] / rate['fp32']:.2f}x (medians; on the fastest steps, the least "
          f"disturbed by other load: {min(times['fp32']) / min(times['bf16']):.2f}x)")
    if BASELINE in rate:
        print(f"  speed-up bf16 + frame cache / {BASELINE}: {rate['bf16'] / rate[BASELINE]:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
