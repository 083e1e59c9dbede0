"""`cogact-bench policy --precision bf16`: the reduced-precision sampler against the same-run float32 one.

For each action-module size: the fast sampler in float32 and in the chosen precision, alternating one call each
from the same noise (same machine load), median and p99 ms per chunk and the ratio of the medians; then the
deviation of the reduced-precision chunk from the float32 one over a fixed set of inputs (8 cognition / noise
pairs drawn from seed+1), max and mean absolute difference in normalized action units (the DiT's output space,
where q01..q99 is [-1, 1]). The small model end to end (image + instruction -> chunk) the same way.
"""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np
import torch

from policy.action_model import ActionModel
from policy.bench.suite import _percentiles as _ms
from policy.inference_precision import DTYPES, apply_inference_precision, resolve_inference_precision

DEVIATION_INPUTS = 8


def _alternate(fp32: Callable[[], Any], reduced: Callable[[], Any], repeats: int, warmup: int,
               sync: Callable[[], None]) -> tuple[list[float], list[float]]:
    for _ in range(warmup):
        fp32()
        reduced()
    t32, tr = [], []
    for _ in range(repeats):
        for fn, out in ((fp32, t32), (reduced, tr)):
            sync()
            t = time.perf_counter()
            fn()
            sync()
            out.append(time.perf_counter() - t)
    return t32, tr


def _sync(device: torch.device) -> Callable[[], None]:
    return (lambda: torch.cuda.synchronize(device)) if device.type == "cuda" else (lambda: None)


def bench_model_precision(model_type: str, precision: str, repeats: int, warmup: int, device: torch.device,
                          cfg_scale: float, ddim_steps: int, seed: int) -> dict[str, Any]:
    torch.manual_seed(seed)
    fp32 = ActionModel(model_type).to(device).eval()
    with torch.no_grad():  # the released init zeroes the output layer; give it weights so outputs are not 0
        torch.nn.init.normal_(fp32.net.final_layer.linear.weight, std=0.02)
    reduced = ActionModel(model_type).to(device).eval()
    reduced.load_state_dict(fp32.state_dict())
    reduced.set_compute_dtype(DTYPES[precision])
    gen = torch.Generator().manual_seed(seed)
    cognition = torch.randn(1, 1, fp32.token_size, generator=gen).to(device)
    noise = torch.randn(1, fp32.chunk_length, fp32.in_channels, generator=gen).to(device)
    run32 = lambda: fp32.sample(cognition, cfg_scale=cfg_scale, ddim_steps=ddim_steps, noise=noise)  # noqa: E731
    runr = lambda: reduced.sample(cognition, cfg_scale=cfg_scale, ddim_steps=ddim_steps, noise=noise)  # noqa: E731
    t32, tr = _alternate(run32, runr, repeats, warmup, _sync(device))
    gen = torch.Generator().manual_seed(seed + 1)
    diffs = []
    for _ in range(DEVIATION_INPUTS):
        c = torch.randn(1, 1, fp32.token_size, generator=gen).to(device)
        n = torch.randn(1, fp32.chunk_length, fp32.in_channels, generator=gen).to(device)
        a = fp32.sample(c, cfg_scale=cfg_scale, ddim_steps=ddim_steps, noise=n)
        b = reduced.sample(c, cfg_scale=cfg_scale, ddim_steps=ddim_steps, noise=n)
        diffs.append((a - b).abs().float().cpu().numpy())
    d = np.stack(diffs)
    m32, p32 = _ms(t32)
    mr, pr = _ms(tr)
    return {"model": model_type, "precision": precision, "fp32_median_ms": m32, "fp32_p99_ms": p32,
            "reduced_median_ms": mr, "reduced_p99_ms": pr, "ratio": m32 / mr,
            "max_abs_deviation": float(d.max()), "mean_abs_deviation": float(d.mean()),
            "deviation_inputs": DEVIATION_INPUTS}


def bench_small_precision(policy_fp32: Any, policy_reduced: Any, precision: str, repeats: int, warmup: int,
                          device: torch.device, seed: int) -> dict[str, Any]:
    """The small model end to end; the two policies hold the same weights (the caller loads them twice)."""
    apply_inference_precision(policy_reduced, precision)
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    instruction = "put the red block on the blue plate"
    t32, tr = _alternate(lambda: policy_fp32.predict_action(image, instruction, seed=seed),
                         lambda: policy_reduced.predict_action(image, instruction, seed=seed),
                         repeats, warmup, _sync(device))
    diffs = []
    for i in range(DEVIATION_INPUTS):
        im = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
        _, a = policy_fp32.predict_action_batch([im], [instruction], seed=seed + i)
        _, b = policy_reduced.predict_action_batch([im], [instruction], seed=seed + i)
        diffs.append(np.abs(a[..., :6] - b[..., :6]))  # the gripper column is binarized in the normalized output
    d = np.stack(diffs)
    m32, p32 = _ms(t32)
    mr, pr = _ms(tr)
    return {"precision": precision, "fp32_median_ms": m32, "fp32_p99_ms": p32, "reduced_median_ms": mr,
            "reduced_p99_ms": pr, "ratio": m32 / mr, "max_abs_deviation": float(d.max()),
            "mean_abs_deviation": float(d.mean())}


def print_precision_rows(args: Any, device: torch.device, results: dict[str, Any], small_file: Any) -> None:
    """The second table of `cogact-bench policy` when --precision is not fp32."""
    precision, why = resolve_inference_precision(args.precision, device)
    print(f"\nreduced precision: --precision {args.precision} -> {precision} ({why}); fp32 = the fast sampler in "
          f"float32, same run, same noise, alternating")
    if precision == "fp32":
        print("nothing to compare: the reduced precision resolved to fp32")
        return
    print(f"{'model':<7}  {'fp32 med':>9}{'fp32 p99':>9}  {precision + ' med':>9}{precision + ' p99':>9}  {'ratio':>6}"
          f"  {'max|dev|':>9}{'mean|dev|':>10}")
    rows = []
    for name in [m.strip() for m in args.models.split(",") if m.strip()]:
        r = bench_model_precision(name, precision, args.repeats, args.warmup, device, args.cfg_scale,
                                  args.ddim_steps, args.seed)
        rows.append(r)
        print(f"{name:<7}  {r['fp32_median_ms']:>9.1f}{r['fp32_p99_ms']:>9.1f}  {r['reduced_median_ms']:>9.1f}"
              f"{r['reduced_p99_ms']:>9.1f}  {r['ratio']:>5.2f}x  {r['max_abs_deviation']:>9.4f}"
              f"{r['mean_abs_deviation']:>10.5f}", flush=True)
    results["precision"] = {"asked": args.precision, "resolved": precision, "why": why, "models": rows}
    if small_file is not None:
        from policy.small_backbone import load_small_policy  # PIL (its framing): only when a small model is timed

        s = bench_small_precision(load_small_policy(small_file, device=device),
                                  load_small_policy(small_file, device=device), precision, args.repeats,
                                  args.warmup, device, args.seed)
        results["precision"]["small_model"] = {**s, "file": str(small_file)}
        print(f"{'small':<7}  {s['fp32_median_ms']:>9.1f}{s['fp32_p99_ms']:>9.1f}  {s['reduced_median_ms']:>9.1f}"
              f"{s['reduced_p99_ms']:>9.1f}  {s['ratio']:>5.2f}x  {s['max_abs_deviation']:>9.4f}"
              f"{s['mean_abs_deviation']:>10.5f}   (end to end, 480x640 image -> chunk)")
    print(f"deviation: |{precision} - fp32| of the normalized chunk over {DEVIATION_INPUTS} fixed inputs (seed + 1), "
          f"in normalized action units (q01..q99 -> [-1, 1]); small model: the 6 motion columns")
