"""What every picture group shares: the summary figure type, percentiles, the time origin and figure saving.

Percentiles are numpy's (linear interpolation between order statistics): p99(x) = numpy.percentile(x, 99), over
the finite values only. Times in the pictures are seconds since `t0`, the earliest time stamp in the recording
(any stream or safety event), so nothing plots before zero.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

INCOMPLETE_TAG = "INCOMPLETE LOG (not closed cleanly)"


@dataclass(frozen=True)
class Figure:
    """One summary number of the report (a row of report.md's table)."""

    label: str
    value: float
    unit: str = ""

    def text(self) -> str:
        return f"{format_value(self.value)} {self.unit}".strip()


def format_value(v: float) -> str:
    """Five significant digits; integers as integers; NaN as 'n/a'."""
    if v is None or not np.isfinite(v):
        return "n/a"
    if float(v).is_integer() and abs(v) < 1e15:
        return str(int(v))
    return f"{v:.5g}"


def finite(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=float).ravel()
    return x[np.isfinite(x)]


def median(x: np.ndarray) -> float:
    """Median of the finite values (NaN when there are none)."""
    f = finite(x)
    return float(np.median(f)) if len(f) else float("nan")


def p99(x: np.ndarray) -> float:
    """numpy.percentile(x, 99) of the finite values (NaN when there are none)."""
    f = finite(x)
    return float(np.percentile(f, 99)) if len(f) else float("nan")


def maximum(x: np.ndarray) -> float:
    f = finite(x)
    return float(f.max()) if len(f) else float("nan")


def time_origin(arrays: dict[str, np.ndarray], events: list[dict[str, Any]]) -> float:
    """t0 = min over every stream's time column (state_t, command_t, target_t, action_t, chunk_t_obs,
    chunk_t_received, frame_t) and every event's t; 0 when the recording holds no time at all."""
    firsts = []
    for key in ("state_t", "command_t", "target_t", "action_t", "action_t_obs", "chunk_t_obs", "chunk_t_received", "frame_t"):
        f = finite(arrays.get(key, np.zeros(0)))
        if len(f):
            firsts.append(f.min())
    firsts += [float(e["t"]) for e in events if isinstance(e.get("t"), (int, float)) and np.isfinite(e["t"])]
    return float(min(firsts)) if firsts else 0.0


def time_end(arrays: dict[str, np.ndarray], events: list[dict[str, Any]]) -> float:
    """The latest time stamp in the recording (as time_origin, max instead of min)."""
    lasts = []
    for key in ("state_t", "command_t", "target_t", "action_t", "chunk_t_received", "frame_t"):
        f = finite(arrays.get(key, np.zeros(0)))
        if len(f):
            lasts.append(f.max())
    lasts += [float(e["t"]) for e in events if isinstance(e.get("t"), (int, float)) and np.isfinite(e["t"])]
    return float(max(lasts)) if lasts else 0.0


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def save(fig, path: Path, title: str, incomplete: bool) -> Path:
    """Give `fig` its title (tagged when the log was not closed cleanly), write it as PNG, close it."""
    if incomplete:
        title = f"{title}  [{INCOMPLETE_TAG}]"
    fig.suptitle(title, fontsize=11, color="darkred" if incomplete else "black")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    pyplot().close(fig)
    return path


def joint_grid(plt, dof: int, title_height: float = 0.6):
    """A figure with one small axis per joint (two columns), sharing the time axis."""
    rows = (dof + 1) // 2
    fig, axes = plt.subplots(rows, 2, figsize=(12, 2.1 * rows + title_height), sharex=True, squeeze=False,
                             layout="constrained")
    flat = list(axes.ravel())
    for ax in flat[dof:]:
        ax.set_visible(False)
    for ax in flat[max(0, dof - 2):dof]:  # the lowest visible axis of each column shows the time axis
        ax.xaxis.set_tick_params(labelbottom=True)
        ax.set_xlabel("time since the first recorded sample (s)")
    return fig, flat[:dof]
