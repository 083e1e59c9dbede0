"""The global batch order of a distributed run: deterministic per seed, resumable from one integer.

The training examples (policy.train.ChunkIndex rows 0 .. N-1) form one endless stream: epoch e is the permutation
`numpy.random.default_rng([seed, e]).permutation(N)`, and the epochs follow each other (a batch may span two).
Optimizer step s (1-based) consumes the next global batch of G = batch_size x world_size x grad_accum examples,
cut into world_size x grad_accum micro-batches of batch_size; micro-batch g (0 .. G/batch_size - 1) is stream
positions start + g*B .. start + (g+1)*B - 1, and rank r computes micro-batches r*A .. r*A + A - 1 (A = grad_accum).

Everything random in a micro-batch (diffusion noise and timesteps, the CFG dropout, the image shift) is drawn from
seeds derived from (seed, s, g) (`micro_seed`), so a micro-batch is the same whichever rank computes it: two
processes with grad_accum 1 compute exactly the micro-batches of one process with grad_accum 2, and the averaged
gradient is the same up to float rounding. The position to resume from is the number of examples consumed; the
order itself needs no saved RNG state.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

STATE_VERSION = 1


def micro_seed(seed: int, step: int, micro_batch: int) -> int:
    """A 63-bit seed for micro-batch `micro_batch` of optimizer step `step` (1-based) of a run seeded `seed`."""
    state = np.random.SeedSequence([int(seed), int(step), int(micro_batch)]).generate_state(1, np.uint64)[0]
    return int(state) & ((1 << 63) - 1)


@dataclass
class GlobalBatchSampler:
    num_samples: int
    seed: int
    batch_size: int  # per micro-batch (one forward / backward of one rank)
    world_size: int = 1
    grad_accum: int = 1
    position: int = 0  # examples of the stream consumed so far

    def __post_init__(self) -> None:
        for name in ("num_samples", "batch_size", "world_size", "grad_accum"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        self._perm_epoch: int | None = None
        self._perm: np.ndarray | None = None

    @property
    def global_batch(self) -> int:
        return self.batch_size * self.world_size * self.grad_accum

    @property
    def micro_batches_per_step(self) -> int:
        return self.world_size * self.grad_accum

    def _permutation(self, epoch: int) -> np.ndarray:
        if self._perm_epoch != epoch:
            self._perm = np.random.default_rng([int(self.seed), int(epoch)]).permutation(self.num_samples)
            self._perm_epoch = epoch
        return self._perm

    def positions(self, start: int, count: int) -> np.ndarray:
        """Example indices at stream positions start .. start + count - 1."""
        out = np.empty(count, dtype=np.int64)
        for i, p in enumerate(range(start, start + count)):
            epoch, offset = divmod(p, self.num_samples)
            out[i] = self._permutation(epoch)[offset]
        return out

    def micro_batches(self, rank: int, step_start: int | None = None) -> list[tuple[int, np.ndarray]]:
        """[(global micro-batch index g, example indices)] of `rank` in the step starting at `step_start`
        (default: the current position)."""
        if not 0 <= rank < self.world_size:
            raise ValueError(f"rank {rank} outside world of {self.world_size}")
        start = self.position if step_start is None else step_start
        out = []
        for a in range(self.grad_accum):
            g = rank * self.grad_accum + a
            out.append((g, self.positions(start + g * self.batch_size, self.batch_size)))
        return out

    def advance(self) -> None:
        """One optimizer step consumed."""
        self.position += self.global_batch

    def state_dict(self) -> dict[str, Any]:
        return {"version": STATE_VERSION, "num_samples": self.num_samples, "seed": self.seed,
                "position": self.position, "batch_size": self.batch_size, "world_size": self.world_size,
                "grad_accum": self.grad_accum}

    def load_state_dict(self, state: dict[str, Any]) -> list[str]:
        """Continue from a saved position; returns notes on what differs from the saved run (empty: nothing)."""
        if state.get("version") != STATE_VERSION:
            raise ValueError(f"sampler state version {state.get('version')!r}, this code reads {STATE_VERSION}")
        if int(state["num_samples"]) != self.num_samples or int(state["seed"]) != self.seed:
            raise ValueError(f"the checkpoint's data order was {state['num_samples']} examples with seed "
                             f"{state['seed']}; this run has {self.num_samples} with seed {self.seed} (same episodes "
                             "and --seed needed to resume)")
        notes = []
        saved_global = int(state["batch_size"]) * int(state["world_size"]) * int(state["grad_accum"])
        if saved_global != self.global_batch:
            notes.append(f"global batch {saved_global} -> {self.global_batch}: the data stream continues from "
                         "the same example, the loss curve is no longer that of an uninterrupted run")
        self.position = int(state["position"])
        return notes
