"""LoRA (Hu et al. 2021, "LoRA: Low-Rank Adaptation of Large Language Models") for the LLaMA projections.

    y = W x + b + (B A x) * alpha / r,   A (r, in) Kaiming-uniform, B (out, r) zero: the model starts unchanged

`LoRALinear` keeps the frozen `weight` / `bias` of the nn.Linear it replaces under the same names (so the base
weights keep their state-dict keys) and adds `lora_A`, `lora_B`. `apply_lora` swaps the attention (q, k, v, o) and
MLP (gate, up, down) projections of every decoder layer of a CogACT's LLaMA; `merge_lora_state_dict` folds each
adapter into its weight, W + (B A) alpha / r (computed in float32, stored in W's dtype), and drops the adapter
keys, which gives back exactly the state dict of the model without LoRA: the released layout, loadable strictly.

With LoRA the trainable parameters are the adapters and the action model; the vision towers, the projector and
every base weight of the LLM stay frozen. For 7B that is ~40M adapter parameters (rank 16 on all seven
projections) + the DiT, so the optimizer state is small and one 80 GB GPU holds the fine-tuning (see README).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn
from torch.nn import functional as F

LLAMA_TARGETS = ("q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj")
LORA_KEYS = ("lora_A", "lora_B")


class LoRALinear(nn.Module):
    """An nn.Linear's frozen weight and bias, plus a trainable low-rank update."""

    def __init__(self, base: nn.Linear, rank: int, alpha: float, generator: torch.Generator | None = None) -> None:
        super().__init__()
        if rank < 1:
            raise ValueError(f"LoRA rank must be >= 1, got {rank}")
        self.in_features = base.in_features
        self.out_features = base.out_features
        self.rank = rank
        self.alpha = float(alpha)
        self.scale = self.alpha / rank
        self.weight = base.weight
        self.bias = base.bias
        self.weight.requires_grad_(False)
        if self.bias is not None:
            self.bias.requires_grad_(False)
        kw = {"device": base.weight.device, "dtype": torch.float32}
        self.lora_A = nn.Parameter(torch.empty(rank, self.in_features, **kw))
        self.lora_B = nn.Parameter(torch.zeros(self.out_features, rank, **kw))
        # nn.Linear's own init (kaiming_uniform with a = sqrt(5)): U(-1/sqrt(in), 1/sqrt(in))
        bound = 1.0 / math.sqrt(self.in_features)
        with torch.no_grad():
            self.lora_A.uniform_(-bound, bound, generator=generator)

    def forward(self, x: Tensor) -> Tensor:
        out = F.linear(x, self.weight, self.bias)
        delta = F.linear(F.linear(x.to(self.lora_A.dtype), self.lora_A), self.lora_B)
        return out + (delta * self.scale).to(out.dtype)

    def extra_repr(self) -> str:
        return f"in={self.in_features}, out={self.out_features}, rank={self.rank}, alpha={self.alpha:g}"


def apply_lora(llm_backbone: nn.Module, rank: int, alpha: float | None = None, seed: int = 0,
               targets: tuple[str, ...] = LLAMA_TARGETS) -> list[str]:
    """Replace the `targets` linear layers of every decoder layer with LoRALinear; freezes the whole LLM first.

    Deterministic given `seed` (every rank builds the same adapters). Returns the names of the replaced layers."""
    alpha = float(rank if alpha is None else alpha)
    llm_backbone.requires_grad_(False)
    generator = torch.Generator().manual_seed(int(seed))
    replaced = []
    for name, module in list(llm_backbone.named_modules()):
        for child_name, child in list(module.named_children()):
            if child_name in targets and isinstance(child, nn.Linear):
                lora = LoRALinear(child, rank, alpha, generator)
                setattr(module, child_name, lora)
                replaced.append(f"{name}.{child_name}" if name else child_name)
    if not replaced:
        raise ValueError(f"no linear layers named {', '.join(targets)} in {type(llm_backbone).__name__}")
    return replaced


def lora_scales(module: nn.Module) -> dict[str, float]:
    """{module prefix (as in module.state_dict()): alpha / r} of every LoRALinear in `module`."""
    return {name: m.scale for name, m in module.named_modules() if isinstance(m, LoRALinear)}


def merge_lora_state_dict(state: dict[str, Tensor], scales: dict[str, float], prefix: str = "") -> dict[str, Tensor]:
    """A state dict with every adapter folded into its weight (W + B A * scale) and the adapter keys removed.

    `scales` from lora_scales(model); `prefix` is put before each of its names (e.g. "llm_backbone.")."""
    out = dict(state)
    for name, scale in scales.items():
        key = f"{prefix}{name}" if name else prefix.rstrip(".")
        a, b, w = out.pop(f"{key}.lora_A"), out.pop(f"{key}.lora_B"), out[f"{key}.weight"]
        merged = w.detach().float() + (b.detach().float() @ a.detach().float()) * scale
        out[f"{key}.weight"] = merged.to(w.dtype)
    left = [k for k in out if k.rsplit(".", 1)[-1] in LORA_KEYS]
    if left:
        raise ValueError(f"adapter keys without a known scale: {left[:4]}")
    return out


def count_parameters(module: nn.Module, trainable_only: bool = False) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)
