"""The learning-rate schedule and the weight average of a training run (policy/train.py).

Learning rate at optimizer step t of T (t = 1 .. T), base rate r, warm-up W steps:

    constant:  r                                            (every step; the paper's fine-tuning, 2e-5)
    cosine:    r * t / W                                    for t <= W  (linear warm-up; W = 0: none)
               r * 0.5 * (1 + cos(pi * (t - W) / (T - W)))  after it (SGDR, Loshchilov & Hutter 2017, one cycle)

so the cosine schedule's last step runs at 0 and its first after the warm-up at r.

Exponential moving average of the weights (Polyak averaging; the habit of diffusion-policy training, where the
average, not the last iterate, is the model that gets evaluated): after optimizer step t,

    shadow <- d_t * shadow + (1 - d_t) * weights,   d_t = min(decay, (1 + t) / (10 + t))

The ramp d_t keeps the first steps from being dominated by the random initialisation (d_1 = 0.18, d_90 = 0.92);
it reaches a decay of 0.999 at step 8,990. `swapped_in()` puts the shadow into the model for saving and restores
the trained weights afterwards, so training continues from its own iterate.
"""

from __future__ import annotations

import contextlib
import math
from typing import Iterator, Sequence

import torch
from torch import nn

LR_SCHEDULES = ("constant", "cosine")


def learning_rate_at(step: int, total_steps: int, base_lr: float, schedule: str = "constant",
                     warmup_steps: int = 0) -> float:
    """The rate of optimizer step `step` (1-based) of `total_steps`; see the module docstring."""
    if schedule not in LR_SCHEDULES:
        raise ValueError(f"lr_schedule must be one of {', '.join(LR_SCHEDULES)}, got {schedule!r}")
    if not 1 <= step <= total_steps:
        raise ValueError(f"step must be in 1 .. {total_steps}, got {step}")
    if schedule == "constant":
        return base_lr
    if step <= warmup_steps:
        return base_lr * step / warmup_steps
    progress = (step - warmup_steps) / (total_steps - warmup_steps)
    return base_lr * 0.5 * (1.0 + math.cos(math.pi * progress))


def ema_decay_at(step: int, decay: float) -> float:
    """d_t = min(decay, (1 + t) / (10 + t)) for optimizer step t >= 1."""
    return min(decay, (1.0 + step) / (10.0 + step))


class WeightAverage:
    """An exponential moving average of `params` (float32 shadows, whatever the parameters' dtype)."""

    def __init__(self, params: Sequence[nn.Parameter], decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"ema_decay must be in (0, 1), got {decay}")
        self.params = list(params)
        self.decay = decay
        self.steps = 0
        self.shadow = [p.detach().float().clone() for p in self.params]

    @torch.no_grad()
    def update(self) -> None:
        """Fold the parameters' current values in (call once after each optimizer step)."""
        self.steps += 1
        d = ema_decay_at(self.steps, self.decay)
        for s, p in zip(self.shadow, self.params):
            s.mul_(d).add_(p.detach().float(), alpha=1.0 - d)

    @contextlib.contextmanager
    def swapped_in(self) -> Iterator[None]:
        """Inside: the parameters hold the average. After: the trained values again, bit for bit."""
        with torch.no_grad():
            trained = [p.detach().clone() for p in self.params]
            for s, p in zip(self.shadow, self.params):
                p.copy_(s.to(p.dtype))
        try:
            yield
        finally:
            with torch.no_grad():
                for t, p in zip(trained, self.params):
                    p.copy_(t)
