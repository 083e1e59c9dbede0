"""The pieces every CogACT-style policy shares: the chunk shape, the dataset statistics a policy unnormalizes with.

The ``Policy`` protocol itself (what the policy server and the in-process client accept) is a contract of the whole
stack: runtime/contracts/policy.py.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

CHUNK_SHAPE = (16, 7)


class UnknownUnnormKey(KeyError):
    """The requested dataset statistics are not in the policy's statistics; the message lists the known keys."""

    def __str__(self) -> str:  # KeyError repr-quotes its argument; keep the sentence readable
        return str(self.args[0])


def resolve_unnorm_key(statistics: dict[str, Any], unnorm_key: str | None) -> str:
    """The statistics key to unnormalize with: the only one when None is given, else `unnorm_key` if known."""
    known = ", ".join(sorted(statistics)) or "(none: the statistics are empty)"
    if unnorm_key is None:
        if len(statistics) == 1:
            return next(iter(statistics))
        raise UnknownUnnormKey(f"unnorm_key is required when the policy has several datasets; known: {known}")
    if unnorm_key not in statistics:
        raise UnknownUnnormKey(f"unnorm_key {unnorm_key!r} not in the policy's statistics; known: {known}")
    return unnorm_key


def sample_actions(
    action_model: Any,
    cognition: Tensor,
    cfg_scale: float,
    ddim_steps: int,
    seed: int | None = None,
    noise: "np.ndarray | Tensor | None" = None,
) -> np.ndarray:
    """Normalized (B, 16, 7) float32 numpy from an ActionModel; `noise` wins over `seed`; neither = fresh noise.

    Seeded noise is drawn on the CPU, so a seed gives the same chunk on every device.
    """
    if not 1 <= ddim_steps <= action_model.diffusion.num_timesteps:
        raise ValueError(f"ddim_steps must be in 1..{action_model.diffusion.num_timesteps}, got {ddim_steps}")
    if not np.isfinite(cfg_scale) or cfg_scale < 0:
        raise ValueError(f"cfg_scale must be finite and >= 0, got {cfg_scale}")
    noise_t: Tensor | None = None
    generator: torch.Generator | None = None
    if noise is not None:
        noise_t = noise if isinstance(noise, Tensor) else torch.from_numpy(np.asarray(noise, dtype=np.float32))
        noise_t = noise_t.to(cognition.device, torch.float32)
        if not torch.isfinite(noise_t).all():
            raise ValueError("noise contains non-finite values")
    elif seed is not None:
        generator = torch.Generator(device="cpu").manual_seed(int(seed))
    out = action_model.sample(cognition.float(), cfg_scale=cfg_scale, ddim_steps=ddim_steps, noise=noise_t,
                              generator=generator)
    return out.float().cpu().numpy()


def reference_normalized(raw: np.ndarray) -> np.ndarray:
    """The reference's returned normalized chunk: gripper (last column) -> 0/1 at 0.5, then clip to [-1, 1]."""
    out = np.array(raw, dtype=np.float32, copy=True)
    out[..., -1] = np.where(out[..., -1] < 0.5, 0.0, 1.0)
    return np.clip(out, -1.0, 1.0)


def single_noise(noise: "np.ndarray | Tensor | None") -> "np.ndarray | Tensor | None":
    """A (16, 7) noise for one observation becomes (1, 16, 7); None and batched noise pass through."""
    if noise is not None and len(tuple(noise.shape)) == 2:
        return noise[None]
    return noise


class ChunkPredictor:
    """predict_action / predict_action_batch / predict for a model with a cognition feature and an ActionModel.

    The host class provides: `cognition(images, instructions) -> (B, 1, D)`, `action_model`, `statistics`
    ({unnorm_key: {"action": {...}}}), `cfg_scale`, `ddim_steps`.
    """

    statistics: dict[str, Any]
    cfg_scale: float
    ddim_steps: int

    @property
    def unnorm_keys(self) -> tuple[str, ...]:
        return tuple(self.statistics)

    def resolve_unnorm_key(self, unnorm_key: str | None) -> str:
        return resolve_unnorm_key(self.statistics, unnorm_key)

    def predict_action_batch(
        self,
        images: Any,
        instructions: Any,
        unnorm_key: str | None = None,
        cfg_scale: float | None = None,
        ddim_steps: int | None = None,
        seed: int | None = None,
        noise: "np.ndarray | Tensor | None" = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(unnormalized (B, 16, 7), normalized (B, 16, 7)) float32 numpy; deterministic given seed or noise.

        `normalized` is what the reference returns: the sampler's output with the gripper binarized at 0.5 and
        everything clipped to [-1, 1] (the raw sample is `sample_actions(...)`).
        """
        from policy.normalization import unnormalize_actions  # policy.normalization imports this module

        key = self.resolve_unnorm_key(unnorm_key)
        cognition = self.cognition(images, instructions)
        normalized = sample_actions(
            self.action_model, cognition,
            self.cfg_scale if cfg_scale is None else cfg_scale,
            self.ddim_steps if ddim_steps is None else ddim_steps,
            seed, noise,
        )
        actions = unnormalize_actions(normalized, self.statistics[key]["action"]).astype(np.float32)
        return actions, reference_normalized(normalized)

    def predict_action(
        self,
        image: Any,
        instruction: str,
        unnorm_key: str | None = None,
        cfg_scale: float | None = None,
        ddim_steps: int | None = None,
        seed: int | None = None,
        noise: "np.ndarray | Tensor | None" = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(actions (16, 7) unnormalized, normalized (16, 7)) for one observation."""
        unnorm, norm = self.predict_action_batch([image], [instruction], unnorm_key, cfg_scale, ddim_steps, seed,
                                                 single_noise(noise))
        return unnorm[0], norm[0]

    def predict(self, image: Any, instruction: str, unnorm_key: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The Policy protocol: predict_action with the model's default cfg_scale and ddim_steps."""
        return self.predict_action(image, instruction, unnorm_key)
