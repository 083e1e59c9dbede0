"""The adaptive ensemble's weights per policy step, recomputed from the recorded chunks with the project's own
ensembler (runtime/ensemble/adaptive.py):

    w_k = exp(alpha * cos(a_t|o_t, a_t|o_{t-k})) / sum_j exp(alpha * cos(a_t|o_t, a_t|o_{t-j}))

over the (at most K) held chunks that have a row for step time t (runtime/ensemble/alignment.py picks the rows).

Replay: the chunk stream is in the order the ensembler was handed the chunks, so the chunks held at policy step i
(time action_t[i]) are a prefix of it: every chunk up to the last one with t_obs <= action_t_obs[i] (the newest
chunk that step combined; held_prefix says why arrival times are not used). The replay feeds an
AdaptiveEnsembler that prefix, calls action_at(action_t[i]) and reads its rows; the weights are adaptive_weights()
of those rows, the very function the ensembler combines with. The recomputed action is compared with the recorded one:

    replay_error = max_i max_d |a_replay[i, d] - a_recorded[i, d]|   (0 up to float32 rounding when it matches)

K: from meta.json or the robot YAML; when neither has it (the session derived K from the training statistics),
every K in 1..16 is replayed and the one that reproduces the recorded actions best is used (and said so).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from runtime.contracts import CHUNK_LENGTH, ActionChunk
from runtime.ensemble.adaptive import AdaptiveEnsembler, adaptive_weights
from runtime.ensemble.alignment import InvalidChunk
from runtime.report.common import Figure, median, pyplot, save
from runtime.report.settings import EnsembleSettings
from runtime.recorder import Recording


@dataclass(frozen=True)
class EnsembleWeights:
    t: np.ndarray  # (n,) policy step times (s)
    n_rows: np.ndarray  # (n,) chunks contributing at each step
    weights: np.ndarray  # (n, K) weight of slot k (0 = newest chunk held, K-1 = oldest); NaN where no chunk
    row_index: np.ndarray  # (n, K) which row of that chunk was used; -1 where no chunk
    actions: np.ndarray  # (n, 7) the replayed ensemble output (NaN where it gave none)
    replay_error: float  # max |replayed - recorded action| over the steps both have
    mismatched_steps: int  # steps where exactly one of replay and recording has an action
    horizon_k: int
    alpha: float
    source: str  # where K and alpha came from

    def figures(self) -> list[Figure]:
        present = np.isfinite(self.weights)
        newest = self.weights[:, 0]
        return [Figure("ensemble horizon K", self.horizon_k), Figure("ensemble alpha", self.alpha),
                Figure("chunks contributing per step, median", median(self.n_rows.astype(float))),
                Figure("steps with a single contributing chunk", int((self.n_rows == 1).sum())),
                Figure("weight of the newest chunk, median", median(newest)),
                Figure("smallest weight of any chunk", float(np.nanmin(self.weights)) if present.any() else float("nan")),
                Figure("replayed ensemble vs recorded action, max abs difference", self.replay_error)]


def held_prefix(chunk_t_obs: np.ndarray, chunk_t_received: np.ndarray, step_t: np.ndarray,
                step_t_obs: np.ndarray) -> np.ndarray:
    """n_i = 1 + the last chunk index m with t_obs[m] <= max(step_t_obs[:i+1]) (0 if none), non-decreasing over the
    steps (step_t sorted). Every step records the t_obs of the newest chunk it combined, and the worker sends one
    request at a time, so the chunks arrive in t_obs order and those are exactly the chunks held.

    Arrival times are not used when every step has its t_obs: the worker stamps t_received before it hands the
    chunk over from its thread, so a step a little after t_received may still have run without it. Only a
    recording whose steps lack t_obs falls back to t_received[m] <= step_t[i] as well."""
    n_steps = len(step_t)
    n = np.zeros(n_steps, dtype=int)
    if n_steps == 0 or len(chunk_t_obs) == 0:
        return n
    seen_obs = np.maximum.accumulate(np.where(np.isfinite(step_t_obs), step_t_obs, -np.inf))
    by_obs = np.searchsorted(seen_obs, np.where(np.isfinite(chunk_t_obs), chunk_t_obs, np.inf), side="left")
    first_step = by_obs  # the first step at which chunk m is held
    if not np.all(np.isfinite(step_t_obs)):
        by_arrival = np.searchsorted(step_t, np.where(np.isfinite(chunk_t_received), chunk_t_received, np.inf),
                                     side="left")
        first_step = np.minimum(by_arrival, by_obs)
    ok = first_step < n_steps
    np.maximum.at(n, first_step[ok], np.arange(1, len(chunk_t_obs) + 1)[ok])
    return np.maximum.accumulate(n)


def replay(rec: Recording, horizon_k: int, alpha: float, period_s: float) -> EnsembleWeights:
    """Feed an AdaptiveEnsembler(horizon_k, period_s, alpha) the recorded chunks as the session held them and
    record its rows, weights and output at every recorded policy step."""
    a = rec.arrays
    c_obs = np.asarray(a["chunk_t_obs"], float)
    c_recv = np.asarray(a["chunk_t_received"], float)
    c_act = np.asarray(a["chunk_actions"])
    order = np.argsort(np.asarray(a["action_t"], float), kind="stable")
    step_t = np.asarray(a["action_t"], float)[order]
    step_obs = np.asarray(a.get("action_t_obs", np.full(len(order), np.nan)), float)[order]
    recorded = np.asarray(a["action"], float)[order]
    prefix = held_prefix(c_obs, c_recv, step_t, step_obs)
    ens = AdaptiveEnsembler(horizon_k, period_s, alpha)
    n, k = len(step_t), int(horizon_k)
    weights, rows = np.full((n, k), np.nan), np.full((n, k), -1, dtype=int)
    n_rows, out = np.zeros(n, dtype=int), np.full((n, 7), np.nan)
    fed = 0
    for i, t in enumerate(step_t):
        while fed < prefix[i]:
            try:
                ens.add(ActionChunk(t_obs=float(c_obs[fed]), actions=c_act[fed], request_id=fed,
                                    t_received=float(c_recv[fed])))
            except InvalidChunk:
                pass  # the session refused it as well
            fed += 1
        action = ens.action_at(float(t))
        held = ens.last_rows
        if action is None or not held:
            continue
        w = adaptive_weights(held[-1].action, np.stack([r.action for r in held]), alpha)
        newest_first = list(reversed(range(len(held))))
        weights[i, :len(held)] = w[newest_first]
        rows[i, :len(held)] = [held[j].index for j in newest_first]
        n_rows[i] = len(held)
        out[i] = action
    both = np.all(np.isfinite(out), axis=1) & np.all(np.isfinite(recorded), axis=1)
    mismatched = int((np.all(np.isfinite(out), axis=1) != np.all(np.isfinite(recorded), axis=1)).sum())
    err = float(np.abs(out[both] - recorded[both]).max()) if both.any() else float("nan")
    return EnsembleWeights(step_t, n_rows, weights, rows, out, err, mismatched, k, float(alpha), "")


def ensemble_weights(rec: Recording, settings: EnsembleSettings | None) -> tuple[EnsembleWeights | None, str]:
    """(the replay, "") or (None, why not). K unknown: the K in 1..16 with the smallest replay error."""
    if settings is None:
        return None, "no ensemble settings (policy period unknown)"
    if settings.kind != "adaptive":
        return None, f"the session's ensemble is {settings.kind!r}, not adaptive ({settings.source})"
    if not len(rec.arrays.get("chunk_t_obs", ())) or not len(rec.arrays.get("action_t", ())):
        return None, "the recording holds no chunks or no executed actions"
    if settings.horizon_k is not None:
        r = replay(rec, settings.horizon_k, settings.alpha, settings.period_s)
        return _with_source(r, f"K = {settings.horizon_k}, alpha = {settings.alpha:g} from {settings.source}"), ""
    tried = [replay(rec, k, settings.alpha, settings.period_s) for k in range(1, CHUNK_LENGTH + 1)]
    errors = [t.replay_error + 1e9 * t.mismatched_steps if np.isfinite(t.replay_error) else np.inf for t in tried]
    best = tried[int(np.argmin(errors))]
    return _with_source(best, f"K = {best.horizon_k} inferred (the K in 1..{CHUNK_LENGTH} that reproduces the recorded "
                              f"actions best; {settings.source} leaves K to the training statistics), "
                              f"alpha = {settings.alpha:g}"), ""


def _with_source(r: EnsembleWeights, source: str) -> EnsembleWeights:
    return EnsembleWeights(r.t, r.n_rows, r.weights, r.row_index, r.actions, r.replay_error, r.mismatched_steps,
                           r.horizon_k, r.alpha, source)


def plot_ensemble_weights(ew: EnsembleWeights, path: Path, t0: float, incomplete: bool = False) -> Path:
    """ensemble_weights.png: chunks contributing per step; heat map of the weight of each held chunk (newest on
    top) over time; the newest chunk's weight against the plain mean 1/n."""
    plt = pyplot()
    fig, (ax1, ax2, ax3) = plt.subplots(3, 1, figsize=(12, 9), sharex=True, layout="constrained",
                                        gridspec_kw={"height_ratios": [1, 2, 1.3]})
    t = ew.t - t0
    ax1.step(t, ew.n_rows, where="mid", color="tab:blue")
    ax1.set_ylim(-0.2, ew.horizon_k + 0.5)
    ax1.set_ylabel("chunks used")
    ax1.set_title(f"chunks contributing per step (K = {ew.horizon_k}); median {median(ew.n_rows.astype(float)):g}, "
                  f"{int((ew.n_rows == 1).sum())} of {len(t)} steps from one chunk", fontsize=9)
    if len(t) > 1:
        mid = (t[1:] + t[:-1]) / 2
        edges = np.r_[t[0] - (mid[0] - t[0]), mid, t[-1] + (t[-1] - mid[-1])]
    else:
        edges = np.r_[t - 0.1, t + 0.1] if len(t) else np.r_[0.0, 1.0]
    mesh = ax2.pcolormesh(edges, np.arange(ew.horizon_k + 1) - 0.5, np.ma.masked_invalid(ew.weights.T),
                          cmap="viridis", vmin=0.0, vmax=1.0, shading="flat")
    fig.colorbar(mesh, ax=ax2, label="weight w_k")
    ax2.set_ylabel("held chunk (0 = newest)")
    ax2.set_yticks(range(ew.horizon_k))
    ax2.invert_yaxis()
    ax2.set_title(f"w_k = softmax(alpha cos(a_newest, a_k)), alpha = {ew.alpha:g}; blank: no chunk", fontsize=9)
    ax3.plot(t, ew.weights[:, 0], ".-", lw=0.7, ms=3, label="newest chunk's weight")
    with np.errstate(divide="ignore"):
        ax3.plot(t, np.where(ew.n_rows > 0, 1.0 / np.maximum(ew.n_rows, 1), np.nan), color="grey", ls=":",
                 label="plain mean 1/n")
    smallest = np.min(np.where(np.isfinite(ew.weights), ew.weights, np.inf), axis=1)
    ax3.plot(t, np.where(np.isfinite(smallest), smallest, np.nan), ".", ms=2, color="tab:red", label="smallest weight")
    ax3.set_ylabel("weight")
    ax3.set_xlabel("time since the first recorded sample (s)")
    ax3.legend(fontsize=8, loc="lower right")
    ax3.set_title(f"replayed ensemble vs recorded actions: max |difference| {ew.replay_error:.3g}"
                  + (f", {ew.mismatched_steps} steps differ in having an action" if ew.mismatched_steps else ""),
                  fontsize=9)
    for ax in (ax1, ax3):
        ax.grid(alpha=0.3)
    fig.supxlabel(ew.source, fontsize=7)
    return save(fig, path, "Adaptive ensemble weights (recomputed from the recorded chunks)", incomplete)
