"""Policy latency and chunk age.

Per chunk (chunk stream):

    latency_ms = (t_received - t_obs) * 1000     camera frame to chunk in the runtime (capture, transport, inference)
    infer_ms   = the server's own inference time (as the policy reported it)

Per policy step (action stream):

    age_ms     = (action_t - action_t_obs) * 1000   how old the observation behind the executed action was when it
                                                    was executed (action_t_obs = t_obs of the newest chunk then held)
    step_ms    = diff(action_t) * 1000              the policy period actually achieved
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from runtime.report.common import Figure, finite, maximum, median, p99, pyplot, save
from runtime.recorder import Recording


@dataclass(frozen=True)
class PolicyTiming:
    chunk_t_received: np.ndarray  # (c,) s
    latency_ms: np.ndarray  # (c,)
    infer_ms: np.ndarray  # (c,)
    action_t: np.ndarray  # (a,) s
    age_ms: np.ndarray  # (a,)
    step_ms: np.ndarray  # (a - 1,)
    period_s: float  # the configured policy period (0 when unknown)

    def figures(self) -> list[Figure]:
        out = [Figure("chunks received", len(self.latency_ms)),
               Figure("policy latency t_received - t_obs, median", median(self.latency_ms), "ms"),
               Figure("policy latency t_received - t_obs, p99", p99(self.latency_ms), "ms"),
               Figure("policy latency t_received - t_obs, max", maximum(self.latency_ms), "ms"),
               Figure("server inference time infer_ms, median", median(self.infer_ms), "ms"),
               Figure("server inference time infer_ms, p99", p99(self.infer_ms), "ms"),
               Figure("policy steps executed", len(self.age_ms)),
               Figure("chunk age at use, median", median(self.age_ms), "ms"),
               Figure("chunk age at use, p99", p99(self.age_ms), "ms"),
               Figure("chunk age at use, max", maximum(self.age_ms), "ms")]
        if len(finite(self.step_ms)):
            out += [Figure("policy step interval, median", median(self.step_ms), "ms"),
                    Figure("policy step interval, p99", p99(self.step_ms), "ms")]
        return out


def policy_timing(rec: Recording) -> PolicyTiming | None:
    """The latencies and ages above; None when the recording holds neither chunks nor actions."""
    a = rec.arrays
    t_obs = np.asarray(a.get("chunk_t_obs", np.zeros(0)), float)
    t_recv = np.asarray(a.get("chunk_t_received", np.zeros(0)), float)
    infer = np.asarray(a.get("chunk_infer_ms", np.full(len(t_obs), np.nan)), float)
    act_t = np.asarray(a.get("action_t", np.zeros(0)), float)
    act_obs = np.asarray(a.get("action_t_obs", np.full(len(act_t), np.nan)), float)
    if len(t_obs) == 0 and len(act_t) == 0:
        return None
    return PolicyTiming(t_recv, (t_recv - t_obs) * 1000.0, infer, act_t, (act_t - act_obs) * 1000.0,
                        np.diff(np.sort(act_t)) * 1000.0, float(rec.meta.get("policy_period_s") or 0.0))


def plot_policy_timing(pt: PolicyTiming, path: Path, t0: float, incomplete: bool = False) -> Path:
    """policy_timing.png: latency and infer_ms per chunk over time; chunk age per step; histograms of both."""
    plt = pyplot()
    fig = plt.figure(figsize=(12, 8), layout="constrained")
    grid = fig.add_gridspec(2, 3)
    ax1 = fig.add_subplot(grid[0, :2])
    ax2 = fig.add_subplot(grid[1, :2], sharex=ax1)
    h1 = fig.add_subplot(grid[0, 2])
    h2 = fig.add_subplot(grid[1, 2])
    ok = np.isfinite(pt.chunk_t_received)
    ax1.plot(pt.chunk_t_received[ok] - t0, pt.latency_ms[ok], ".-", lw=0.7, ms=3, label="t_received - t_obs")
    ax1.plot(pt.chunk_t_received[ok] - t0, pt.infer_ms[ok], ".-", lw=0.7, ms=3, label="infer_ms (server)")
    ax1.set_ylabel("ms")
    ax1.set_title(f"policy latency per chunk ({len(pt.latency_ms)} chunks): median {median(pt.latency_ms):.3g} ms, "
                  f"p99 {p99(pt.latency_ms):.3g} ms; infer median {median(pt.infer_ms):.3g} ms", fontsize=9)
    ax1.legend(fontsize=8)
    ax2.plot(pt.action_t - t0, pt.age_ms, ".-", lw=0.7, ms=3, color="tab:green", label="action_t - t_obs")
    if pt.period_s > 0:
        ax2.axhline(pt.period_s * 1000, color="grey", ls=":", lw=1, label=f"policy period {pt.period_s * 1000:g} ms")
    ax2.set_ylabel("ms")
    ax2.set_xlabel("time since the first recorded sample (s)")
    ax2.set_title(f"chunk age at use ({len(pt.age_ms)} steps): median {median(pt.age_ms):.3g} ms, "
                  f"p99 {p99(pt.age_ms):.3g} ms, max {maximum(pt.age_ms):.3g} ms", fontsize=9)
    ax2.legend(fontsize=8)
    for h, x, color, what in ((h1, pt.latency_ms, "tab:blue", "latency (ms)"), (h2, pt.age_ms, "tab:green", "age at use (ms)")):
        f = finite(x)
        if len(f):
            h.hist(f, bins=min(50, max(5, len(f) // 4)), color=color)
        h.set_xlabel(what)
        h.set_ylabel("count")
    for ax in (ax1, ax2, h1, h2):
        ax.grid(alpha=0.3)
    return save(fig, path, "Policy latency and chunk age", incomplete)
