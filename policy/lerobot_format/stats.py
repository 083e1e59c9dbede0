"""Per-episode feature statistics, gathered while the episode is written (bounded memory), and their aggregation
into meta/stats.json.

Each statistic block is {min, max, mean, std, count, q01, q10, q50, q90, q99} (LeRobot's keys):

* vectors (one value per dimension): min / max exact; mean and std exact (Welford, float64); the quantiles exact
  for up to RESERVOIR rows per episode and estimated from a uniform reservoir sample beyond that;
* camera frames (one value per colour channel, scaled to [0, 1], shape (3, 1, 1) as LeRobot stores them): from a
  256-bin histogram per channel of every frame, taken on a pixel grid at most ~IMAGE_GRID pixels across (exact
  on that grid); count is the number of frames.

Across episodes (meta/stats.json): min of mins, max of maxes, the count-weighted mean, the pooled variance (each
episode's variance plus its mean's spread around the overall mean), and the count-weighted mean of each quantile
(an approximation: the quantile of a union is not a mix of the quantiles).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from policy.lerobot_format.schema import QUANTILE_KEYS, QUANTILES

RESERVOIR = 4096
IMAGE_GRID = 160


class VectorStats:
    def __init__(self, width: int, integer: bool = False, seed: int = 0) -> None:
        self.width = int(width)
        self.integer = integer
        self.n = 0
        self.mean = np.zeros(self.width)
        self.m2 = np.zeros(self.width)
        self.min = np.full(self.width, np.inf)
        self.max = np.full(self.width, -np.inf)
        self._sample = np.zeros((RESERVOIR, self.width))
        self._rng = np.random.default_rng(seed)

    def add(self, value: "np.ndarray | float") -> None:
        v = np.asarray(value, dtype=np.float64).reshape(self.width)
        self.n += 1
        d = v - self.mean
        self.mean += d / self.n
        self.m2 += d * (v - self.mean)
        np.minimum(self.min, v, out=self.min)
        np.maximum(self.max, v, out=self.max)
        if self.n <= RESERVOIR:
            self._sample[self.n - 1] = v
        else:
            j = int(self._rng.integers(0, self.n))
            if j < RESERVOIR:
                self._sample[j] = v

    def block(self) -> dict[str, np.ndarray]:
        if self.n == 0:
            raise ValueError("no values to compute statistics from")
        sample = self._sample[: min(self.n, RESERVOIR)]
        q = np.quantile(sample, QUANTILES, axis=0)
        cast = (lambda a: a.astype(np.int64)) if self.integer else (lambda a: a)
        out = {"min": cast(self.min.copy()), "max": cast(self.max.copy()), "mean": self.mean.copy(),
               "std": np.sqrt(np.maximum(self.m2 / self.n, 0.0)), "count": np.array([self.n], dtype=np.int64)}
        out.update({k: q[i] for i, k in enumerate(QUANTILE_KEYS)})
        return out


def shifted(block: dict[str, np.ndarray], offset: float) -> dict[str, np.ndarray]:
    """The block of (values + offset): e.g. a dataset-wide index from the episode's frame_index."""
    out = {}
    for k, v in block.items():
        if k in ("std", "count"):
            out[k] = v.copy()
        elif k in ("min", "max") and np.issubdtype(v.dtype, np.integer):
            out[k] = v + int(offset)
        else:
            out[k] = v + offset
    return out


def constant(value: float, count: int, integer: bool = True) -> dict[str, np.ndarray]:
    """The block of one value repeated `count` times (episode_index, task_index of a one-task episode)."""
    v = np.array([value], dtype=np.int64 if integer else np.float64)
    f = np.array([float(value)])
    out = {"min": v.copy(), "max": v.copy(), "mean": f.copy(), "std": np.zeros(1), "count": np.array([count])}
    out.update({k: f.copy() for k in QUANTILE_KEYS})
    return out


class ImageStats:
    def __init__(self) -> None:
        self.hist = np.zeros((3, 256), dtype=np.int64)
        self.frames = 0

    def add(self, image: np.ndarray) -> None:
        h, w = image.shape[:2]
        step = max(1, int(np.ceil(max(h, w) / IMAGE_GRID)))
        grid = image[::step, ::step]
        for c in range(3):
            self.hist[c] += np.bincount(grid[..., c].ravel(), minlength=256)
        self.frames += 1

    def block(self) -> dict[str, np.ndarray]:
        if self.frames == 0:
            raise ValueError("no frames to compute statistics from")
        levels = np.arange(256, dtype=np.float64) / 255.0
        total = self.hist.sum(axis=1).astype(np.float64)
        mean = (self.hist * levels).sum(axis=1) / total
        var = (self.hist * levels**2).sum(axis=1) / total - mean**2
        nonzero = self.hist > 0
        lo = np.array([levels[np.argmax(nz)] for nz in nonzero])
        hi = np.array([levels[255 - np.argmax(nz[::-1])] for nz in nonzero])
        cdf = np.cumsum(self.hist, axis=1) / total[:, None]
        out = {"min": lo, "max": hi, "mean": mean, "std": np.sqrt(np.maximum(var, 0.0))}
        for key, q in zip(QUANTILE_KEYS, QUANTILES):
            out[key] = np.array([levels[min(255, int(np.searchsorted(cdf[c], q)))] for c in range(3)])
        out = {k: v.reshape(3, 1, 1) for k, v in out.items()}
        out["count"] = np.array([self.frames], dtype=np.int64)
        return out


def aggregate(blocks: Iterable[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """One feature's statistics over several episodes (module docstring)."""
    blocks = list(blocks)
    if not blocks:
        raise ValueError("no statistics to aggregate")
    counts = np.array([float(np.asarray(b["count"]).reshape(-1)[0]) for b in blocks])
    total = counts.sum()
    means = np.stack([np.asarray(b["mean"], dtype=np.float64) for b in blocks])
    w = (counts / total).reshape((-1,) + (1,) * (means.ndim - 1))
    mean = (means * w).sum(axis=0)
    stds = np.stack([np.asarray(b["std"], dtype=np.float64) for b in blocks])
    var = ((stds**2 + (means - mean) ** 2) * w).sum(axis=0)
    out = {
        "min": np.min(np.stack([np.asarray(b["min"]) for b in blocks]), axis=0),
        "max": np.max(np.stack([np.asarray(b["max"]) for b in blocks]), axis=0),
        "mean": mean, "std": np.sqrt(np.maximum(var, 0.0)), "count": np.array([int(total)], dtype=np.int64),
    }
    for k in QUANTILE_KEYS:
        if all(k in b for b in blocks):
            out[k] = (np.stack([np.asarray(b[k], dtype=np.float64) for b in blocks]) * w).sum(axis=0)
    return out


def to_json(block: dict[str, np.ndarray]) -> dict[str, Any]:
    return {k: np.asarray(v).tolist() for k, v in block.items()}


def from_json(block: dict[str, Any]) -> dict[str, np.ndarray]:
    return {k: np.asarray(v) for k, v in block.items()}
