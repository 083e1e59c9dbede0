"""cogact-eval's report: success counts per (instruction, ensemble) with 95 % Wilson intervals, as a table, CSV, PNG.

Wilson score interval (E. B. Wilson, 1927) for s successes in n trials, z = 1.959964 (95 %):

    p = s / n,   centre = (p + z^2 / 2n) / (1 + z^2 / n),   half = z / (1 + z^2 / n) * sqrt(p (1 - p) / n + z^2 / 4n^2)

It stays inside [0, 1] and is sensible at p = 0 or 1 and small n, where the normal approximation p +- z sqrt(p(1-p)/n)
collapses to a zero-width interval. The "all" row pools every instruction's episodes of that ensemble (the average
success over instructions when each has the same number of episodes, as cogact-eval runs them).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from sim_mocks.tasks import NOT_AT_TARGET, NOT_SET_DOWN, STILL_HELD, STILL_MOVING

Z95 = 1.959963984540054
ALL = "all"


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """(low, high) of the Wilson score interval; (0, 1) for n = 0."""
    if n < 0 or not 0 <= successes <= max(n, 0):
        raise ValueError(f"need 0 <= successes <= n, got {successes} of {n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class Cell:
    instruction: str
    ensemble: str
    episodes: int
    successes: int

    @property
    def rate(self) -> float:
        return self.successes / self.episodes if self.episodes else 0.0

    @property
    def ci(self) -> tuple[float, float]:
        return wilson_interval(self.successes, self.episodes)


def tabulate(rows: Iterable[dict], instructions: Sequence[str], ensembles: Sequence[str]) -> list[Cell]:
    """Cells in (instruction, ensemble) order, then the pooled "all" row per ensemble; rows carry
    `instruction`, `ensemble`, `success`."""
    counts = {(i, e): [0, 0] for i in list(instructions) + [ALL] for e in ensembles}
    for r in rows:
        key = (r["instruction"], r["ensemble"])
        if key not in counts:
            raise ValueError(f"attempt for an instruction / ensemble not in the run: {key}")
        for k in (key, (ALL, r["ensemble"])):
            counts[k][0] += 1
            counts[k][1] += bool(r["success"])
    return [Cell(i, e, *counts[(i, e)]) for i in list(instructions) + [ALL] for e in ensembles]


def format_table(cells: Sequence[Cell], instructions: Sequence[str], ensembles: Sequence[str]) -> str:
    """Rows = instructions (+ all), columns = ensembles: 'rate % [low, high] (s/n)'."""
    by = {(c.instruction, c.ensemble): c for c in cells}
    names = list(instructions) + [ALL]
    w0 = max(len("instruction"), *(len(n) for n in names))
    texts = {k: f"{100 * c.rate:5.1f} % [{100 * c.ci[0]:4.1f}, {100 * c.ci[1]:5.1f}] ({c.successes}/{c.episodes})"
             for k, c in by.items()}
    w = max(len(e) for e in ensembles)
    w = max(w, *(len(t) for t in texts.values()))
    lines = [f"{'instruction':<{w0}}  " + "  ".join(f"{e:<{w}}" for e in ensembles)]
    lines.append("-" * len(lines[0]))
    for n in names:
        if n == ALL:
            lines.append("-" * len(lines[0]))
        lines.append(f"{n:<{w0}}  " + "  ".join(f"{texts[(n, e)]:<{w}}" for e in ensembles))
    return "\n".join(lines)


def format_progress(rows: Sequence[dict], instructions: Sequence[str], ensembles: Sequence[str]) -> str:
    """Per instruction and ensemble: attempts that reached the object, grasped it (touched and lifted), and the
    median closest approach of the TCP, in cm (rows carry runtime/sim_time/task_progress.py's summary)."""
    head = f"{'instruction':<36} " + " ".join(f"{e + ': reach / grasp / closest':<34}" for e in ensembles)
    lines = [head, "-" * len(head)]
    for ins in list(instructions) + ["all"]:
        cells = []
        for e in ensembles:
            mine = [r for r in rows if r["ensemble"] == e and (ins == "all" or r["instruction"] == ins)]
            closest = [r["closest_cm"] for r in mine if r.get("closest_cm") is not None]
            reached = sum(bool(r.get("reached")) for r in mine)
            grasped = sum(bool(r.get("grasped")) for r in mine)
            med = f"{float(np.median(closest)):.1f} cm" if closest else "-"
            cells.append(f"{f'{reached}/{len(mine)} / {grasped}/{len(mine)} / {med}':<34}")
        if ins == "all":
            lines.append("-" * len(head))
        lines.append(f"{ins[:36]:<36} " + " ".join(cells))
    return "\n".join(lines)


ENDINGS = {NOT_AT_TARGET: "not at the target", NOT_SET_DOWN: "over it, not set down",
           STILL_HELD: "in place, still held", STILL_MOVING: "in place, still moving"}


def format_endings(rows: Sequence[dict], ensembles: Sequence[str]) -> str:
    """Per ensemble: where the attempts that did not finish ended, by the task checker's first failing check
    (sim_mocks/tasks.py TaskStatus.why, in the order a pick-and-place passes them), split by whether the object was
    grasped: an ungrasped object "not at the target" was never carried, a grasped one was carried and lost or put
    down elsewhere. Rows without an `end_state` (an attempt that ended by a fault) are left out."""
    lines = []
    for e in ensembles:
        mine = [r for r in rows if r["ensemble"] == e and not r.get("success") and r.get("end_state")]
        parts = []
        for code, words in ENDINGS.items():
            ended = [r for r in mine if r["end_state"] == code]
            if not ended:
                continue
            grasped = sum(bool(r.get("grasped")) for r in ended)
            parts.append(f"{words} {len(ended)} ({grasped} grasped)")
        lines.append(f"{e}: {len(mine)} unfinished: " + ("; ".join(parts) if parts else "-"))
    return "\n".join(lines)


def write_csv(cells: Sequence[Cell], path: "str | Path") -> Path:
    path = Path(path)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["instruction", "ensemble", "episodes", "successes", "success_rate", "ci95_low", "ci95_high"])
        for c in cells:
            w.writerow([c.instruction, c.ensemble, c.episodes, c.successes, f"{c.rate:.4f}", f"{c.ci[0]:.4f}",
                        f"{c.ci[1]:.4f}"])
    return path


def write_bar_chart(cells: Sequence[Cell], instructions: Sequence[str], ensembles: Sequence[str],
                    path: "str | Path", title: str) -> Path:
    """Grouped bars: one group per instruction (+ all), one bar per ensemble, 95 % Wilson error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    path = Path(path)
    by = {(c.instruction, c.ensemble): c for c in cells}
    names = list(instructions) + [ALL]
    x = np.arange(len(names))
    width = 0.8 / max(1, len(ensembles))
    fig, ax = plt.subplots(figsize=(min(24.0, max(6.0, 0.3 * len(names) * len(ensembles) + 3)), 4.8), dpi=100)
    try:
        for j, e in enumerate(ensembles):
            cs = [by[(n, e)] for n in names]
            rate = np.array([100 * c.rate for c in cs])
            lo = np.array([100 * c.ci[0] for c in cs])
            hi = np.array([100 * c.ci[1] for c in cs])
            ax.bar(x + (j - (len(ensembles) - 1) / 2) * width, rate, width, label=e,
                   # the Wilson bounds can lie a rounding error inside the rate (0/n, n/n): no negative bar
                   yerr=np.clip(np.vstack([rate - lo, hi - rate]), 0.0, None), capsize=3, error_kw={"linewidth": 0.8})
        ax.set_xticks(x)
        ax.set_xticklabels([n.replace("put the ", "").replace("stack the ", "") for n in names], rotation=30,
                           ha="right", fontsize=8)
        ax.set_ylim(0, 105)
        ax.set_ylabel("success % (95 % Wilson interval)")
        ax.set_title(title, fontsize=10)
        ax.legend(title="ensemble", fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
        ax.grid(True, axis="y", alpha=0.3)
        fig.tight_layout()
        fig.savefig(path, format="png")
    finally:
        plt.close(fig)
    return path
