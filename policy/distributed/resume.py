"""Resumable training checkpoints: output/resume/step-NNNNNN/ (and output/resume/latest naming the newest).

    step-NNNNNN/.metadata, __R_0.distcp     model + optimizer state, torch.distributed.checkpoint (DCP): every
                                            rank writes its own shards (FSDP) or rank 0 the replicated tensors
                                            (DDP); loading reshards, so a run may resume on another world size
    step-NNNNNN/train_state.json            step, the sampler position (policy/distributed/sampler.py), the loss
                                            curve so far, the layout it was written by

No RNG state is saved: every random draw of a step derives from (seed, step, micro-batch), so a resumed run draws
what the uninterrupted one would have. A checkpoint is written to step-NNNNNN.partial and renamed when complete
(a rank killed while writing leaves no half checkpoint behind `latest`); the newest KEEP are kept. With several
nodes the output folder must be one shared filesystem (every rank writes its shards into it).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import torch
from torch import nn

from policy.distributed.launch import DistEnv, barrier

RESUME_DIR = "resume"
STATE_FILE = "train_state.json"
LATEST = "latest"
KEEP = 2
FORMAT = "cogact-robot/train-state"


def step_dir(output: Path, step: int) -> Path:
    return Path(output) / RESUME_DIR / f"step-{step:06d}"


def save_training_checkpoint(model: nn.Module, optimizer: torch.optim.Optimizer, env: DistEnv, output: Path,
                             step: int, state: dict[str, Any], keep: int = KEEP) -> Path:
    """Write step `step`'s checkpoint (every rank calls this); returns its folder."""
    import torch.distributed.checkpoint as dcp
    from torch.distributed.checkpoint.state_dict import get_state_dict

    final = step_dir(output, step)
    partial = final.with_name(final.name + ".partial")
    if env.is_main:
        shutil.rmtree(partial, ignore_errors=True)
        partial.mkdir(parents=True)
    barrier(env)
    model_sd, optim_sd = get_state_dict(model, optimizer)
    dcp.save({"model": model_sd, "optim": optim_sd}, checkpoint_id=str(partial))
    barrier(env)  # every rank's shards are on disk
    if env.is_main:
        (partial / STATE_FILE).write_text(json.dumps({"format": FORMAT, "step": step, **state}, indent=1))
        if final.exists():
            shutil.rmtree(final)
        partial.rename(final)
        latest = final.parent / LATEST
        tmp = latest.with_name(LATEST + ".tmp")
        tmp.write_text(final.name + "\n")
        os.replace(tmp, latest)
        done = sorted(p for p in final.parent.glob("step-*") if p.is_dir() and not p.name.endswith(".partial"))
        for old in done[:-keep] if keep > 0 else []:
            shutil.rmtree(old, ignore_errors=True)
    barrier(env)
    return final


def find_checkpoint(path: Path) -> Path:
    """A checkpoint folder from what --resume names: the folder itself, a run's output folder, or its resume/."""
    path = Path(path)
    if (path / STATE_FILE).is_file():
        return path
    for base in (path / RESUME_DIR, path):
        latest = base / LATEST
        if latest.is_file():
            found = base / latest.read_text().strip()
            if (found / STATE_FILE).is_file():
                return found
            raise FileNotFoundError(f"{latest} names {found.name}, which is not a complete checkpoint")
    if not path.exists():
        raise FileNotFoundError(f"--resume {path}: no such file or folder")
    raise FileNotFoundError(f"--resume {path}: no training checkpoint there (expected a run's output folder with "
                            f"{RESUME_DIR}/{LATEST}, or a {RESUME_DIR}/step-NNNNNN folder with {STATE_FILE})")


def load_training_checkpoint(model: nn.Module, optimizer: torch.optim.Optimizer, path: Path) -> dict[str, Any]:
    """Load model + optimizer state into the (wrapped) model and its optimizer; returns train_state.json."""
    import torch.distributed.checkpoint as dcp
    from torch.distributed.checkpoint.state_dict import get_state_dict, set_state_dict

    state = json.loads((Path(path) / STATE_FILE).read_text())
    if state.get("format") != FORMAT:
        raise ValueError(f"{path / STATE_FILE}: not a cogact-train training state")
    model_sd, optim_sd = get_state_dict(model, optimizer)  # the structure (and shards) to load into
    target = {"model": model_sd, "optim": optim_sd}
    try:
        dcp.load({"model": model_sd}, checkpoint_id=str(path))  # every weight, strictly
        # the optimizer's: get_state_dict gave a fresh optimizer state for every trainable parameter (a zero-lr
        # step), AdamW saved none for those that never had a gradient (the DiT's unused history embedder)
        dcp.load({"optim": optim_sd}, checkpoint_id=str(path),
                 planner=dcp.DefaultLoadPlanner(allow_partial_load=True))
    except Exception as exc:
        raise ValueError(f"{path}: the checkpoint does not fit this model / optimizer ({type(exc).__name__}: "
                         f"{str(exc).splitlines()[0] if str(exc) else ''}); same model, LoRA and freeze settings "
                         "are needed to resume") from exc
    set_state_dict(model, optimizer, model_state_dict=target["model"], optim_state_dict=target["optim"])
    return state
