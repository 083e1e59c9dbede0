"""Fine-tune the CogACT action module (or the whole model) on recorded episodes.

Objective (paper, Sec. 3.3 / release): noise-prediction MSE; each example's chunk is diffused R times
(repeated_diffusion_steps, own noise and t ~ U{0..99}) with the backbone run once; the cognition feature is
swapped for the learned `uncondition` with p = 0.1 (CFG dropout); AdamW with a constant learning rate (2e-5 in
the paper) and gradient-norm clipping at 1.0.

Conditioning, per observation, in order of preference:
  * `cognition` stored in the episodes (precomputed features): trains the action module alone, on any CPU;
  * a full model (anything with `cognition(images, instructions) -> (B, 1, D)`, e.g. policy.vla.CogACT) run on
    the episodes' images: frozen backbone (action module only), or with `full_finetune` the backbone as well
    (the model then needs `cognition_features` with autograd).

Outputs under `output/`:
    dataset_statistics.json              {dataset_name: {...}} (from the episodes unless given)
    checkpoints/action_model.pt          {"model": {"action_model": net.* state dict}}  (released key layout)
    config.json                          the action module's architecture and the training settings
    intermediate/step-XXXXXX.pt          the same layout, every `save_every` steps (if > 0)
    loss_curve.png, losses.csv           the loss of every step (policy/loss_curve.py)
With a full model, the whole model is written too, under model/: the released layout for policy.vla.CogACT
(policy.vla.checkpoint.save_checkpoint_dir), one small_policy.pt for policy.small_backbone.SmallPolicy.

Speed on the CPU: for SmallPolicy the episodes' frames are decoded and resized once into a uint8 FrameCache
(policy/frame_cache.py; a step indexes it instead of running PIL per image); `precision` "auto" runs the forward
pass in bf16 autocast where the CPU has AMX / AVX512-BF16 (policy/cpu_precision.py), with the math attention kernel
(training_context); `threads` sets torch's intra-op threads; `progress` shows samples/s and the time left.

Beyond one process (torchrun, DDP / FSDP, gradient accumulation, resumable checkpoints, LoRA): policy/distributed/,
which `train()` hands the run to under torchrun or when one of its settings is given (TrainConfig.uses_engine);
TrainingRun's `_trainable` hook is where it freezes, adds LoRA and wraps the model before the optimizer exists.
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from torch import nn

from policy.action_model import ActionModel
from policy.cpu_precision import PRECISIONS, resolve_precision, training_context
from policy.distributed.launch import launched_by_torchrun
from policy.episodes import Episode, list_episodes, load_episode, load_episodes
from policy.frame_cache import FrameCache, default_cache_file, pixels_to_input
from policy.normalization import chunk_at, load_statistics, normalize, select_statistics
from policy.random_shift import random_shift
from policy.small_backbone import SmallPolicy, hash_words, save_small_policy
from policy.statistics import dataset_statistics, ensemble_window, motion_std, write_statistics
from policy.train_schedule import LR_SCHEDULES, WeightAverage, learning_rate_at

log = logging.getLogger(__name__)


@dataclass
class TrainConfig:
    episodes: Path | list[Path]  # one folder of episode_XXXX.npz, or several read as one dataset
    output: Path
    dataset_name: str = "custom_finetuning"
    model_type: str = "DiT-B"
    hidden_size: int | None = None
    depth: int | None = None
    num_heads: int | None = None
    init_checkpoint: Path | None = None  # released-layout .pt (or a directory with checkpoints/*.pt)
    statistics: Path | None = None  # reuse a dataset_statistics.json instead of computing one
    unnorm_key: str | None = None  # which dataset of `statistics` to normalize with
    steps: int = 1000
    batch_size: int = 32
    lr: float = 2e-5
    # policy/train_schedule.py: "constant" (the paper's) or "cosine" to 0 after `warmup_steps` of linear warm-up;
    # ema_decay > 0 saves the exponential moving average of the weights instead of the last step's (0: off)
    lr_schedule: str = "constant"
    warmup_steps: int = 0
    ema_decay: float = 0.0
    weight_decay: float = 0.0
    repeated_diffusion_steps: int = 4
    max_grad_norm: float = 1.0
    save_every: int = 0
    log_every: int = 10
    seed: int = 0
    device: str = "cpu"
    full_finetune: bool = False
    chunk_length: int = 16
    # speed (policy/frame_cache.py, policy/cpu_precision.py): bf16 autocast where the CPU computes bf16 natively
    # ("auto"; "fp32" / "bf16" force it), torch's intra-op threads (None: every CPU this process may run on), a
    # progress bar with samples/s and time left, the frame cache in memory up to max_cache_mb, else memory-mapped
    precision: str = "fp32"
    threads: int | None = None
    progress: bool = False
    max_cache_mb: int = 512
    math_attention: bool = True  # CPU: the math attention kernel (policy.cpu_precision.training_context)
    frame_cache: bool = True  # small model; False: decode and resize the batch's images every step (the old path)
    weights_dtype: str = "float32"  # small model file: "bfloat16" halves it (policy.small_backbone.save_small_policy)
    augment_shift_px: int = 0  # small model: shift each training frame by up to this many pixels (policy/random_shift.py)
    # Auxiliary chunk regression: loss += w * MSE(Linear(cognition), normalized chunk). The diffusion loss alone
    # gives the cognition feature a weak, noisy gradient (the DiT first learns the average chunk); a regression
    # head on the same feature asks it directly where this observation and instruction lead. Training only: the
    # head is not part of the saved model, inference is CogACT's DiT alone. 0: off.
    aux_chunk_weight: float = 0.0
    # Distributed / parameter-efficient training (policy/distributed/). All off by default: the single-process loop
    # above, exactly as before. Any of them set, or the process started by torchrun, runs policy.distributed's
    # engine: global batch = batch_size x world size x grad_accum, a deterministic per-(seed, step, micro-batch)
    # data order and randomness, DDP or FSDP (strategy "auto": DDP for the small model / an action model alone,
    # FSDP for the full CogACT), resumable checkpoints every `checkpoint_every` steps under output/resume/.
    strategy: str | None = None  # None | "auto" | "ddp" | "fsdp"
    grad_accum: int = 1
    resume: Path | None = None  # a run's output folder (its newest checkpoint) or one output/resume/step-N folder
    checkpoint_every: int = 0
    lora_rank: int = 0  # CogACT: LoRA adapters on the LLaMA projections (then LLM, vision and projector frozen)
    lora_alpha: float | None = None  # None: = lora_rank (scale 1)
    # CogACT with full_finetune under the engine: the parts kept frozen (None: the reference's default, the vision
    # backbone; () trains everything). The single-process loop ignores it, as before.
    freeze: tuple[str, ...] | None = None
    activation_checkpointing: bool = True  # engine: the LLaMA decoder layers, when the LLM is trained

    def uses_engine(self) -> bool:
        """Whether policy.distributed's engine runs this config (else the single-process loop)."""
        return (self.strategy is not None or self.grad_accum != 1 or self.resume is not None
                or self.checkpoint_every > 0 or self.lora_rank > 0 or self.freeze is not None
                or launched_by_torchrun())

    def validate(self) -> None:
        for name in ("steps", "batch_size", "repeated_diffusion_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not (self.lr > 0 and np.isfinite(self.lr)):
            raise ValueError(f"lr must be a positive number, got {self.lr}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule must be one of {', '.join(LR_SCHEDULES)}, got {self.lr_schedule!r}")
        if not 0 <= self.warmup_steps < self.steps:
            raise ValueError(f"warmup_steps must be in 0 .. steps - 1 ({self.steps - 1}), got {self.warmup_steps}")
        if self.warmup_steps and self.lr_schedule == "constant":
            raise ValueError("warmup_steps needs lr_schedule cosine (the constant schedule has no warm-up)")
        if not (self.ema_decay == 0.0 or 0.0 < self.ema_decay < 1.0):
            raise ValueError(f"ema_decay must be 0 (off) or in (0, 1), got {self.ema_decay}")
        if self.ema_decay and self.uses_engine():
            raise ValueError("ema_decay is for the single-process loop; the distributed engine does not average "
                             "weights")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {self.precision!r}")
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {self.threads}")
        if not (0.0 <= self.aux_chunk_weight < float("inf")):
            raise ValueError(f"aux_chunk_weight must be a finite number >= 0, got {self.aux_chunk_weight}")
        if not 0 <= self.augment_shift_px <= 32:
            raise ValueError(f"augment_shift_px must be in 0 .. 32, got {self.augment_shift_px}")
        if self.strategy not in (None, "auto", "ddp", "fsdp"):
            raise ValueError(f"strategy must be auto, ddp or fsdp, got {self.strategy!r}")
        for name in ("grad_accum",):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("checkpoint_every", "lora_rank"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.lora_alpha is not None and not (self.lora_alpha > 0 and np.isfinite(self.lora_alpha)):
            raise ValueError(f"lora_alpha must be a positive number, got {self.lora_alpha}")
        unknown = set(self.freeze or ()) - {"vision_backbone", "projector", "llm_backbone"}
        if unknown:
            raise ValueError(f"freeze: unknown part(s) {sorted(unknown)}; known: vision_backbone, projector, "
                             "llm_backbone")


@dataclass
class TrainResult:
    losses: list[float]
    checkpoint: Path
    statistics: Path
    ensemble_k: int
    seconds: float
    extra: dict[str, Any] = field(default_factory=dict)


class ChunkIndex:
    """All (episode, step) pairs; a training example is observation t with its normalized chunk t .. t+15."""

    def __init__(self, episodes: list[Episode], stats: Any, chunk_length: int = 16) -> None:
        self.episodes = episodes
        self.pairs = [(e, t) for e, ep in enumerate(episodes) for t in range(len(ep))]
        self.chunks = [
            np.stack([normalize(chunk_at(ep.actions, t, chunk_length), stats) for t in range(len(ep))])
            for ep in episodes
        ]

    def __len__(self) -> int:
        return len(self.pairs)

    def batch(self, indices: np.ndarray) -> tuple[torch.Tensor, list[tuple[int, int]]]:
        pairs = [self.pairs[i] for i in indices]
        actions = np.stack([self.chunks[e][t] for e, t in pairs])
        return torch.from_numpy(actions), pairs


def load_action_model_weights(model: ActionModel, path: Path) -> None:
    """Strict-load the `action_model` part of a released-layout checkpoint (.pt file or directory)."""
    p = Path(path)
    if p.is_dir():
        found = sorted((p / "checkpoints").glob("*.pt")) if (p / "checkpoints").is_dir() else sorted(p.glob("*.pt"))
        if len(found) != 1:
            raise FileNotFoundError(f"{p}: expected exactly one checkpoints/*.pt, found {len(found)}")
        p = found[0]
    ckpt = torch.load(p, map_location="cpu", weights_only=True)
    part = ckpt.get("model", ckpt).get("action_model") if isinstance(ckpt, dict) else None
    if part is None:
        raise KeyError(f"{p}: no ['model']['action_model'] state dict")
    model.load_state_dict(part, strict=True)


def _statistics_for(config: TrainConfig, episodes: list[Episode]) -> tuple[dict[str, Any], str]:
    if config.statistics is not None:
        stats = load_statistics(config.statistics)
        key = config.unnorm_key or (next(iter(stats)) if len(stats) == 1 else None)
        select_statistics(stats, key)  # validates / lists known keys
        return stats, key
    return {config.dataset_name: dataset_statistics(ep.actions for ep in episodes)}, config.dataset_name


def _cognition_fn(
    episodes: list[Episode], vla: Any | None, full_finetune: bool, device: torch.device
) -> tuple[Callable[[list[tuple[int, int]]], torch.Tensor], int]:
    if all(ep.cognition is not None for ep in episodes) and not full_finetune:
        dims = {ep.cognition.shape[1] for ep in episodes}
        if len(dims) != 1:
            raise ValueError(f"episodes disagree on the cognition width: {sorted(dims)}")

        def from_episodes(indices, pairs):
            feats = np.stack([episodes[e].cognition[t] for e, t in pairs])
            return torch.from_numpy(feats)[:, None].to(device)

        return from_episodes, dims.pop()
    if vla is None:
        raise ValueError(
            "episodes have no precomputed `cognition` features and no model was given to compute them from images "
            "(pass a full model, e.g. cogact-train --vla CHECKPOINT_DIR)"
        )
    if any(ep.images is None for ep in episodes):
        raise ValueError("computing cognition with the model needs `images` in every episode")
    fn = vla.cognition_features if full_finetune else vla.cognition

    def from_model(indices, pairs):
        images = [episodes[e].images[t] for e, t in pairs]
        instructions = [episodes[e].instruction for e, t in pairs]
        feats = fn(images, instructions).float()
        return feats if full_finetune else feats.clone()  # leave inference mode: a plain tensor for autograd

    return from_model, vla.action_model.token_size


def _save_action_model(model: ActionModel, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    sd = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    tmp = path.with_suffix(".tmp")
    torch.save({"model": {"action_model": sd}}, tmp)
    tmp.replace(path)
    return path


def _save_full_model(vla: Any, directory: Path, weights_dtype: str = "float32") -> Path:
    """The whole model in its own loadable format: the released layout for CogACT, one file for SmallPolicy."""
    if hasattr(vla, "vision_backbone") and hasattr(vla, "llm_backbone"):
        from policy.vla.checkpoint import save_checkpoint_dir  # the 7B model's code: only for a CogACT

        return save_checkpoint_dir(vla, directory, statistics=vla.statistics)

    if isinstance(vla, SmallPolicy):
        return save_small_policy(vla, directory / "small_policy.pt", weights_dtype)
    raise TypeError(f"do not know how to save a {type(vla).__name__}; its action module is in checkpoints/")


def _is_small_policy(vla: Any) -> bool:
    if vla is None:
        return False

    return isinstance(vla, SmallPolicy)


def _load_small_policy_data(config: TrainConfig, vla: Any, out: Path) -> tuple[list[Episode], FrameCache]:
    """The episodes without their images, and the images decoded and resized once into a FrameCache.

    One pass reads only the action arrays (to size the cache), the second one whole episode at a time."""
    paths = list_episodes(config.episodes)
    if not paths:
        raise FileNotFoundError(f"no episode_XXXX.npz files in {config.episodes}")
    lengths = []
    for p in paths:
        with np.load(p, allow_pickle=False) as data:
            if "actions" not in data.files:
                raise ValueError(f"{p}: missing ['actions'] (has {sorted(data.files)})")
            lengths.append(len(data["actions"]))
    episodes: list[Episode] = []

    def loader(p: Path) -> Callable[[], np.ndarray]:
        def load() -> np.ndarray:
            ep = load_episode(p)
            if ep.images is None:
                raise ValueError(f"{p}: training the small model end to end needs `images` in every episode")
            images, ep.images = ep.images, None
            episodes.append(ep)
            return images
        return load

    size = vla.config.image_size
    bar = _progress(config.progress, sum(lengths), "caching frames", "frame")
    try:
        cache = FrameCache.build([loader(p) for p in paths], lengths, size, default_cache_file(out, size),
                                 config.max_cache_mb * 2**20, on_frames=bar.update)
    finally:
        bar.close()
    return episodes, cache


def _progress(enabled: bool, total: int, desc: str, unit: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=not enabled, dynamic_ncols=True, smoothing=0.1)


def _small_policy_cognition(episodes: list[Episode], vla: Any, cache: FrameCache, full_finetune: bool,
                            device: torch.device, shift_px: int = 0, rng: np.random.Generator | None = None,
                            ) -> Callable[[np.ndarray, list[tuple[int, int]]], torch.Tensor]:
    """Cognition of SmallPolicy from the frame cache: no PIL, no per-image work in the step."""
    cfg = vla.config
    words = [hash_words(ep.instruction, cfg.text_buckets, cfg.max_words) for ep in episodes]

    def cognition(indices: np.ndarray, pairs: list[tuple[int, int]]) -> torch.Tensor:
        seqs = [words[e] for e, _ in pairs]
        ids = torch.zeros(len(seqs), max(len(s) for s in seqs), dtype=torch.long)
        for i, s in enumerate(seqs):
            ids[i, : len(s)] = torch.tensor(s)
        frames = cache.batch(indices)
        if shift_px:
            frames = random_shift(frames, shift_px, rng if rng is not None else np.random.default_rng())
        x = pixels_to_input(frames.to(device), vla.pixel_mean, vla.pixel_std)
        ids = ids.to(device)
        if full_finetune:
            return vla.backbone(x, ids, ids != 0)
        with torch.no_grad():
            return vla.backbone(x, ids, ids != 0)

    return cognition


class TrainingRun:
    """One training run, step by step (`train()` runs it to the end; `cogact-bench train` times single steps)."""

    writes_outputs = True  # policy.distributed's engine: rank 0 only
    global_batch: int  # examples per optimizer step (batch_size here; x world size x grad_accum in the engine)
    config_extra: dict[str, Any] = {}  # more facts for config.json["cogact_robot"] (the engine's layout)
    resumed_steps = 0  # steps of `losses` run before this process (the engine's --resume)

    def save_intermediate(self, step: int) -> None:
        """The --save-every files of this step (write_intermediate)."""
        with self.averaged_weights():
            write_intermediate(self, self.vla, self.model, step)

    def _trainable(self, params: list[nn.Parameter]) -> list[nn.Parameter]:
        """The parameters the optimizer steps (a hook: policy.distributed's engine freezes, adds LoRA and wraps the
        model for DDP / FSDP here, before the optimizer exists)."""
        return params

    def __init__(self, config: TrainConfig, vla: Any | None = None) -> None:
        config.validate()
        self.config = config
        self.vla = vla
        self.t_start = time.perf_counter()
        self.global_batch = config.batch_size
        if config.threads is not None:
            torch.set_num_threads(config.threads)
        self.precision, self.precision_note = resolve_precision(config.precision, config.device)
        torch.manual_seed(config.seed)
        self.rng = np.random.default_rng(config.seed)
        self.device = device = torch.device(config.device)
        self.out = out = Path(config.output)
        out.mkdir(parents=True, exist_ok=True)
        self.cache: FrameCache | None = None
        self.shift_rng = np.random.default_rng(config.seed + 1)  # the image shift's draws (small model)
        if config.frame_cache and _is_small_policy(vla) and (
                config.full_finetune or not _all_have_cognition(config.episodes)):
            episodes, self.cache = _load_small_policy_data(config, vla, out)
            cognition_of = _small_policy_cognition(episodes, vla, self.cache, config.full_finetune, device,
                                                   config.augment_shift_px, self.shift_rng)
            token_size = vla.action_model.token_size
        else:
            episodes = load_episodes(config.episodes)
            cognition_of, token_size = _cognition_fn(episodes, vla, config.full_finetune, device)
        self.episodes = episodes
        self.stats, self.key = _statistics_for(config, episodes)
        self.index = ChunkIndex(episodes, select_statistics(self.stats, self.key), config.chunk_length)
        self.cognition_of = cognition_of

        if vla is not None:
            model: ActionModel = vla.action_model
        else:
            model = ActionModel(config.model_type, token_size=token_size, hidden_size=config.hidden_size,
                                depth=config.depth, num_heads=config.num_heads,
                                future_action_window_size=config.chunk_length - 1)
        if config.init_checkpoint is not None:
            load_action_model_weights(model, config.init_checkpoint)
        if model.token_size != token_size:
            raise ValueError(f"cognition width {token_size} does not match the action module's token_size "
                             f"{model.token_size}")
        self.model = model
        model.to(device).train()
        params = list(model.parameters())
        if vla is not None and config.full_finetune:
            vla.train()
            params = [p for p in vla.parameters() if p.requires_grad]
        self.aux_head: nn.Linear | None = None
        self.aux_losses: list[float] = []
        if config.aux_chunk_weight > 0:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(config.seed + 2)
                self.aux_head = nn.Linear(token_size, config.chunk_length * model.in_channels).to(device)
            params = params + list(self.aux_head.parameters())
        self.params = params = self._trainable(params)
        self.optimizer = torch.optim.AdamW(params, lr=config.lr, weight_decay=config.weight_decay)
        aux_params = set() if self.aux_head is None else {id(p) for p in self.aux_head.parameters()}
        self.ema = (WeightAverage([p for p in params if id(p) not in aux_params], config.ema_decay)
                    if config.ema_decay > 0 else None)
        self.stats_path = (write_statistics(out, self.key, self.stats[self.key]) if self.writes_outputs
                           else out / "dataset_statistics.json")
        self.losses: list[float] = []
        self.generator = torch.Generator(device=device).manual_seed(config.seed)

    def step(self) -> float:
        """One optimizer step on a fresh random batch; returns its loss."""
        config = self.config
        indices = self.rng.integers(0, len(self.index), size=config.batch_size)
        actions, pairs = self.index.batch(indices)
        with training_context(self.precision, config.device, config.math_attention):
            cognition = self.cognition_of(indices, pairs)
            loss = self.model.loss(actions.to(self.device), cognition, config.repeated_diffusion_steps,
                                   generator=self.generator)
            total = loss
            if self.aux_head is not None:
                target = actions.to(self.device, torch.float32)
                predicted = self.aux_head(cognition.float().flatten(1)).view_as(target)
                aux = torch.nn.functional.mse_loss(predicted, target)
                total = loss + config.aux_chunk_weight * aux
                self.aux_losses.append(float(aux.detach()))
        self.optimizer.zero_grad(set_to_none=True)
        total.float().backward()
        if config.max_grad_norm > 0:
            torch.nn.utils.clip_grad_norm_(self.params, config.max_grad_norm)
        self.set_learning_rate(len(self.losses) + 1)
        self.optimizer.step()
        if self.ema is not None:
            self.ema.update()
        value = float(loss.detach())
        if not np.isfinite(value):
            raise FloatingPointError(f"loss became {value} at step {len(self.losses) + 1}; lower the learning rate")
        self.losses.append(value)
        return value

    def set_learning_rate(self, step: int) -> None:
        """The schedule's rate for optimizer step `step` (1-based), on every parameter group."""
        c = self.config
        lr = learning_rate_at(min(step, c.steps), c.steps, c.lr, c.lr_schedule, c.warmup_steps)
        for group in self.optimizer.param_groups:
            group["lr"] = lr

    def averaged_weights(self) -> contextlib.AbstractContextManager:
        """Inside: the model holds what gets saved (the weight average with ema_decay, else the last step's)."""
        return self.ema.swapped_in() if self.ema is not None else contextlib.nullcontext()

    def close(self) -> None:
        if self.cache is not None:
            self.cache.close()

    def finish(self) -> TrainResult:
        """Write the final checkpoint, config.json, the loss curve (PNG + CSV) and, with a model, the model."""
        from policy.loss_curve import write_loss_csv, write_loss_curve  # matplotlib: only when a curve is drawn

        config, model, vla, out, key, stats = self.config, self.model, self.vla, self.out, self.key, self.stats
        losses = self.losses
        model.eval()
        extra: dict[str, Any] = {"precision": self.precision, "precision_note": self.precision_note,
                                 "threads": torch.get_num_threads()}
        if self.cache is not None:
            extra["frame_cache"] = {"frames": len(self.cache), "image_size": self.cache.image_size,
                                    "mib": round(self.cache.nbytes / 2**20, 1),
                                    "memory_mapped": self.cache.file is not None}
        if self.ema is not None:
            extra["weights"] = f"exponential moving average, decay {config.ema_decay}"
        with self.averaged_weights():
            checkpoint = _save_action_model(model, out / "checkpoints" / "action_model.pt")
            if vla is not None:
                vla.eval()
                vla.statistics = {**getattr(vla, "statistics", {}), key: stats[key]}
                extra["model"] = str(_save_full_model(vla, out / "model", config.weights_dtype))
        k = ensemble_window(motion_std(stats[key])) if motion_std(stats[key]) > 0 else 1
        seconds = time.perf_counter() - self.t_start
        samples = (len(losses) - self.resumed_steps) * self.global_batch
        settings = {k2: _json_value(v) for k2, v in asdict(config).items()}
        (out / "config.json").write_text(json.dumps({
            "vla": {"action_model_type": model.model_type},
            "cogact_robot": {
                "action_model": {"model_type": model.model_type, "token_size": model.token_size,
                                 "hidden_size": model.hidden_size, "depth": model.depth, "num_heads": model.num_heads,
                                 "future_action_window_size": model.future_action_window_size},
                "training": settings,
                "unnorm_key": key,
                "adaptive_ensemble_k": k,
                "final_loss": float(np.mean(losses[-max(1, min(10, len(losses))):])) if losses else None,
                "precision": self.precision,
                "seconds": round(seconds, 1),
                "samples_per_s": round(samples / seconds, 2) if seconds > 0 else None,
                **self.config_extra,
            },
        }, indent=2))
        if losses:
            extra["loss_curve"] = str(write_loss_curve(
                losses, out / "loss_curve.png",
                f"{model.model_type}, batch {config.batch_size}, {self.precision}, {len(losses)} steps"))
            extra["loss_csv"] = str(write_loss_csv(losses, out / "losses.csv"))
        self.close()
        return TrainResult(losses=losses, checkpoint=checkpoint, statistics=self.stats_path, ensemble_k=k,
                           seconds=seconds, extra=extra)


def write_intermediate(run: "TrainingRun", vla: Any, action_model: ActionModel, step: int) -> None:
    """intermediate/step-N.pt (the action model), the small model whole beside it (an interrupted run keeps a
    usable model), and the loss so far."""
    _save_action_model(action_model, run.out / "intermediate" / f"step-{step:06d}.pt")
    if _is_small_policy(vla):
        vla.statistics = {**vla.statistics, run.key: run.stats[run.key]}
        _save_full_model(vla, run.out / "intermediate" / f"step-{step:06d}", run.config.weights_dtype)
    _write_loss_so_far(run, step)


def _write_loss_so_far(run: "TrainingRun", step: int) -> None:
    """The loss curve and CSV up to `step`, beside the run (finish() overwrites them with the whole run's)."""
    from policy.loss_curve import write_loss_csv, write_loss_curve  # matplotlib: only when a curve is drawn

    write_loss_curve(run.losses, run.out / "loss_curve.png",
                     f"{run.model.model_type}, batch {run.config.batch_size}, {run.precision}, {step} steps so far")
    write_loss_csv(run.losses, run.out / "losses.csv")


def _json_value(v: Any) -> Any:
    if isinstance(v, Path):
        return str(v)
    if isinstance(v, (list, tuple)):
        return [_json_value(x) for x in v]
    return v


def _all_have_cognition(folder: "Path | list[Path]") -> bool:
    for p in list_episodes(folder):
        with np.load(p, allow_pickle=False) as data:
            if "cognition" not in data.files:
                return False
    return True


def train(
    config: TrainConfig,
    vla: Any | None = None,
    on_step: Callable[[int, float], None] | None = None,
) -> TrainResult:
    """Run the fine-tuning loop; returns the per-step losses and where the results were written.

    Under torchrun, or with any of strategy / grad_accum / resume / checkpoint_every / lora_rank / freeze set,
    policy.distributed.engine runs it (TrainConfig.uses_engine)."""
    if config.uses_engine():
        from policy.distributed.engine import train_distributed  # the engine imports this module

        return train_distributed(config, vla, on_step)
    run = TrainingRun(config, vla)
    try:
        log.info("training in %s, %d threads, %d examples", run.precision_note, torch.get_num_threads(), len(run.index))
        bar = _progress(config.progress, config.steps * config.batch_size, "training", "sample")
        with bar:
            for step in range(1, config.steps + 1):
                value = run.step()
                bar.update(config.batch_size)
                if on_step is not None:
                    on_step(step, value)
                if config.log_every and step % config.log_every == 0:
                    mean = float(np.mean(run.losses[-config.log_every:]))
                    bar.set_postfix(loss=f"{mean:.4f}", refresh=False)
                    if not config.progress:
                        log.info("step %d loss %.5f", step, mean)
                if config.save_every and step % config.save_every == 0 and step < config.steps:
                    run.save_intermediate(step)
        return run.finish()
    finally:
        run.close()
