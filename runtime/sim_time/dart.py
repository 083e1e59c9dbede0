"""DART's noise-injected demonstrations on simulated time: a perturbed expert drives, the clean expert labels.

Behaviour cloning from the expert's own episodes shows only the states the expert visits; a learned policy that
drifts a few centimetres off them has never seen how to come back (the compounding error of imitation learning).
DART (Laskey, Lee, Fox, Dragan & Goldberg, "DART: Noise Injection for Robust Imitation Learning", CoRL 2017) widens
the demonstrations instead of handing the arm to the learner, as DAgger does (runtime/sim_time/expert_labels.py):
the expert still drives, with noise injected into what the runtime executes, and every step is labelled with the
expert's *clean* action for the state the noise led to. The labels stay the expert's, so the arm is never driven
by a policy that does not know the task, and the episodes stay near the expert's path, where the learner drifts.

`NoisyExpertClient` wraps the scripted expert's policy client. Each request is planned once (the expert's phase
machine steps exactly as in its own episodes); the clean chunk goes to ``sink(t_obs, actions)``, the episode
collector's ``expert_chunk`` (runtime/sim_time/episode_writer.py with ``label_period_s``), and the runtime gets the
chunk with the translation of every row shifted by the current perturbation ``n`` (metres per policy step, in the
action frame); the rotation and the gripper are left as planned.

The perturbation comes in bursts (a two-state Markov chain over requests, seeded per episode):

    off -> on with probability p_start per request: n ~ N(0, sigma^2 I_3), held for the burst
    on -> off with probability p_stop per request:  n = 0

Each burst pushes the arm ``|n|`` per step in one direction for 1 / p_stop requests on average (the ensembler
dilutes it with the older chunks' rows), and the expert's next clean chunk plans back from wherever it is. Between
bursts the arm is left alone, so the expert's phases that wait for a still arm (over the grasp point, over the
target) can end. Noise that is constant within a burst, rather than independent per step, is what moves the arm
centimetres away: independent rows average out in the ensemble.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from runtime.contracts import ActionChunk, Observation

#: receives (t_obs, the expert's clean 16 x 7 chunk for that observation)
LabelSink = Callable[[float, np.ndarray], None]


@dataclass(frozen=True)
class DartNoise:
    """The burst perturbation of the module docstring. sigma_m: per-axis standard deviation of the shift, metres per
    policy step; p_start / p_stop: per-request probabilities of a burst starting / ending."""

    sigma_m: float = 0.008
    p_start: float = 0.25
    p_stop: float = 0.4

    def __post_init__(self) -> None:
        if not (math.isfinite(self.sigma_m) and self.sigma_m >= 0):
            raise ValueError(f"DART noise sigma must be a finite number >= 0 (metres per step), got {self.sigma_m}")
        for name, p in (("p_start", self.p_start), ("p_stop", self.p_stop)):
            if not (0.0 <= p <= 1.0):
                raise ValueError(f"DART noise {name} must be a probability in [0, 1], got {p}")
        if self.p_stop == 0.0 and self.p_start > 0.0:
            raise ValueError("DART noise p_stop must be > 0: a burst that never ends stops the expert's still-arm "
                             "phases from ever ending")

    def as_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)


class BurstNoise:
    """The perturbation process: ``step()`` once per request returns the 3-vector shift for that chunk."""

    def __init__(self, noise: DartNoise, seed: int) -> None:
        self.noise = noise
        self._rng = np.random.default_rng(seed)
        self.shift = np.zeros(3)
        self.requests = 0
        self.perturbed = 0

    @property
    def on(self) -> bool:
        return bool(np.any(self.shift))

    def step(self) -> np.ndarray:
        n = self.noise
        u = self._rng.random()  # one draw per request whatever the state: the stream does not depend on branches
        d = self._rng.normal(0.0, n.sigma_m, 3)
        if self.on and u < n.p_stop:
            self.shift = np.zeros(3)
        elif not self.on and u < n.p_start:
            self.shift = d
        self.requests += 1
        self.perturbed += int(self.on)
        return self.shift.copy()


class NoisyExpertClient:
    """A policy client: the expert's chunk with the burst's shift for the runtime, the clean chunk for ``sink``."""

    def __init__(self, expert: Any, noise: DartNoise, seed: int, sink: LabelSink) -> None:
        self._expert = expert
        self._sink = sink
        self.process = BurstNoise(noise, seed)
        self.labelled = 0

    @property
    def timeout(self) -> float | None:
        return getattr(self._expert, "timeout", None)

    def meta(self) -> dict[str, Any]:
        return {**self._expert.meta(), "labels": "scripted expert, clean (DART)", "dart": self.process.noise.as_dict()}

    def close(self) -> None:
        self._expert.close()

    def infer(self, obs: Observation, timeout: float | None = None) -> ActionChunk:
        chunk = self._expert.infer(obs, timeout)
        clean = np.asarray(chunk.actions, dtype=np.float32)
        self._sink(float(obs.t_obs), clean.copy())
        self.labelled += 1
        noisy = clean.copy()
        noisy[:, :3] += self.process.step().astype(np.float32)
        return dataclasses.replace(chunk, actions=noisy)
