"""DistributedRun: policy.train.TrainingRun on PyTorch's own distributed engine (DDP / FSDP2), with gradient
accumulation, resumable checkpoints and LoRA. `policy.train.train()` runs it under torchrun, or when any of
TrainConfig's strategy / grad_accum / resume / checkpoint_every / lora_rank / freeze is set (a world of one).

A step: the rank's grad_accum micro-batches of the global batch (policy/distributed/sampler.py), each with its own
seeds derived from (seed, step, micro-batch); loss / grad_accum backward (DDP: no_sync but for the last one;
FSDP: every micro-batch reduce-scatters into the sharded gradient); gradient clipping over the whole model (FSDP:
the global norm of the shards); one AdamW step. The step's loss is the mean over every micro-batch of every rank.
So N processes with grad_accum A compute what one process with grad_accum N x A computes, up to float rounding
(tests/test_distributed_train.py checks weights and loss curve).

What is trained (as the reference allows):
    action model alone (episodes with `cognition`)   the DiT
    small model (SmallPolicy)                        backbone + DiT, or the DiT alone (not full_finetune)
    CogACT, full_finetune                            everything but `freeze` (default: the vision backbone, as
                                                     the reference); lm_head is never used, so never trained
    CogACT, lora_rank > 0                            LoRA adapters of the LLM + the DiT; everything else frozen
    CogACT, neither                                  the DiT on the (frozen) backbone's cognition
With the LLM on the backward path its decoder layers are activation-checkpointed (activation_checkpointing.py).

Outputs: the same files as a single-process run (policy/train.py), written by rank 0 from the gathered full state
dict (LoRA merged), so model/ is the released layout that policy.vla.load_cogact loads strictly; plus
output/resume/step-NNNNNN/ every checkpoint_every steps and at the end (policy/distributed/resume.py).

Test hook: COGACT_TRAIN_KILL_AT="RANK:STEP" makes rank RANK SIGKILL itself after step STEP (its checkpoint, if
any, written): how tests/test_distributed_train.py kills a rank mid-run.
"""

from __future__ import annotations

import contextlib
import copy
import logging
import os
import re
import signal
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from torch import nn

from policy.cpu_precision import training_context
from policy.distributed import launch, resume, wrap
from policy.distributed.activation_checkpointing import checkpoint_layers, decoder_layers
from policy.distributed.launch import RankFailure
from policy.distributed.lora import apply_lora, lora_scales, merge_lora_state_dict
from policy.distributed.sampler import GlobalBatchSampler, micro_seed
from policy.statistics import ensemble_window, motion_std
from policy.train import TrainConfig, TrainingRun, TrainResult, _is_small_policy, _progress, write_intermediate

log = logging.getLogger(__name__)
KILL_ENV = "COGACT_TRAIN_KILL_AT"
DEFAULT_FREEZE = ("vision_backbone",)


class _LossModule(nn.Module):
    """The trained modules under one root (what DDP / FSDP wrap): forward(micro-batch) -> (loss, total, aux)."""

    def __init__(self, run: "DistributedRun") -> None:
        super().__init__()
        if run.vla is not None:
            self.vla = run.vla
        else:
            self.action_model = run.model
        self.aux_head = run.aux_head
        self._run = run  # not a Module: not registered

    def forward(self, indices: np.ndarray, pairs: list[tuple[int, int]], actions: torch.Tensor,
                generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        run = self._run
        cognition = run.cognition_of(indices, pairs)
        loss = run.model.loss(actions, cognition, run.config.repeated_diffusion_steps, generator=generator)
        total, aux = loss, torch.zeros((), device=loss.device)
        if self.aux_head is not None:
            target = actions.to(torch.float32)
            predicted = self.aux_head(cognition.float().flatten(1)).view_as(target)
            aux = torch.nn.functional.mse_loss(predicted, target)
            total = loss + run.config.aux_chunk_weight * aux
        return loss, total, aux


def _cogact_cognition(episodes, vla, with_grad: bool) -> Callable:
    """CogACT's cognition from the episodes' images, with autograd (a trained backbone) or under no_grad."""
    def cognition(indices, pairs):
        images = [episodes[e].images[t] for e, t in pairs]
        instructions = [episodes[e].instruction for e, t in pairs]
        if with_grad:
            return vla.cognition_features(images, instructions).float()
        with torch.no_grad():
            return vla.cognition_features(images, instructions).float()
    return cognition


class DistributedRun(TrainingRun):
    def __init__(self, config: TrainConfig, vla: Any | None = None) -> None:
        self.env = env = launch.init_distributed(config.device)
        try:
            self.writes_outputs = env.is_main
            self.strategy = wrap.choose_strategy(config.strategy or "auto", vla)
            if self.strategy == "fsdp" and vla is None:
                raise ValueError("strategy fsdp shards a model's backbone; an action model alone trains with ddp")
            if config.lora_rank and not wrap.is_cogact(vla):
                raise ValueError("LoRA adapts the LLM of a full CogACT: lora_rank needs a CogACT model (--vla)")
            if config.freeze is not None and not (wrap.is_cogact(vla) and config.full_finetune):
                raise ValueError("freeze names the parts of a full CogACT kept frozen in a full fine-tune "
                                 "(--vla --full-finetune)")
            self.bf16 = wrap.bf16_mixed_precision(env.device, config.precision)
            super().__init__(replace(config, device=str(env.device)), vla)
            self.sampler = GlobalBatchSampler(len(self.index), config.seed, config.batch_size, env.world_size,
                                              config.grad_accum)
            self.global_batch = self.sampler.global_batch
            self.resumed_from: Path | None = None
            if config.resume is not None:
                self._resume(resume.find_checkpoint(Path(config.resume)))
            self.config_extra = {"distributed": {
                "world_size": env.world_size, "strategy": self.strategy, "grad_accum": config.grad_accum,
                "global_batch": self.global_batch, "lora_rank": config.lora_rank,
                "trainable_parameters": self.trainable_count,
                "resumed_from": str(self.resumed_from) if self.resumed_from else None}}
        except BaseException:
            launch.shutdown(env)
            raise

    # ---- model set-up (TrainingRun's hook, before the optimizer) ------------------------------------------------
    def _trainable(self, params: list[nn.Parameter]) -> list[nn.Parameter]:
        config, vla, env = self.config, self.vla, self.env
        self.lora = {}
        backbone_trains = False
        if wrap.is_cogact(vla):
            backbone_trains = self._freeze_cogact(vla)
            uses_images = backbone_trains or any(ep.cognition is None for ep in self.episodes)
            if uses_images:
                self.cognition_of = _cogact_cognition(self.episodes, vla, backbone_trains)
            if backbone_trains and config.activation_checkpointing:
                checkpoint_layers(decoder_layers(vla.llm_backbone))
        elif _is_small_policy(vla):
            vla.backbone.requires_grad_(config.full_finetune)
            backbone_trains = config.full_finetune
        # what the saved model is rebuilt from on rank 0 (small models: a copy, before any wrapping)
        self._template = None if wrap.is_cogact(vla) else copy.deepcopy(vla if vla is not None else self.model)
        self.loss_module = module = _LossModule(self)
        module.train()
        if vla is not None:
            for part in self._frozen_parts(vla):
                part.eval()
        if self.strategy == "ddp":
            # find_unused_parameters: the DiT's history embedder (kept for strict loading) and, with a trained vision
            # backbone, the ViTs' last block never receive a gradient
            self.wrapped = wrap.wrap_ddp(module, env, find_unused_parameters=True)
            if self.bf16:
                self.precision, self.precision_note = "bf16", f"bf16 autocast on {env.device} (DDP)"
        else:
            launch.broadcast_module_(self.model, env)  # a freshly initialised DiT: rank 0's everywhere
            if self.aux_head is not None:
                launch.broadcast_module_(self.aux_head, env)
            units, fp32_units = wrap.fsdp_units(vla)
            self.wrapped = wrap.wrap_fsdp(module, units, fp32_units, env, self.bf16)
            if self.bf16:
                self.precision, self.precision_note = "fp32", f"FSDP bf16 parameters / reduction on {env.device}"
        trainable = [p for p in self.wrapped.parameters() if p.requires_grad]
        self.trainable_count = sum(p.numel() for p in trainable)  # an FSDP2 shard counts as its whole parameter
        self.backbone_trains = backbone_trains
        if env.is_main:
            log.info("%s: %s, %d trainable parameters%s%s", env.describe(), self.strategy, self.trainable_count,
                     f", LoRA rank {config.lora_rank} on {len(self.lora)} layers" if self.lora else "",
                     ", activation checkpointing" if backbone_trains and wrap.is_cogact(vla)
                     and config.activation_checkpointing else "")
        return trainable

    def _freeze_cogact(self, vla) -> bool:
        """requires_grad per part; returns whether any backbone parameter trains."""
        config = self.config
        vla.requires_grad_(False)
        vla.action_model.requires_grad_(True)
        if config.lora_rank:
            replaced = apply_lora(vla.llm_backbone, config.lora_rank, config.lora_alpha, seed=config.seed + 3)
            self.lora = lora_scales(vla.llm_backbone)
            assert len(self.lora) == len(replaced)
            return True
        if not config.full_finetune:
            return False
        frozen = DEFAULT_FREEZE if config.freeze is None else tuple(config.freeze)
        for name in ("vision_backbone", "projector", "llm_backbone"):
            getattr(vla, name).requires_grad_(name not in frozen)
        vla.llm_backbone.llm.lm_head.requires_grad_(False)  # the cognition feature never reaches it
        return any(p.requires_grad for n in ("vision_backbone", "projector", "llm_backbone")
                   for p in getattr(vla, n).parameters())

    def _frozen_parts(self, vla) -> list[nn.Module]:
        names = ("vision_backbone", "projector", "llm_backbone") if wrap.is_cogact(vla) else ("backbone",)
        return [getattr(vla, n) for n in names
                if not any(p.requires_grad for p in getattr(vla, n).parameters())]

    # ---- one optimizer step -------------------------------------------------------------------------------------
    def step(self) -> float:
        config, env = self.config, self.env
        step = len(self.losses) + 1
        micro = self.sampler.micro_batches(env.rank)
        self.optimizer.zero_grad(set_to_none=True)
        local = np.zeros(2)
        for a, (g, indices) in enumerate(micro):
            seed = micro_seed(config.seed, step, g)
            torch.manual_seed(seed)  # the CFG dropout's draws (the DiT uses the global generator)
            generator = torch.Generator(device=self.device).manual_seed(seed)
            self.shift_rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
            actions, pairs = self.index.batch(indices)
            last = a == len(micro) - 1
            sync = contextlib.nullcontext() if last or self.strategy != "ddp" else self.wrapped.no_sync()
            with sync:
                with training_context(self.precision, config.device, config.math_attention):
                    loss, total, aux = self.wrapped(indices, pairs, actions.to(self.device), generator)
                (total.float() / len(micro)).backward()
            local += [float(loss.detach()) / len(micro), float(aux.detach()) / len(micro)]
        if config.max_grad_norm > 0:
            torch.nn.utils.clip_grad_norm_(self.params, config.max_grad_norm)
        self.set_learning_rate(step)
        self.optimizer.step()
        self.sampler.advance()
        value, aux_value = launch.all_mean(local.tolist(), env)
        if not np.isfinite(value):
            raise FloatingPointError(f"loss became {value} at step {step}; lower the learning rate")
        self.losses.append(value)
        if self.aux_head is not None:
            self.aux_losses.append(aux_value)
        return value

    # ---- checkpoints ----------------------------------------------------------------------------------------------
    def save_resumable(self) -> Path:
        """output/resume/step-N: model + optimizer (sharded), step, sampler position, losses. All ranks call it."""
        return resume.save_training_checkpoint(
            self.wrapped, self.optimizer, self.env, self.out, len(self.losses),
            {"sampler": self.sampler.state_dict(), "losses": self.losses, "aux_losses": self.aux_losses,
             "world_size": self.env.world_size, "strategy": self.strategy, "lora_rank": self.config.lora_rank})

    def _resume(self, path: Path) -> None:
        state = resume.load_training_checkpoint(self.wrapped, self.optimizer, path)
        if state.get("lora_rank", 0) != self.config.lora_rank:
            raise ValueError(f"{path} was trained with lora_rank {state.get('lora_rank', 0)}, this run has "
                             f"{self.config.lora_rank}")
        for note in self.sampler.load_state_dict(state["sampler"]):
            log.warning("resume: %s", note)
        self.losses = [float(v) for v in state["losses"]]
        self.resumed_steps = len(self.losses)
        self.aux_losses = [float(v) for v in state.get("aux_losses", [])]
        self.resumed_from = path
        if self.env.is_main:
            log.info("resumed from %s at step %d (world size %d there, %d here)", path, len(self.losses),
                     state.get("world_size", 0), self.env.world_size)

    def gathered_models(self) -> tuple[Any, nn.Module] | None:
        """(full model or None, action model) rebuilt on rank 0 from the gathered weights (LoRA merged); None on
        the other ranks. Every rank must call it."""
        sd = wrap.full_state_dict(self.wrapped, self.env, sharded=self.strategy == "fsdp")
        if sd is None:
            return None
        prefix = "vla." if self.vla is not None else "action_model."
        part = {k[len(prefix):]: v for k, v in sd.items() if k.startswith(prefix)}
        if self.lora:
            part = merge_lora_state_dict(part, self.lora, prefix="llm_backbone.")
        if self._template is not None:
            model = copy.deepcopy(self._template)
            model.load_state_dict(part, strict=True)
        else:
            model = _rebuild_cogact(self.vla, part)
        model.eval()
        return (None, model) if self.vla is None else (model, model.action_model)

    def save_intermediate(self, step: int) -> None:
        """intermediate/step-N.pt (the action model; the small model whole too), as the single-process loop."""
        models = self.gathered_models()
        if models is None:
            return
        vla, action_model = models
        write_intermediate(self, vla, action_model, step)

    def finish(self) -> TrainResult:
        models = self.gathered_models()
        extra = {"rank": self.env.rank, "world_size": self.env.world_size, "strategy": self.strategy,
                 "global_batch": self.global_batch, "trainable_parameters": self.trainable_count,
                 "resumed_steps": self.resumed_steps,
                 "precision_note": self.precision_note, "threads": torch.get_num_threads()}
        if models is None:  # not rank 0: rank 0 writes everything
            launch.barrier(self.env)
            stats = self.stats[self.key]
            k = ensemble_window(motion_std(stats)) if motion_std(stats) > 0 else 1
            return TrainResult(losses=list(self.losses), checkpoint=self.out / "checkpoints" / "action_model.pt",
                               statistics=self.stats_path, ensemble_k=k, seconds=0.0, extra=extra)
        self.vla, self.model = models
        try:
            result = super().finish()
        finally:
            launch.barrier(self.env)
        result.extra.update(extra)
        return result


def _rebuild_cogact(template, state: dict[str, torch.Tensor]):
    """A plain (unwrapped, unsharded) CogACT like `template` with the weights `state` (strict)."""
    from policy.vla.model import CogACT  # the 7B model's code: only for a CogACT

    with torch.device("meta"):
        model = CogACT(template.arch, statistics=template.statistics, model_id=template.model_id,
                       center_crop=template.center_crop, square_crop=template.square_crop,
                       cfg_scale=template.cfg_scale, ddim_steps=template.ddim_steps)
    model.load_state_dict(state, strict=True, assign=True)
    model.llm_backbone.reset_rotary("cpu")
    left = [n for n, t in list(model.named_parameters()) + list(model.named_buffers()) if t.is_meta]
    if left:
        raise RuntimeError(f"rebuilt model has tensors without weights: {left[:4]}")
    if template.tokenizer is not None:
        model.set_tokenizer(template.tokenizer)
    model.action_frame = template.action_frame
    return model


_COLLECTIVE_ERROR = re.compile(r"gloo|nccl|connection (reset|closed|refused)|by peer|timed? ?out|socket", re.I)


def _collective_failure(e: BaseException) -> bool:
    """A broken collective (gloo raises plain RuntimeErrors from inside autograd; NCCL / c10d raise DistError)."""
    return isinstance(e, torch.distributed.DistError) or bool(_COLLECTIVE_ERROR.search(str(e)))


def _kill_hook(rank: int) -> int | None:
    value = os.environ.get(KILL_ENV)
    if not value:
        return None
    try:
        r, s = (int(x) for x in value.split(":"))
    except ValueError:
        raise ValueError(f"{KILL_ENV}={value!r}: expected RANK:STEP") from None
    return s if r == rank else None


def train_distributed(config: TrainConfig, vla: Any | None = None,
                      on_step: Callable[[int, float], None] | None = None) -> TrainResult:
    """policy.train.train() on the engine: every rank runs this; rank 0 writes the outputs."""
    run = DistributedRun(config, vla)
    env = run.env
    kill_at = _kill_hook(env.rank)
    last_checkpoint: Path | None = run.resumed_from
    try:
        if env.is_main:
            log.info("training on %s: %s, global batch %d (%d per micro-batch x %d ranks x %d accumulated), "
                     "%d examples, %s", env.backend, run.strategy, run.global_batch, config.batch_size,
                     env.world_size, config.grad_accum, len(run.index), run.precision_note)
        first = len(run.losses) + 1
        bar = _progress(config.progress and env.is_main, (config.steps - first + 1) * run.global_batch,
                        "training", "sample")
        with bar:
            for step in range(first, config.steps + 1):
                try:
                    value = run.step()
                except RuntimeError as e:
                    if not _collective_failure(e):
                        raise
                    where = (f"resume with --resume {config.output} (newest checkpoint {last_checkpoint})"
                             if last_checkpoint else "no resumable checkpoint was written yet")
                    raise RankFailure(f"rank {env.rank} of {env.world_size}: a collective failed in step {step} "
                                      f"({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}): another "
                                      f"rank has most likely stopped; {where}") from e
                bar.update(run.global_batch)
                if on_step is not None:
                    on_step(step, value)
                if config.log_every and step % config.log_every == 0:
                    mean = float(np.mean(run.losses[-config.log_every:]))
                    bar.set_postfix(loss=f"{mean:.4f}", refresh=False)
                    if env.is_main and not config.progress:
                        log.info("step %d loss %.5f", step, mean)
                if config.save_every and step % config.save_every == 0 and step < config.steps:
                    run.save_intermediate(step)
                if config.checkpoint_every and (step % config.checkpoint_every == 0 or step == config.steps):
                    last_checkpoint = run.save_resumable()
                    if env.is_main:
                        log.info("resumable checkpoint: %s", last_checkpoint)
                if kill_at is not None and step == kill_at:
                    print(f"cogact-train: rank {env.rank}: {KILL_ENV} -> killing this rank after step {step}",
                          file=sys.stderr, flush=True)
                    os.kill(os.getpid(), signal.SIGKILL)
        return run.finish()
    finally:
        run.close()
        launch.shutdown(env)
