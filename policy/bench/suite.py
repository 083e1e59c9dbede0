"""`cogact-bench policy`: action-chunk latency of the DiT sampler, fast versus the reference-style loop.

For each action-module size (random weights, fixed seed, batch 1, DDIM 10, CFG 1.5 unless told otherwise) both
samplers run from the SAME initial noise, alternating one call each so that both see the same machine load;
it prints median and p99 ms per chunk, the ratio of the medians (reference / fast), the largest absolute
difference between the two outputs, and the median process CPU time per chunk (on a shared machine the CPU time
moves less with other load than wall time does; with OpenMP spinning it over-counts at > 1 thread). Then, if `policy.small_backbone` is importable, the end-to-end ms per chunk
of the small CPU policy (image + instruction -> unnormalized chunk), split into cognition and action parts.

    cogact-bench policy [--models DiT-S,DiT-B,DiT-L] [--repeats 15] [--threads N] [--device cpu|cuda]
                        [--precision bf16]     (a second table: bf16 against fp32, policy/bench/precision.py)
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from policy.action_model import ActionModel
from policy.reference_sampler import reference_sample


def _percentiles(samples_s: list[float]) -> tuple[float, float]:
    ms = np.asarray(samples_s) * 1e3
    return float(np.median(ms)), float(np.percentile(ms, 99))


def _timed(fn: Callable[[], Any], device: torch.device) -> tuple[float, Any]:
    wall, _, out = _timed_cpu(fn, device)
    return wall, out


def _timed_cpu(fn: Callable[[], Any], device: torch.device) -> tuple[float, float, Any]:
    """(wall seconds, process CPU seconds summed over threads, result)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    c0, t0 = time.process_time(), time.perf_counter()
    out = fn()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return time.perf_counter() - t0, time.process_time() - c0, out


def bench_model(model_type: str, repeats: int, warmup: int, device: torch.device, cfg_scale: float,
                ddim_steps: int, seed: int) -> dict[str, Any]:
    torch.manual_seed(seed)
    model = ActionModel(model_type).to(device).eval()
    with torch.no_grad():  # the released init zeroes the output layer; give it weights so outputs are not 0
        torch.nn.init.normal_(model.net.final_layer.linear.weight, std=0.02)
    gen = torch.Generator().manual_seed(seed)
    cognition = torch.randn(1, 1, model.token_size, generator=gen).to(device)
    noise = torch.randn(1, model.chunk_length, model.in_channels, generator=gen).to(device)

    def ref() -> torch.Tensor:
        return reference_sample(model.net, cognition, noise, cfg_scale=cfg_scale, ddim_steps=ddim_steps)

    def fast() -> torch.Tensor:
        return model.sample(cognition, cfg_scale=cfg_scale, ddim_steps=ddim_steps, noise=noise)

    for _ in range(warmup):
        ref()
        fast()
    t_ref, t_fast, c_ref, c_fast = [], [], [], []
    max_diff = 0.0
    for _ in range(repeats):
        dt, dc, a = _timed_cpu(ref, device)
        t_ref.append(dt)
        c_ref.append(dc)
        dt, dc, b = _timed_cpu(fast, device)
        t_fast.append(dt)
        c_fast.append(dc)
        max_diff = max(max_diff, float((a - b).abs().max()))
    ref_med, ref_p99 = _percentiles(t_ref)
    fast_med, fast_p99 = _percentiles(t_fast)
    ref_cpu, fast_cpu = _percentiles(c_ref)[0], _percentiles(c_fast)[0]
    return {
        "model": model_type, "params_m": round(sum(p.numel() for p in model.parameters()) / 1e6, 1),
        "reference_median_ms": ref_med, "reference_p99_ms": ref_p99,
        "fast_median_ms": fast_med, "fast_p99_ms": fast_p99,
        "ratio": ref_med / fast_med, "max_abs_diff": max_diff, "repeats": repeats,
        "reference_cpu_median_ms": ref_cpu, "fast_cpu_median_ms": fast_cpu, "cpu_ratio": ref_cpu / max(fast_cpu, 1e-9),
    }


def _release_columns(name: str, r: dict[str, Any], ddim_steps: int, bw: float, cpu: bool) -> str:
    if not cpu:
        return ""
    quoted = RELEASE_SAMPLER_MS.get(name) if ddim_steps == 10 else None
    floor = weight_stream_floor_ms(name, ddim_steps, bw)
    r["weight_stream_floor_ms"] = floor
    if quoted is None:
        return f"  {'-':>8}{'-':>9}  {floor:>7.1f}"
    r["release_quoted_ms"], r["release_ratio"] = quoted, quoted / r["fast_median_ms"]
    return f"  {quoted:>8.0f}{quoted / r['fast_median_ms']:>8.2f}x  {floor:>7.1f}"


SHIPPED_SMALL_MODEL = Path(__file__).resolve().parents[1] / "weights" / "cogact_small_sim.pt"


def bench_small_backbone(repeats: int, warmup: int, device: torch.device, seed: int,
                         model_file: Path | None = None) -> dict[str, Any] | str:
    try:
        small = importlib.import_module("policy.small_backbone")
    except ModuleNotFoundError as e:
        if e.name == "policy.small_backbone":
            return "not available (policy/small_backbone.py is not built)"
        raise
    build = getattr(small, "build_small_policy", None)
    if build is None:
        return "not available (policy.small_backbone has no build_small_policy())"
    policy = small.load_small_policy(model_file, device=device) if model_file is not None else build(seed=seed)
    policy.to(device)
    image = np.random.default_rng(seed).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    instruction = "put the red block on the plate"
    for _ in range(warmup):
        policy.predict_action(image, instruction, seed=seed)
    total, cog = [], []
    for _ in range(repeats):
        dt, _ = _timed(lambda: policy.predict_action(image, instruction, seed=seed), device)
        total.append(dt)
        dt, _ = _timed(lambda: policy.cognition([image], [instruction]), device)
        cog.append(dt)
    t_med, t_p99 = _percentiles(total)
    c_med, c_p99 = _percentiles(cog)
    return {"model": getattr(policy, "model_id", "small"), "end_to_end_median_ms": t_med, "end_to_end_p99_ms": t_p99,
            "cognition_median_ms": c_med, "cognition_p99_ms": c_p99,
            "params_m": round(sum(p.numel() for p in policy.parameters()) / 1e6, 1)}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cogact-bench policy", description="DiT chunk latency: fast vs reference sampler")
    p.add_argument("--models", default="DiT-S,DiT-B,DiT-L", help="comma-separated action-module sizes")
    p.add_argument("--repeats", type=int, default=15, help="timed calls per sampler and model")
    p.add_argument("--warmup", type=int, default=2, help="untimed calls first (weight packing, caches)")
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's choice)")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--cfg-scale", type=float, default=1.5)
    p.add_argument("--ddim-steps", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-small", action="store_true", help="skip the small-backbone end-to-end figure")
    p.add_argument("--small-model", type=Path, default=None,
                   help="time this small_policy.pt (default: the shipped policy/weights/cogact_small_sim.pt when "
                        "present, else a random initialisation of the same architecture)")
    p.add_argument("--precision", choices=("fp32", "bf16", "auto"), default="fp32",
                   help="bf16 / auto: also time the reduced-precision sampler against the same-run fp32 one "
                        "(policy/bench/precision.py)")
    p.add_argument("--json", type=Path, default=None, help="also write the results here")
    return p


#: the reference release's own sampler, measured on this project's 2-core CPU machine (figures from the issue that
#: set the target); a ratio against them is only meaningful on that machine type, unlike the same-run ratio
RELEASE_SAMPLER_MS = {"DiT-S": 82.0, "DiT-B": 547.0, "DiT-L": 1949.0}


def read_bandwidth_gbs(n_bytes: int = 1 << 30, repeats: int = 3) -> float:
    """Best-of sustained read bandwidth (GB/s): a sum over a tensor far larger than any cache."""
    a = torch.ones(n_bytes // 4)
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        a.sum()
        best = min(best, time.perf_counter() - t)
    return n_bytes / best / 1e9


def weight_stream_floor_ms(model_type: str, ddim_steps: int, bandwidth_gbs: float) -> float:
    """Every denoising step reads every Linear weight of the DiT once (fp32); at batch 1 (2 x 17 rows with CFG)
    the sampler cannot reuse them across steps, so weights / bandwidth is a lower bound on a chunk's time."""
    with torch.device("meta"):  # shapes only, no memory
        model = ActionModel(model_type)
    n = sum(m.weight.numel() for m in model.net.modules() if isinstance(m, torch.nn.Linear))
    return 4.0 * n * ddim_steps / (bandwidth_gbs * 1e9) * 1e3


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.repeats < 1:
        raise SystemExit("cogact-bench policy: --repeats must be >= 1")
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("cogact-bench policy: --device cuda but CUDA is not available")
    where = torch.cuda.get_device_name(device) if device.type == "cuda" else f"cpu, {torch.get_num_threads()} threads"
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"policy bench: {where}; batch 1, DDIM {args.ddim_steps}, CFG {args.cfg_scale}, random weights, "
          f"seed {args.seed}, {args.repeats} repeats; load average {load:.2f} on {os.cpu_count()} CPUs")
    cpu = device.type == "cpu"
    bw = read_bandwidth_gbs() if cpu else float("nan")
    if cpu:
        print(f"sustained read bandwidth {bw:.1f} GB/s (sum over 1 GiB)")
    print(f"{'model':<7}{'params':>8}  {'ref med':>9}{'ref p99':>9}  {'fast med':>9}{'fast p99':>9}"
          f"  {'ratio':>6}  {'max|diff|':>10}  {'ref cpu':>8}{'fast cpu':>9}{'cpu ratio':>10}"
          + (f"  {'release':>8}{'rel/fast':>9}  {'floor':>7}" if cpu else ""))
    results: dict[str, Any] = {"device": where, "load_average": load, "models": []}
    for name in [m.strip() for m in args.models.split(",") if m.strip()]:
        r = bench_model(name, args.repeats, args.warmup, device, args.cfg_scale, args.ddim_steps, args.seed)
        results["models"].append(r)
        print(f"{name:<7}{r['params_m']:>7.1f}M  {r['reference_median_ms']:>9.1f}{r['reference_p99_ms']:>9.1f}  "
              f"{r['fast_median_ms']:>9.1f}{r['fast_p99_ms']:>9.1f}  {r['ratio']:>5.2f}x  {r['max_abs_diff']:>10.2e}"
              f"  {r['reference_cpu_median_ms']:>8.1f}{r['fast_cpu_median_ms']:>9.1f}{r['cpu_ratio']:>9.2f}x"
              + _release_columns(name, r, args.ddim_steps, bw, cpu), flush=True)
    if not args.no_small:
        model_file = args.small_model or (SHIPPED_SMALL_MODEL if SHIPPED_SMALL_MODEL.is_file() else None)
        small = bench_small_backbone(args.repeats, args.warmup, device, args.seed, model_file)
        results["small_backbone"] = small
        if isinstance(small, str):
            print(f"small backbone end-to-end: {small}")
        else:
            small["file"] = str(model_file) if model_file is not None else "random init"
            print(f"small backbone end-to-end ({small['file']}, {small['params_m']}M params, image 480x640 -> chunk): "
                  f"median {small['end_to_end_median_ms']:.1f} ms, p99 {small['end_to_end_p99_ms']:.1f} ms "
                  f"(cognition alone: median {small['cognition_median_ms']:.1f} ms)")
    print("ms per chunk (wall); ratio = reference median / fast median; both samplers from the same initial noise;")
    print("cpu = process CPU ms per chunk summed over threads (less sensitive to other load on a shared machine)")
    if cpu:
        print("release = the reference release's sampler as measured on the project's 2-core machine (quoted, not run "
              "here); floor = fp32 Linear weights x DDIM steps / read bandwidth: every step streams all weights")
    if args.precision != "fp32":
        from policy.bench.precision import print_precision_rows  # import cycle: it imports this module

        small_file = None if args.no_small else (args.small_model or (
            SHIPPED_SMALL_MODEL if SHIPPED_SMALL_MODEL.is_file() else None))
        print_precision_rows(args, device, results, small_file)
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2))
    return 0
