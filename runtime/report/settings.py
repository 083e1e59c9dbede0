"""Where the report's limits and ensemble settings come from, named in every picture that uses them.

In order of preference:

1. meta.json itself, when the session recorded what it ran with: ``meta["limits"] = {"q_min": [...], "q_max":
   [...], "dq_max": [...]}`` (rad, rad/s, the enforced values) and ``meta["ensemble"] = {"kind": ..., "horizon_k":
   ..., "alpha": ...}``;
2. the robot YAML: `--robot NAME_OR_PATH` if given, else the robot meta.json names (meta["robot"], a shipped
   profile name). Limits as the session derives them: joint range = cfg.joint_limits() (vendor or explicit range,
   less joint_margin_rad), speed = vendor dq_max * limits.velocity_scale (runtime/vendor_limits.py);
3. without a loadable YAML: the vendor ceilings of meta["model"] (runtime/vendor_limits.arm_limits), unscaled, and
   the EnsembleConfig defaults.

A horizon K that neither gives (policy.ensemble.horizon_k unset: the session derived it from the policy's training
statistics) is left None; ensemble_weights.py then finds it from the recording.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from runtime.config.load import ConfigError, load_robot_config
from runtime.config.schema import EnsembleConfig
from runtime.vendor_limits import arm_limits


@dataclass(frozen=True)
class LimitSet:
    """Joint limits drawn in the pictures (rad, rad/s) and the sentence saying where they came from."""

    q_min: np.ndarray
    q_max: np.ndarray
    dq_max: np.ndarray
    source: str
    vendor_q_min: np.ndarray | None = None  # the vendor's ceiling, drawn lighter when it differs
    vendor_q_max: np.ndarray | None = None
    vendor_dq_max: np.ndarray | None = None


@dataclass(frozen=True)
class EnsembleSettings:
    kind: str
    horizon_k: int | None  # None: not recorded, not in the YAML (derived from training statistics at run time)
    alpha: float
    period_s: float
    source: str


@dataclass(frozen=True)
class SessionSettings:
    limits: LimitSet | None
    ensemble: EnsembleSettings | None
    model: str | None  # arm model (rm75b, panda, fr3) for the forward kinematics
    tcp_frame: str
    notes: list[str] = field(default_factory=list)


def _vec(values: Any, n: int | None) -> np.ndarray | None:
    try:
        a = np.asarray(values, dtype=float).ravel()
    except (TypeError, ValueError):
        return None
    return a if a.size and (n is None or a.size == n) and np.all(np.isfinite(a)) else None


def _limits_from_meta(meta: dict[str, Any], dof: int | None) -> LimitSet | None:
    block = meta.get("limits")
    if not isinstance(block, dict):
        return None
    q_min, q_max, dq_max = (_vec(block.get(k), dof) for k in ("q_min", "q_max", "dq_max"))
    if q_min is None or q_max is None or dq_max is None:
        return None
    return LimitSet(q_min, q_max, dq_max, "meta.json (the limits the session ran with)")


def _ensemble_from_meta(meta: dict[str, Any], period: float) -> EnsembleSettings | None:
    block = meta.get("ensemble")
    if not isinstance(block, dict) or "kind" not in block:
        return None
    defaults = EnsembleConfig()
    k = block.get("horizon_k")
    return EnsembleSettings(str(block["kind"]), int(k) if k is not None else None,
                            float(block.get("alpha", defaults.alpha)), period, "meta.json (the session's ensemble)")


def resolve_settings(meta: dict[str, Any], robot: str | None = None) -> SessionSettings:
    """The limits, ensemble settings and arm model for a recording's meta (see the module docstring for the order).

    `robot` (a shipped name or a YAML path) overrides the robot meta.json names."""
    notes: list[str] = []
    dof = int(meta["dof"]) if isinstance(meta.get("dof"), int) else None
    period = float(meta.get("policy_period_s") or 0.0)
    model = meta.get("model") if isinstance(meta.get("model"), str) else None
    tcp_frame = "tcp"
    limits = _limits_from_meta(meta, dof)
    ensemble = _ensemble_from_meta(meta, period)

    name = robot or (meta.get("robot") if isinstance(meta.get("robot"), str) else None)
    cfg = None
    if name and (limits is None or ensemble is None or model is None):
        try:
            loaded = load_robot_config(name)
            cfg, yaml_path = loaded.config, loaded.path
        except ConfigError as e:
            notes.append(f"robot YAML {name!r} could not be loaded: {str(e).splitlines()[0]}")
    if cfg is not None:
        where = f"robot YAML {yaml_path}" + ("" if robot else f" (named by meta.json robot {name!r})")
        if model is not None and model != cfg.robot.model:
            notes.append(f"meta.json records arm model {model!r} but {where} has {cfg.robot.model!r}; using {model!r}")
        model = model or cfg.robot.model
        tcp_frame = cfg.robot.tcp_frame
        if limits is None and model == cfg.robot.model:
            lo, hi = cfg.joint_limits()
            vendor = arm_limits(model)
            limits = LimitSet(lo, hi, cfg.velocity_limits(),
                              f"{where}: joint range less {cfg.limits.joint_margin_rad:g} rad margin, vendor speed x "
                              f"{cfg.limits.velocity_scale:g} (meta.json records no limits)",
                              vendor.q_min, vendor.q_max, vendor.dq_max)
        if ensemble is None:
            e = cfg.policy.ensemble
            ensemble = EnsembleSettings(e.kind, e.horizon_k, e.alpha, period or cfg.rates.policy_period_s,
                                        f"{where} (meta.json records no ensemble settings)")
    if limits is None and model is not None:
        try:
            vendor = arm_limits(model)
        except KeyError as e:
            notes.append(str(e.args[0]))
        else:
            limits = LimitSet(vendor.q_min, vendor.q_max, vendor.dq_max,
                              f"vendor ceilings of {model} (runtime/vendor_limits.py; no robot YAML: the session's "
                              f"tighter limits are unknown)")
    if ensemble is None:
        d = EnsembleConfig()
        ensemble = EnsembleSettings(d.kind, d.horizon_k, d.alpha, period,
                                    "EnsembleConfig defaults (neither meta.json nor a robot YAML gives them)")
    if ensemble.period_s <= 0:
        notes.append("meta.json records no policy_period_s: the ensemble weights cannot be recomputed")
        ensemble = None
    return SessionSettings(limits, ensemble, model, tcp_frame, notes)
