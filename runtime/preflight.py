"""Pre-flight: every input of a cogact-run session is checked before the simulator starts or the driver connects.

The robot YAML itself was checked by runtime/config (schema + loader). What is left, each with the loader the session
itself uses, so a check cannot pass here and fail later:

    command line   --policy (its form), --duration (finite, > 0), --seed (>= 0)
    instruction    non-empty, with at least one word; in a sim profile, one the scene's task checker understands
                   (sim_mocks/tasks.py, against the objects of the YAML's sim.scene)
    calibration    calibration.file read and checked as the session reads it (runtime.app.load_t_base_cam)
    policy         scripted: only in a sim profile; small_model: the file loads (policy/small_backbone.py);
                   checkpoint: the folder loads as a released CogACT checkpoint (policy/vla/checkpoint.py);
                   for both, policy.unnorm_key names one of the model's datasets, and the ensemble can be built
                   (an adaptive ensemble without horizon_k takes K from the model's statistics; the scripted
                   policy has none)
    remote         nothing here: whether a server answers is a start-up check of its own

Each problem is a PreflightError (a ConfigError: exit code 2) with one printable line naming where the value came
from (file and field, or the command-line option) and what was expected. The in-process model loaded for the
check is handed on to the session, so a checkpoint is read once.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from policy.vla.tokenizer_fit import where_to_get_tokenizer
from runtime.config.load import ConfigError, LoadedConfig
from runtime.config.schema import RobotConfig
from runtime.ensemble.factory import build_ensembler
from sim_mocks.scenes.registry import scene_spec
from sim_mocks.tasks import UnknownTaskError, parse_instruction

_WORD = re.compile(r"[A-Za-z0-9]+")


class PreflightError(ConfigError):
    """An input of the session that cannot be used; nothing was started. The message is printable as is."""


@dataclass(frozen=True)
class Preflight:
    cfg: RobotConfig  # the robot config with the --policy override applied
    instruction: str  # the instruction the session (and the simulator's task checker) runs
    policy: Any = None  # the in-process model (small_model / checkpoint) already loaded, else None


def preflight(loaded: LoadedConfig, args: Any) -> Preflight:
    """Check every input of a session; raise PreflightError on the first that cannot be used."""
    cfg = _apply_policy_override(loaded, getattr(args, "policy", None))
    precision = getattr(args, "precision", None)
    if precision is not None:  # --precision: argparse has checked the value
        cfg = cfg.model_copy(update={"policy": cfg.policy.model_copy(update={"precision": precision})})
    _check_duration(getattr(args, "duration", None))
    _check_seed(getattr(args, "seed", None))
    instruction = _check_instruction(loaded, cfg, getattr(args, "instruction", None))
    _check_calibration(loaded, cfg)
    policy = _load_policy(loaded, cfg, getattr(args, "policy", None))
    return Preflight(cfg=cfg, instruction=instruction, policy=policy)


# ------------------------------------------------------------------------------------------------ command line
def _apply_policy_override(loaded: LoadedConfig, override: str | None) -> RobotConfig:
    from runtime.app import LaunchError, resolve_policy_override  # import cycle: runtime.app imports this module

    try:
        return resolve_policy_override(loaded.config, override)
    except LaunchError as e:
        raise PreflightError(str(e)) from None


def _check_duration(duration: float | None) -> None:
    if duration is not None and not (math.isfinite(duration) and duration > 0.0):
        raise PreflightError(f"--duration {duration}: expected a finite number of seconds above 0 "
                             "(leave it out to run until the task is done)")


def _check_seed(seed: int | None) -> None:
    if seed is not None and seed < 0:
        raise PreflightError(f"--seed {seed}: expected a non-negative integer (the scene layout's random seed)")


# ------------------------------------------------------------------------------------------------ instruction
def _check_instruction(loaded: LoadedConfig, cfg: RobotConfig, from_args: str | None) -> str:
    """The session's instruction: --instruction, else policy.instruction, else sim.task (as build_and_run picks)."""
    if from_args:
        instruction, where = from_args, "--instruction"
    elif cfg.policy.instruction:
        instruction, where = cfg.policy.instruction, f"{loaded.path}: policy.instruction"
    elif cfg.sim is not None and cfg.sim.task:
        instruction, where = cfg.sim.task, f"{loaded.path}: sim.task"
    else:
        raise PreflightError("no instruction: pass --instruction or set policy.instruction in the robot YAML "
                             f"({loaded.path})")
    if not _WORD.search(instruction):
        raise PreflightError(f"{where}: {instruction!r} has no words; expected a task instruction in plain language")
    if cfg.sim is not None:
        objects = tuple(o.name for o in scene_spec(cfg.sim.scene).objects)
        try:
            parse_instruction(instruction, objects)
        except UnknownTaskError as e:
            raise PreflightError(f"{where}: sim scene {cfg.sim.scene!r}: {e}") from None
    return instruction


# ------------------------------------------------------------------------------------------------ calibration
def _check_calibration(loaded: LoadedConfig, cfg: RobotConfig) -> None:
    """The hand-eye file, read and checked exactly as the session will (its warnings come later, with the camera)."""
    from runtime.app import LaunchError, load_t_base_cam  # import cycle: runtime.app imports this module

    try:
        load_t_base_cam(loaded, cfg, "", lambda _warning: None)
    except LaunchError as e:
        raise PreflightError(str(e)) from None


# ------------------------------------------------------------------------------------------------ policy
def _load_policy(loaded: LoadedConfig, cfg: RobotConfig, override: str | None) -> Any:
    pol = cfg.policy
    from runtime.app import REMOTE_POLICY_PREFIXES  # import cycle: runtime.app imports this module

    overridden = bool(override) and not override.startswith(REMOTE_POLICY_PREFIXES)
    where = f"--policy {override}" if overridden else f"{loaded.path}: policy.checkpoint"
    if pol.source == "scripted":
        if cfg.sim is None:
            src = f"--policy {override}" if overridden else f"{loaded.path}: policy.source"
            raise PreflightError(f"{src}: the scripted policy works only in a sim profile (it reads the simulator's "
                                 f"object poses); {cfg.name} has no sim: section")
        _check_ensemble(loaded, cfg, None)
        return None
    if pol.source not in ("small_model", "checkpoint"):
        return None
    if not pol.checkpoint:
        what = "the small model file" if pol.source == "small_model" else "a released CogACT checkpoint folder"
        raise PreflightError(f"{where}: policy.source {pol.source!r} needs a path to {what}")
    path = loaded.resolve(pol.checkpoint)  # a --policy path is already absolute (resolve_policy_override)
    if pol.source == "small_model":
        policy = _small_model(path, where)
    else:
        policy = _checkpoint(path, where, _tokenizer_dir(loaded, cfg))
    _check_unnorm_key(loaded, cfg, policy)
    # zenoh (the policy.transport package): loaded only once an in-process model is checked
    from policy.transport.statistics_meta import statistics_block, statistics_meta

    _check_ensemble(loaded, cfg, statistics_block({"statistics": statistics_meta(policy)}, pol.unnorm_key or None))
    return policy


def _small_model(path: Path, where: str) -> Any:
    if not path.is_file():
        raise PreflightError(f"{where}: small model file {path} not found"
                             + (" (it is a folder: checkpoint:DIR loads a CogACT checkpoint folder)"
                                if path.is_dir() else ""))
    from policy.small_backbone import load_small_policy  # torch: only for a small model

    try:
        return load_small_policy(path)
    except (ValueError, OSError, KeyError, TypeError, RuntimeError) as e:
        raise PreflightError(f"{where}: cannot load the small model: {e}") from None


def _tokenizer_dir(loaded: LoadedConfig, cfg: RobotConfig) -> Path | None:
    """policy.tokenizer resolved against the YAML's folder; a named folder that is not there is refused here."""
    if not cfg.policy.tokenizer:
        return None
    path = loaded.resolve(cfg.policy.tokenizer)
    if not path.is_dir():
        raise PreflightError(f"{loaded.path}: policy.tokenizer: folder {path} not found; it should be "
                             + where_to_get_tokenizer())
    return path


def _checkpoint(path: Path, where: str, tokenizer: Path | None = None) -> Any:
    if not path.is_dir():
        raise PreflightError(f"{where}: checkpoint folder {path} not found"
                             + (" (it is a file: small-model:FILE loads a small model file)" if path.is_file() else ""))
    from policy.vla.checkpoint import CheckpointError, load_cogact  # the 7B model's code: only for a checkpoint

    layout = ("config.json, dataset_statistics.json and checkpoints/<one>.pt as in the released CogACT "
              "checkpoints, and the Llama-2 tokenizer files in tokenizer/ or policy.tokenizer)")
    try:
        return load_cogact(path, tokenizer_path=tokenizer)
    except CheckpointError as e:
        raise PreflightError(f"{where}: not a usable CogACT checkpoint: {e} (expected {layout})") from None
    except (ValueError, OSError, KeyError, TypeError, RuntimeError) as e:
        raise PreflightError(f"{where}: cannot load the checkpoint {path}: {type(e).__name__}: {e}") from None


def _check_unnorm_key(loaded: LoadedConfig, cfg: RobotConfig, policy: Any) -> None:
    statistics = getattr(policy, "statistics", None)
    if not statistics:
        return
    from policy.normalization import select_statistics  # torch (policy.cogact_policy): only once a model is loaded

    try:
        select_statistics(statistics, cfg.policy.unnorm_key or None)
    except (KeyError, ValueError) as e:
        message = e.args[0] if e.args else str(e)
        raise PreflightError(f"{loaded.path}: policy.unnorm_key {cfg.policy.unnorm_key!r}: {message}") from None


def _check_ensemble(loaded: LoadedConfig, cfg: RobotConfig, statistics: dict | None) -> None:
    """The ensembler build_and_run will build for an in-process policy, from the statistics its meta reports."""
    try:
        build_ensembler(cfg.policy.ensemble, cfg.rates.policy_period_s, statistics)
    except ValueError as e:
        raise PreflightError(f"{loaded.path}: {e}") from None
