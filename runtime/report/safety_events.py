"""Safety events (events.jsonl): when each layer acted, and how often per kind.

    count[kind] = number of events of that kind;  the timeline puts each event at t - t0 on its kind's row,
    coloured by what the layer did (clamp < reject < hold < brake < estop).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from runtime.report.common import Figure, pyplot, save

ACTION_COLOURS = {"clamp": "tab:olive", "reject": "tab:orange", "hold": "tab:purple", "brake": "tab:red",
                  "estop": "black"}


@dataclass(frozen=True)
class EventSummary:
    kinds: list[str]  # in order of first occurrence
    counts: dict[str, int]
    t: np.ndarray  # (n,) event times (NaN when an event has none)
    kind: list[str]  # (n,) kind of each event
    action: list[str]  # (n,) what the layer did

    @property
    def total(self) -> int:
        return len(self.kind)

    def figures(self) -> list[Figure]:
        return [Figure("safety events", self.total)] + [Figure(f"safety events: {k}", self.counts[k]) for k in self.kinds]


def summarize_events(events: list[dict[str, Any]]) -> EventSummary:
    """Counts per kind and the per-event columns (events without a kind are counted as 'unknown')."""
    kind = [str(e.get("kind") or "unknown") for e in events]
    action = [str(e.get("action") or "") for e in events]
    t = np.array([float(e["t"]) if isinstance(e.get("t"), (int, float)) else np.nan for e in events], dtype=float)
    counts = Counter(kind)
    return EventSummary(list(dict.fromkeys(kind)), dict(counts), t, kind, action)


def plot_safety_events(ev: EventSummary, path: Path, t0: float, t_end: float, incomplete: bool = False) -> Path:
    """safety_events.png: a marker per event on its kind's row of the time axis; a count bar per kind."""
    plt = pyplot()
    from matplotlib.ticker import MaxNLocator

    rows = max(1, len(ev.kinds))
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(12, 3 + 0.8 * rows), layout="constrained",
                                   gridspec_kw={"height_ratios": [max(1.5, 0.5 * rows), max(1.5, 0.4 * rows)]})
    ax1.set_xlim(0, max(t_end - t0, 1.0) * 1.02)
    ax1.set_xlabel("time since the first recorded sample (s)")
    if not ev.total:
        ax1.text(0.5, 0.5, "no safety events in this recording", ha="center", va="center", transform=ax1.transAxes)
        ax1.set_yticks([])
        ax2.set_visible(False)
        return save(fig, path, "Safety events: none", incomplete)
    row = {k: i for i, k in enumerate(ev.kinds)}
    y = np.array([row[k] for k in ev.kind])
    for act in dict.fromkeys(ev.action):
        sel = np.array([a == act for a in ev.action])
        ax1.scatter(ev.t[sel] - t0, y[sel], marker="|", s=300, linewidths=2,
                    color=ACTION_COLOURS.get(act, "tab:blue"), label=act or "?")
    ax1.set_yticks(range(len(ev.kinds)), ev.kinds)
    ax1.set_ylim(len(ev.kinds) - 0.5, -0.5)
    ax1.grid(axis="x", alpha=0.3)
    ax1.legend(title="action", fontsize=8, loc="upper left", bbox_to_anchor=(1.005, 1.0))
    counts = [ev.counts[k] for k in ev.kinds]
    bars = ax2.barh(range(len(ev.kinds)), counts, color="tab:blue")
    ax2.bar_label(bars, fontsize=8)
    ax2.set_yticks(range(len(ev.kinds)), ev.kinds)
    ax2.invert_yaxis()
    ax2.set_xlabel("count")
    ax2.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax2.grid(axis="x", alpha=0.3)
    return save(fig, path, f"Safety events: {ev.total} in all", incomplete)
