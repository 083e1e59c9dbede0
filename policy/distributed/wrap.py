"""The wrap step: DDP (a full replica per rank, gradients all-reduced) or FSDP (FSDP2 `fully_shard`, every
parameter, gradient and optimizer state sharded over the ranks), and gathering the full weights on rank 0.

FSDP units, as the reference shards CogACT: each vision tower, each LLaMA decoder layer, the action model, and the
root (projector, embeddings, final norm, lm_head and whatever else is left). FULL_SHARD semantics: parameters are
gathered for a unit's forward and backward and freed after (reshard_after_forward). Mixed precision where the device
computes bf16 (a CUDA GPU with bf16): bf16 parameters in forward / backward and bf16 gradient reduction for the
backbone units, as the reference; the action model's unit stays float32 (this project runs the DiT in float32). On
the CPU the units stay float32 and a step's bf16 autocast follows --precision as in a single-process run
(policy/cpu_precision.py).

`auto` picks DDP for models that fit one device easily (the small model, an action model alone) and FSDP for the
full CogACT. FSDP2 runs on the CPU with gloo in torch 2.14 (tests/test_distributed_train.py runs it).
"""

from __future__ import annotations

import warnings
from typing import Any, Iterable

import torch
from torch import nn

from policy.distributed.launch import DistEnv

STRATEGIES = ("auto", "ddp", "fsdp")


def is_cogact(vla: Any) -> bool:
    return vla is not None and hasattr(vla, "vision_backbone") and hasattr(vla, "llm_backbone")


def choose_strategy(requested: str, vla: Any) -> str:
    if requested not in STRATEGIES:
        raise ValueError(f"strategy must be one of {', '.join(STRATEGIES)}, got {requested!r}")
    if requested != "auto":
        return requested
    return "fsdp" if is_cogact(vla) else "ddp"


def bf16_mixed_precision(device: torch.device, precision: str) -> bool:
    """bf16 FSDP parameters / DDP autocast on a CUDA device with bf16 (unless fp32 was asked for)."""
    return (device.type == "cuda" and precision != "fp32" and torch.cuda.is_available()
            and torch.cuda.is_bf16_supported())


def wrap_ddp(module: nn.Module, env: DistEnv, find_unused_parameters: bool = False) -> nn.Module:
    from torch.nn.parallel import DistributedDataParallel

    module.to(env.device)
    return DistributedDataParallel(
        module, device_ids=[env.device.index] if env.device.type == "cuda" else None,
        forward_sync_buffers=False, find_unused_parameters=find_unused_parameters)


def fsdp_units(vla: Any) -> tuple[list[nn.Module], list[nn.Module]]:
    """(backbone units, float32 units) to shard before the root, innermost first."""
    if is_cogact(vla):
        vb = vla.vision_backbone
        units = [vb.dino_featurizer, vb.siglip_featurizer, *vla.llm_backbone.llm.model.layers]
        return units, [vla.action_model.net]  # the DiT (ActionModel.loss calls net(), not forward)
    if vla is not None and hasattr(vla, "backbone"):  # SmallPolicy: its CNN stages and fusion layers
        units = [*vla.backbone.cnn, *vla.backbone.fusion.layers]
        return units, [vla.action_model.net]  # the DiT (ActionModel.loss calls net(), not forward)
    return [], []


def wrap_fsdp(root: nn.Module, units: Iterable[nn.Module], fp32_units: Iterable[nn.Module], env: DistEnv,
              bf16: bool) -> nn.Module:
    from torch.distributed.device_mesh import init_device_mesh
    from torch.distributed.fsdp import MixedPrecisionPolicy, fully_shard, register_fsdp_forward_method

    # the DiT returns a view of its output tokens; ActionModel.loss uses it out of place only
    warnings.filterwarnings("ignore", message=r"FSDP2-wrapped module \(FSDPDiT\) returned a view tensor")
    mesh = init_device_mesh(env.device.type, (env.world_size,))
    fp32 = MixedPrecisionPolicy()
    mixed = MixedPrecisionPolicy(param_dtype=torch.bfloat16, reduce_dtype=torch.bfloat16) if bf16 else fp32
    # the root's inputs include the normalized action targets: not rounded to bf16
    root_policy = MixedPrecisionPolicy(param_dtype=torch.bfloat16, reduce_dtype=torch.bfloat16,
                                       cast_forward_inputs=False) if bf16 else fp32
    for unit in units:
        fully_shard(unit, mesh=mesh, mp_policy=mixed)
        if hasattr(unit, "get_intermediate_layers"):  # a timm ViT: CogACT calls this method, not forward
            register_fsdp_forward_method(unit, "get_intermediate_layers")
    for unit in fp32_units:
        fully_shard(unit, mesh=mesh, mp_policy=fp32)
    fully_shard(root, mesh=mesh, mp_policy=root_policy)
    return root


def unwrap(module: nn.Module) -> nn.Module:
    """The module inside a DDP wrapper (FSDP2 shards in place: the module is its own wrapper)."""
    return module.module if hasattr(module, "module") and isinstance(module.module, nn.Module) else module


def full_state_dict(module: nn.Module, env: DistEnv, sharded: bool) -> dict[str, torch.Tensor] | None:
    """The whole state dict on rank 0 (CPU tensors), None elsewhere. Every rank must call it (a collective)."""
    if sharded:
        from torch.distributed.checkpoint.state_dict import StateDictOptions, get_model_state_dict

        sd = get_model_state_dict(module, options=StateDictOptions(full_state_dict=True, cpu_offload=True))
        return {k: v.detach().cpu() for k, v in sd.items()} if env.is_main else None
    if not env.is_main:
        return None
    return {k: v.detach().cpu() for k, v in unwrap(module).state_dict().items()}
