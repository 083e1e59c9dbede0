"""Load and write CogACT checkpoint directories in the released layout, from LOCAL paths only.

Layout (as the released CogACT-Small/Base/Large repositories):
    <dir>/config.json                 {"vla": {"base_vlm": "prism-dinosiglip-224px+7b", ...}, ...}
    <dir>/dataset_statistics.json     {unnorm_key: {"action": {mean, std, max, min, q01, q99, mask}, ...}, ...}
    <dir>/checkpoints/<one>.pt        {"model": {"vision_backbone": {...}, "llm_backbone": {...},
                                                 "projector": {...}, "action_model": {...}[, "ema_diffusion": {...}]}}
    <dir>/tokenizer/                  (optional here; else pass tokenizer_path: a local Llama-2-7b-hf tokenizer,
                                       checked to fit the LLM on load: policy/vla/tokenizer_fit.py)
State-dict prefixes: vision_backbone: dino_featurizer.* / siglip_featurizer.*; llm_backbone: llm.model.* /
llm.lm_head.*; projector: projector.{0,2,4}.*; action_model: net.*.

Required and optional parts follow the reference loader (CogACT's `load_vla` / Prismatic's `from_pretrained`): it
asserts `projector` and `llm_backbone`; `vision_backbone` is loaded when present (else the towers keep their
pretrained timm weights, which here must come from a local file: `vision_weights=`); `action_model` is loaded when
present (else the reference starts a new one, for fine-tuning: `new_action_model=True`; serving refuses).

Loading builds the model on the meta device and assigns the checkpoint tensors (torch.load with mmap), so a 7B
checkpoint is not copied into a second randomly initialised model first. A directory written by
`save_checkpoint_dir` also records its architecture in config.json["cogact_robot"]["architecture"], which is how
tiny test models (whose base_vlm is not a released one) load back.
"""

from __future__ import annotations

import json
import logging
from dataclasses import replace
from pathlib import Path
from typing import Any

import torch
from torch import nn

from policy.action_model.dit import ACTION_MODEL_CONFIGS
from policy.normalization import load_statistics
from policy.vla.config import KNOWN_BASE_VLMS, ActionModelSpec, VLAArchitecture
from policy.vla.language import PromptTokenizer
from policy.vla.model import CogACT, build_action_model
from policy.vla.tokenizer_fit import check_tokenizer_fits, where_to_get_tokenizer

PARTS = ("vision_backbone", "llm_backbone", "projector", "action_model")
REQUIRED_PARTS = ("llm_backbone", "projector")  # what the reference asserts; the others are optional there too
EMA_PART = "ema_diffusion"
ARCH_KEY = "cogact_robot"
MAX_KEYS_LISTED = 8
# Non-persistent buffers that some older transformers versions did write into state dicts; recomputed here.
IGNORED_KEY_SUFFIXES = ("rotary_emb.inv_freq",)
logger = logging.getLogger(__name__)


class CheckpointError(ValueError):
    """A checkpoint directory is missing a file, has the wrong layout, or its weights do not fit the model."""


def find_weights_file(directory: Path) -> Path:
    ckpt_dir = directory / "checkpoints"
    if not ckpt_dir.is_dir():
        raise CheckpointError(f"{directory}: no checkpoints/ folder (expected checkpoints/<name>.pt)")
    files = sorted(ckpt_dir.glob("*.pt"))
    if len(files) != 1:
        found = ", ".join(f.name for f in files) or "none"
        raise CheckpointError(f"{ckpt_dir}: expected exactly one *.pt file, found {len(files)} ({found})")
    return files[0]


def read_config(directory: Path) -> dict[str, Any]:
    path = directory / "config.json"
    if not path.is_file():
        raise CheckpointError(f"{directory}: config.json not found")
    try:
        config = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(config, dict) or not isinstance(config.get("vla"), dict) or "base_vlm" not in config["vla"]:
        raise CheckpointError(f"{path}: expected a \"vla\" object with \"base_vlm\" (as in the released config.json)")
    return config


def read_weights(path: Path) -> dict[str, dict[str, torch.Tensor]]:
    """torch.load (weights only, memory-mapped) and check the {"model": {part: state_dict}} layout."""
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except Exception as exc:  # a truncated or non-torch file: say which file
        raise CheckpointError(f"{path}: cannot be read as a torch checkpoint ({type(exc).__name__}: {exc})") from exc
    if not isinstance(blob, dict) or not isinstance(blob.get("model"), dict):
        keys = sorted(blob) if isinstance(blob, dict) else type(blob).__name__
        raise CheckpointError(f"{path}: wrong layout, expected {{\"model\": {{...}}}} at the top, found {keys}")
    model = blob["model"]
    missing = [p for p in REQUIRED_PARTS if p not in model]
    if missing:
        raise CheckpointError(
            f"{path}: wrong layout, checkpoint[\"model\"] lacks {missing} (has {sorted(model)}; needs "
            f"{list(REQUIRED_PARTS)}, and usually {[p for p in PARTS if p not in REQUIRED_PARTS]})"
        )
    for part, sd in model.items():
        if not isinstance(sd, dict) or not all(isinstance(v, torch.Tensor) for v in sd.values()):
            raise CheckpointError(f"{path}: wrong layout, checkpoint[\"model\"][{part!r}] is not a state dict")
    return model


def infer_action_model_type(action_sd: dict[str, torch.Tensor]) -> tuple[str | None, int, int]:
    """(named DiT size or None, hidden, depth) from the weights: x_embedder width and the number of blocks."""
    try:
        hidden = int(action_sd["net.x_embedder.linear.weight"].shape[0])
    except KeyError as exc:
        raise CheckpointError("action_model state dict has no net.x_embedder.linear.weight") from exc
    depth = len({k.split(".")[2] for k in action_sd if k.startswith("net.blocks.")})
    for name, cfg in ACTION_MODEL_CONFIGS.items():
        if (cfg.hidden_size, cfg.depth) == (hidden, depth):
            return name, hidden, depth
    return None, hidden, depth


def resolve_architecture(
    config: dict[str, Any], action_sd: dict[str, torch.Tensor] | None, action_model_type: str | None = None
) -> VLAArchitecture:
    """The architecture from config.json, with the DiT size read from the action_model weights (or, for a
    checkpoint without them, from `action_model_type` / config.json's "action_model_type")."""
    base_vlm = config["vla"]["base_vlm"]
    block = config.get(ARCH_KEY)
    recorded = block.get("architecture") if isinstance(block, dict) else None
    if recorded is not None:
        try:
            arch = VLAArchitecture.from_dict(recorded)
        except ValueError as exc:
            raise CheckpointError(f"config.json[{ARCH_KEY!r}][\"architecture\"]: {exc}") from exc
    elif base_vlm in KNOWN_BASE_VLMS:
        arch = KNOWN_BASE_VLMS[base_vlm]
    else:
        raise CheckpointError(f"base_vlm {base_vlm!r} unknown; known: {', '.join(sorted(KNOWN_BASE_VLMS))}")
    requested = action_model_type or config["vla"].get("action_model_type")
    if action_sd is None and recorded is None:
        if not requested:
            raise CheckpointError("the checkpoint has no action_model weights and config.json names no "
                                  "action_model_type: pass action_model_type= (DiT-S, DiT-B or DiT-L)")
        return replace(arch, action=ActionModelSpec(model_type=requested))
    if recorded is not None:
        if requested and requested != arch.action.model_type:
            raise CheckpointError(f"action_model_type {requested!r} requested, config.json records "
                                  f"{arch.action.model_type!r}")
        return arch
    inferred, hidden, depth = infer_action_model_type(action_sd)
    if inferred is None:
        raise CheckpointError(f"action_model weights have {depth} blocks of width {hidden}: no DiT size matches "
                              f"(known: {', '.join(f'{k} {v.depth}x{v.hidden_size}' for k, v in ACTION_MODEL_CONFIGS.items())})")
    if requested and requested != inferred:
        raise CheckpointError(f"action_model_type {requested!r} requested, but the checkpoint's action module is "
                              f"{inferred} ({depth} blocks, width {hidden})")
    return VLAArchitecture(base_vlm=arch.base_vlm, dino=arch.dino, siglip=arch.siglip, llm=arch.llm,
                           action=ActionModelSpec(model_type=inferred), image_resize_strategy=arch.image_resize_strategy)


def find_tokenizer(directory: Path, tokenizer_path: "str | Path | None") -> Path:
    if tokenizer_path is not None:
        return Path(tokenizer_path)
    for candidate in (directory / "tokenizer", directory):
        if (candidate / "tokenizer.json").is_file() or (candidate / "tokenizer.model").is_file():
            return candidate
    raise CheckpointError(
        f"{directory}: no tokenizer found (looked in tokenizer/ and the directory itself); it needs "
        + where_to_get_tokenizer() + " (in Python: tokenizer_path=)"
    )


def _describe(keys: list[str]) -> str:
    shown = ", ".join(keys[:MAX_KEYS_LISTED])
    return f"{shown}{f', ... ({len(keys)} in all)' if len(keys) > MAX_KEYS_LISTED else ''}"


def assign_part(module: nn.Module, state: dict[str, torch.Tensor], part: str) -> None:
    """Strict key and shape check, then load_state_dict(assign=True) so the module takes the tensors as they are."""
    expected = module.state_dict()
    state = {k: v for k, v in state.items() if not k.endswith(IGNORED_KEY_SUFFIXES)}
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        lines = [f"{part}: state dict does not match the model"]
        if missing:
            lines.append(f"missing keys: {_describe(missing)}")
        if unexpected:
            lines.append(f"unexpected keys: {_describe(unexpected)}")
        raise CheckpointError("; ".join(lines))
    wrong = [f"{k} {tuple(state[k].shape)} vs model {tuple(v.shape)}" for k, v in expected.items()
             if tuple(state[k].shape) != tuple(v.shape)]
    if wrong:
        raise CheckpointError(f"{part}: shape mismatch: {_describe(wrong)}")
    module.load_state_dict(state, strict=True, assign=True)


def _materialize_buffers(model: CogACT) -> None:
    """Recreate non-persistent buffers left on the meta device (LLaMA's rotary inv_freq) on the CPU."""
    model.llm_backbone.reset_rotary("cpu")
    left = [n for n, t in list(model.named_parameters()) + list(model.named_buffers()) if t.is_meta]
    if left:
        raise CheckpointError(f"tensors not provided by the checkpoint: {_describe(left)}")


def load_cogact(
    path: "str | Path",
    tokenizer_path: "str | Path | None" = None,
    device: "torch.device | str" = "cpu",
    backbone_dtype: torch.dtype | None = None,
    use_ema: bool = False,
    action_model_type: str | None = None,
    center_crop: bool = False,
    square_crop: bool = True,
    cfg_scale: float = 1.5,
    ddim_steps: int = 10,
    vision_weights: "str | Path | None" = None,
    new_action_model: bool = False,
) -> CogACT:
    """A ready-to-run CogACT from a released (or save_checkpoint_dir) directory on local disk.

    `tokenizer_path`: a local LLaMA-2 tokenizer folder, when the checkpoint holds none (the released ones do not);
    it must fit the LLM's embedding (tokenizer_fit.py). `vision_weights`: a local file with the vision towers' state
    dict (dino_featurizer.* / siglip_featurizer.*), for a checkpoint saved without them. `new_action_model`: start a
    freshly initialised DiT when the checkpoint has none (fine-tuning only; predictions from it are noise).
    """
    directory = Path(path)
    if not directory.is_dir():
        raise CheckpointError(f"checkpoint directory not found: {directory}")
    config = read_config(directory)
    stats_path = directory / "dataset_statistics.json"
    if not stats_path.is_file():
        raise CheckpointError(f"{directory}: dataset_statistics.json not found")
    try:
        statistics = load_statistics(stats_path)
    except ValueError as exc:
        raise CheckpointError(str(exc)) from exc
    weights_path = find_weights_file(directory)
    tokenizer_dir = find_tokenizer(directory, tokenizer_path)
    tokenizer = PromptTokenizer.from_directory(tokenizer_dir)
    weights = read_weights(weights_path)
    arch = resolve_architecture(config, weights.get("action_model"), action_model_type)
    try:
        check_tokenizer_fits(len(tokenizer), tokenizer.pad_id, arch.llm, tokenizer_dir)
    except ValueError as exc:
        raise CheckpointError(str(exc)) from None
    vision_state = _vision_state(weights, weights_path, vision_weights)
    action_part = _action_part(weights, weights_path, use_ema, new_action_model)
    with torch.device("meta"):
        model = CogACT(arch, statistics=statistics, model_id=directory.name, center_crop=center_crop,
                       square_crop=square_crop, cfg_scale=cfg_scale, ddim_steps=ddim_steps)
    assign_part(model.vision_backbone, vision_state, "vision_backbone")
    assign_part(model.llm_backbone, weights["llm_backbone"], "llm_backbone")
    assign_part(model.projector, weights["projector"], "projector")
    if action_part is None:
        model.action_model = build_action_model(arch)  # on the CPU, outside the meta device: real initial weights
        logger.warning("%s: no action_model weights; started a new DiT (%s) for fine-tuning", weights_path,
                       arch.action.model_type)
    else:
        assign_part(model.action_model, weights[action_part], action_part)
    _materialize_buffers(model)
    model.set_tokenizer(tokenizer)
    model.eval()
    return model.set_precision(device, backbone_dtype)


def _vision_state(weights: dict[str, dict[str, torch.Tensor]], weights_path: Path,
                  vision_weights: "str | Path | None") -> dict[str, torch.Tensor]:
    """The vision towers' state dict: the checkpoint's own, else the local `vision_weights` file."""
    if "vision_backbone" in weights:
        if vision_weights is not None:
            raise CheckpointError(f"{weights_path} holds vision_backbone weights; vision_weights={vision_weights} "
                                  "would replace them: pass one")
        return weights["vision_backbone"]
    if vision_weights is None:
        raise CheckpointError(
            f"{weights_path}: no vision_backbone weights (saved with a frozen vision backbone). The reference then "
            "uses the timm-pretrained towers (vit_large_patch14_reg4_dinov2.lvd142m and "
            "vit_so400m_patch14_siglip_224), which are not downloaded here: pass vision_weights= a local file with "
            "their state dict (keys dino_featurizer.* and siglip_featurizer.*)")
    path = Path(vision_weights)
    if not path.is_file():
        raise CheckpointError(f"vision_weights file not found: {path}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except Exception as exc:
        raise CheckpointError(f"{path}: cannot be read as a torch file ({type(exc).__name__}: {exc})") from exc
    if isinstance(blob, dict) and isinstance(blob.get("model"), dict):  # a released-layout .pt: take its towers
        blob = blob["model"].get("vision_backbone", blob["model"])
    if not isinstance(blob, dict) or not all(isinstance(v, torch.Tensor) for v in blob.values()):
        raise CheckpointError(f"{path}: expected a state dict of the vision towers")
    return blob


def _action_part(weights: dict[str, dict[str, torch.Tensor]], weights_path: Path, use_ema: bool,
                 new_action_model: bool) -> str | None:
    """Which part holds the DiT weights to load (None: the checkpoint has none and a new DiT is wanted)."""
    if use_ema:
        if EMA_PART not in weights:
            raise CheckpointError(f"{weights_path}: use_ema requested but the checkpoint has no {EMA_PART!r} weights")
        return EMA_PART
    if "action_model" in weights:
        return "action_model"
    if not new_action_model:
        raise CheckpointError(
            f"{weights_path}: no action_model weights (a VLM-only checkpoint). The reference starts a new DiT then, "
            "which is only useful for fine-tuning: cogact-train --vla does (new_action_model=True); serving refuses")
    return None


def save_checkpoint_dir(
    model: CogACT,
    path: "str | Path",
    config: dict[str, Any] | None = None,
    statistics: dict[str, Any] | None = None,
    checkpoint_name: str = "cogact.pt",
    include_ema: bool = False,
) -> Path:
    """Write `model` in the released layout (config.json, dataset_statistics.json, checkpoints/<name>.pt, tokenizer/).

    `config` (e.g. a released config.json) is kept as given; its "vla" block is created if missing and the
    model's architecture is recorded under config["cogact_robot"]["architecture"].
    """
    directory = Path(path)
    (directory / "checkpoints").mkdir(parents=True, exist_ok=True)
    if any((directory / "checkpoints").glob("*.pt")):
        raise CheckpointError(f"{directory}/checkpoints already holds a .pt file; write to an empty directory")
    config = json.loads(json.dumps(config or {}))
    config.setdefault("vla", {})
    config["vla"].setdefault("base_vlm", model.arch.base_vlm)
    config["vla"].setdefault("action_model_type", model.arch.action.model_type)
    config[ARCH_KEY] = {"architecture": model.arch.to_dict()}
    stats = statistics if statistics is not None else model.statistics
    (directory / "config.json").write_text(json.dumps(config, indent=2))
    (directory / "dataset_statistics.json").write_text(json.dumps(_jsonable(stats), indent=2))
    parts = {
        "vision_backbone": model.vision_backbone.state_dict(),
        "llm_backbone": model.llm_backbone.state_dict(),
        "projector": model.projector.state_dict(),
        "action_model": model.action_model.state_dict(),
    }
    if include_ema:
        parts[EMA_PART] = model.action_model.state_dict()
    parts = {k: {n: t.detach().cpu().contiguous() for n, t in sd.items()} for k, sd in parts.items()}
    torch.save({"model": parts}, directory / "checkpoints" / checkpoint_name)
    if model.tokenizer is not None:
        model.tokenizer.save(directory / "tokenizer")
    return directory


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if hasattr(obj, "tolist"):
        return obj.tolist()
    return obj


def describe_checkpoint(path: "str | Path") -> dict[str, Any]:
    """What a checkpoint directory holds, without building the model: base_vlm, DiT size, unnorm keys, and the
    parameter count of each part (the .pt is memory-mapped, so this is cheap even for 7B). Raises CheckpointError
    for the same layout problems load_cogact reports."""
    directory = Path(path)
    if not directory.is_dir():
        raise CheckpointError(f"checkpoint directory not found: {directory}")
    config = read_config(directory)
    weights_path = find_weights_file(directory)
    weights = read_weights(weights_path)
    inferred, hidden, depth = infer_action_model_type(weights["action_model"])
    stats_path = directory / "dataset_statistics.json"
    unnorm_keys = sorted(json.loads(stats_path.read_text())) if stats_path.is_file() else []
    return {
        "directory": str(directory),
        "weights": weights_path.name,
        "base_vlm": config["vla"]["base_vlm"],
        "action_model": inferred or f"custom ({depth} blocks, width {hidden})",
        "parts": {part: sum(t.numel() for t in sd.values()) for part, sd in weights.items()},
        "has_ema": EMA_PART in weights,
        "unnorm_keys": unnorm_keys,
    }
