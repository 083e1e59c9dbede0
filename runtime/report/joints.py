"""Joint positions and speeds against their limits.

From the measured states (q, dq) and the enforced limits (runtime/report/settings.py says which):

    margin_j   = min over samples of min(q_j - q_min_j, q_max_j - q_j)   (rad; negative = outside the range)
    speed_j    = max over samples of |dq_j| / dq_max_j                    (fraction of the speed limit)
    outside    = samples with any joint outside [q_min, q_max]
    over_speed = samples with any |dq_j| > dq_max_j

The pictures draw measured and commanded positions / speeds per joint with the enforced limits (red, dashed) and
the vendor's ceilings (grey, dotted) where they differ.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from runtime.report.common import Figure, joint_grid, pyplot, save
from runtime.report.settings import LimitSet
from runtime.recorder import Recording


@dataclass(frozen=True)
class JointStats:
    margin_rad: np.ndarray  # (dof,) closest approach to the range, per joint
    speed_fraction: np.ndarray  # (dof,) peak |dq| / dq_max per joint
    samples: int
    outside: int
    over_speed: int

    def figures(self) -> list[Figure]:
        j = int(np.argmin(self.margin_rad))
        k = int(np.argmax(self.speed_fraction))
        return [Figure(f"closest approach to a joint limit (joint {j + 1})", float(np.degrees(self.margin_rad[j])), "deg"),
                Figure(f"peak joint speed, fraction of its limit (joint {k + 1})", float(100 * self.speed_fraction[k]), "%"),
                Figure("states with a joint outside its limits", self.outside),
                Figure("states with a joint over its speed limit", self.over_speed)]


def joint_stats(rec: Recording, limits: LimitSet) -> JointStats | None:
    """margin, speed fraction and violation counts above; None without measured states."""
    q = np.asarray(rec.arrays.get("state_q", np.zeros((0, 0))), float)
    dq = np.asarray(rec.arrays.get("state_dq", np.zeros((0, 0))), float)
    if len(q) == 0 or q.shape[1] != len(limits.q_min):
        return None
    margin = np.minimum(q - limits.q_min, limits.q_max - q)
    frac = np.abs(dq) / limits.dq_max
    return JointStats(np.nanmin(margin, axis=0), np.nanmax(frac, axis=0), len(q),
                      int(np.any(margin < 0, axis=1).sum()), int(np.any(frac > 1, axis=1).sum()))


def _limit_lines(ax, lo: float, hi: float, vlo: float | None, vhi: float | None, scale: float) -> None:
    ax.axhline(lo * scale, color="red", ls="--", lw=1)
    ax.axhline(hi * scale, color="red", ls="--", lw=1)
    if vlo is not None and not np.isclose(vlo, lo):
        ax.axhline(vlo * scale, color="grey", ls=":", lw=1)
    if vhi is not None and not np.isclose(vhi, hi):
        ax.axhline(vhi * scale, color="grey", ls=":", lw=1)


def _streams(rec: Recording, key: str) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    a = rec.arrays
    return ((a.get("state_t", np.zeros(0)), a.get(f"state_{key}", np.zeros((0, 0)))),
            (a.get("command_t", np.zeros(0)), a.get(f"command_{key}", np.zeros((0, 0)))))


def plot_joint_positions(rec: Recording, limits: LimitSet, path: Path, t0: float, incomplete: bool = False) -> Path:
    """joint_positions.png: measured and commanded q_j (deg) per joint, enforced range (red) and vendor range."""
    plt = pyplot()
    (st, sq), (ct, cq) = _streams(rec, "q")
    fig, axes = joint_grid(plt, len(limits.q_min))
    for j, ax in enumerate(axes):
        if len(ct):
            ax.plot(ct - t0, np.degrees(cq[:, j]), lw=0.8, color="tab:orange", label="commanded")
        ax.plot(st - t0, np.degrees(sq[:, j]), lw=0.8, color="tab:blue", label="measured")
        _limit_lines(ax, limits.q_min[j], limits.q_max[j],
                     None if limits.vendor_q_min is None else limits.vendor_q_min[j],
                     None if limits.vendor_q_max is None else limits.vendor_q_max[j], np.degrees(1.0))
        margin = float(np.degrees(np.nanmin(np.minimum(sq[:, j] - limits.q_min[j], limits.q_max[j] - sq[:, j])))) if len(sq) else np.nan
        ax.set_title(f"joint {j + 1}: closest {margin:.3g} deg from the limit", fontsize=9)
        ax.set_ylabel("deg")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    fig.supxlabel(f"limits (red dashed): {limits.source}; grey dotted: vendor range", fontsize=7)
    return save(fig, path, "Joint positions against their limits", incomplete)


def plot_joint_speeds(rec: Recording, limits: LimitSet, path: Path, t0: float, incomplete: bool = False) -> Path:
    """joint_speeds.png: measured and commanded dq_j (deg/s) per joint, +-dq_max (red) and the vendor's."""
    plt = pyplot()
    (st, sdq), (ct, cdq) = _streams(rec, "dq")
    fig, axes = joint_grid(plt, len(limits.dq_max))
    vendor = limits.vendor_dq_max
    for j, ax in enumerate(axes):
        if len(ct):
            ax.plot(ct - t0, np.degrees(cdq[:, j]), lw=0.8, color="tab:orange", label="commanded")
        ax.plot(st - t0, np.degrees(sdq[:, j]), lw=0.8, color="tab:blue", label="measured")
        v = None if vendor is None else vendor[j]
        _limit_lines(ax, -limits.dq_max[j], limits.dq_max[j], None if v is None else -v, v, np.degrees(1.0))
        peak = float(100 * np.nanmax(np.abs(sdq[:, j])) / limits.dq_max[j]) if len(sdq) else np.nan
        ax.set_title(f"joint {j + 1}: peak {peak:.3g} % of {np.degrees(limits.dq_max[j]):.4g} deg/s", fontsize=9)
        ax.set_ylabel("deg/s")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    fig.supxlabel(f"limits (red dashed): {limits.source}; grey dotted: vendor ceiling", fontsize=7)
    return save(fig, path, "Joint speeds against their limits", incomplete)
