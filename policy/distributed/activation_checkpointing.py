"""Activation checkpointing of the LLaMA decoder layers (the reference's `apply_activation_checkpointing` on
LlamaDecoderLayer): each layer keeps only its input in the forward pass and recomputes its activations in the
backward pass (torch.utils.checkpoint, non-reentrant, RNG state and the allowed attention kernels preserved).

The layer's `forward` is wrapped in place instead of wrapping the module in another one, so the state-dict keys stay
`llm.model.layers.N.*` (the released layout) and FSDP's hooks on the layer still run once per forward; under FSDP2
the layer's parameters are gathered again by its pre-backward hook before the recomputation needs them.
"""

from __future__ import annotations

import contextlib
import functools

import torch
from torch import nn
from torch.utils.checkpoint import checkpoint

_MARK = "_cogact_activation_checkpointing"


def _same_attention_kernels():
    """(forward context, recompute context): the recomputation in backward runs with the attention kernels the
    forward pass was allowed (a step runs its forward under sdpa_kernel([MATH]) on the CPU, policy/cpu_precision.py;
    the backward runs outside it, and another kernel would recompute tensors of other shapes)."""
    from torch.nn.attention import SDPBackend, sdpa_kernel

    flags = {SDPBackend.FLASH_ATTENTION: torch.backends.cuda.flash_sdp_enabled(),
             SDPBackend.EFFICIENT_ATTENTION: torch.backends.cuda.mem_efficient_sdp_enabled(),
             SDPBackend.MATH: torch.backends.cuda.math_sdp_enabled(),
             SDPBackend.CUDNN_ATTENTION: torch.backends.cuda.cudnn_sdp_enabled()}
    enabled = [b for b, on in flags.items() if on]
    return contextlib.nullcontext(), (sdpa_kernel(enabled) if enabled else contextlib.nullcontext())


def decoder_layers(llm_backbone: nn.Module) -> list[nn.Module]:
    """The decoder layers of a policy.vla.language.LlamaBackbone (llm.model.layers)."""
    return list(llm_backbone.llm.model.layers)


def checkpoint_layers(layers: list[nn.Module]) -> int:
    """Wrap each layer's forward in torch.utils.checkpoint (while grad is enabled); returns how many were wrapped."""
    count = 0
    for layer in layers:
        if getattr(layer, _MARK, False):
            continue
        inner = layer.forward

        @functools.wraps(inner)
        def forward(*args, _inner=inner, **kwargs):
            if not torch.is_grad_enabled():
                return _inner(*args, **kwargs)
            return checkpoint(_inner, *args, use_reentrant=False, context_fn=_same_attention_kernels, **kwargs)

        layer.forward = forward
        setattr(layer, _MARK, True)
        count += 1
    return count


def is_checkpointed(layer: nn.Module) -> bool:
    return bool(getattr(layer, _MARK, False))
