"""Reduced-precision inference for the action module and the small backbone: `policy.precision` / `--precision`.

    fp32  every operation in float32 (the reference; the default)
    bf16  the DiT's Linear / attention / LayerNorm run on a bfloat16 copy of its weights; the DDIM state x_k, the
          guided eps = u + s (c - u) and the update x_{k+1} = a_k x_k + b_k eps_k stay float32, so rounding does
          not accumulate over the 10 steps through the sample itself. The small backbone's forward runs under
          torch.autocast(bfloat16) and hands the DiT a float32 cognition feature.
    auto  bf16 where the device computes it natively (CPU: AMX-BF16 or AVX512-BF16, see policy/cpu_precision.py;
          CUDA: torch.cuda.is_bf16_supported()), else fp32.

The float32 master weights are kept: the bf16 copy is made from them and remade when they change (training), so
`fp32` again gives exactly the float32 results. `cogact-bench policy --precision bf16` measures the speed-up over
the same-run float32 sampler and the deviation in normalized action units.
"""

from __future__ import annotations

from typing import Any

import torch

from policy.cpu_precision import bf16_support

INFERENCE_PRECISIONS = ("fp32", "bf16", "auto")
DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}


def resolve_inference_precision(name: str, device: "torch.device | str" = "cpu") -> tuple[str, str]:
    """('fp32' | 'bf16', a sentence saying why); ValueError names a bad value."""
    if name not in INFERENCE_PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(INFERENCE_PRECISIONS)}, got {name!r}")
    device = torch.device(device)
    if device.type == "cuda":
        native = torch.cuda.is_available() and torch.cuda.is_bf16_supported()
        why = f"{torch.cuda.get_device_name(device)} {'computes' if native else 'does not compute'} bf16" \
            if torch.cuda.is_available() else "CUDA is not available"
    else:
        native, why = bf16_support()
    if name == "auto":
        return ("bf16" if native else "fp32"), why
    if name == "bf16" and not native:
        return "bf16", f"bf16 asked for, but {why}: expect it slower than fp32"
    return name, why


def apply_inference_precision(policy: Any, name: str) -> str:
    """Set a policy's inference precision (an object with `action_model`; the small model's backbone too);
    returns the resolved precision and the reason, for the log."""
    device = getattr(policy, "device", "cpu")
    resolved, why = resolve_inference_precision(name, device)
    action_model = getattr(policy, "action_model", None)
    if action_model is None or not hasattr(action_model, "set_compute_dtype"):
        raise ValueError(f"{type(policy).__name__} has no action module whose precision can be set")
    action_model.set_compute_dtype(DTYPES[resolved])
    if hasattr(policy, "set_backbone_dtype"):  # the small model; a released CogACT's backbone precision is
        policy.set_backbone_dtype(DTYPES[resolved])  # load_cogact(backbone_dtype=...)'s, bf16 on a GPU already
    return f"{resolved} ({why})"
