"""ActionModel: the CogACT diffusion action module (DiT + diffusion process), training loss and sampling.

State dict keys are `net.*`, exactly the released checkpoint's `model["action_model"]`, so
`ActionModel(...).load_state_dict(ckpt["model"]["action_model"], strict=True)` works.
"""

from __future__ import annotations

import copy
import math

import torch
from torch import Tensor, nn

from policy.action_model.diffusion import GaussianDiffusion, repeat_for_diffusion
from policy.action_model.dit import ACTION_MODEL_CONFIGS, DiT
from policy.action_model.sampler import FastDDIMSampler


def count_parameters(module: nn.Module) -> int:
    """Number of parameters (works on the meta device)."""
    return sum(p.numel() for p in module.parameters())


class ActionModel(nn.Module):
    """Diffusion action head conditioned on the cognition feature of the VLM.

    model_type: "DiT-S" / "DiT-B" / "DiT-L", or any name with hidden_size, depth and num_heads given (these
    three, when given, also override a named config).
    """

    def __init__(
        self,
        model_type: str = "DiT-B",
        token_size: int = 4096,
        in_channels: int = 7,
        future_action_window_size: int = 15,
        past_action_window_size: int = 0,
        hidden_size: int | None = None,
        depth: int | None = None,
        num_heads: int | None = None,
        diffusion_steps: int = 100,
    ) -> None:
        super().__init__()
        base = ACTION_MODEL_CONFIGS.get(model_type)
        if base is None and None in (hidden_size, depth, num_heads):
            raise ValueError(
                f"unknown action model type {model_type!r}; known: {sorted(ACTION_MODEL_CONFIGS)}, "
                f"or pass hidden_size, depth and num_heads for a custom size"
            )
        if past_action_window_size != 0:
            raise ValueError(
                f"past_action_window_size={past_action_window_size} is not supported: the released models condition "
                f"on the cognition feature only (0); the history embedder exists for checkpoint compatibility"
            )
        self.model_type = model_type
        self.hidden_size = hidden_size if hidden_size is not None else base.hidden_size
        self.depth = depth if depth is not None else base.depth
        self.num_heads = num_heads if num_heads is not None else base.num_heads
        self.token_size = token_size
        self.in_channels = in_channels
        self.future_action_window_size = future_action_window_size
        self.past_action_window_size = past_action_window_size
        self.net = DiT(
            in_channels=in_channels,
            hidden_size=self.hidden_size,
            depth=self.depth,
            num_heads=self.num_heads,
            token_size=token_size,
            future_action_window_size=future_action_window_size,
            past_action_window_size=past_action_window_size,
        )
        self.diffusion = GaussianDiffusion(diffusion_steps)
        self._samplers: dict[tuple[int, torch.dtype], FastDDIMSampler] = {}
        self.sample_in_inference_mode = True  # False: sample under no_grad only
        # sampling precision (policy/inference_precision.py): float32, or a bfloat16 copy of the DiT made from the
        # float32 weights and remade when they change; training and loss() always use self.net
        self.compute_dtype = torch.float32
        self._reduced_net: tuple[tuple, DiT] | None = None

    def set_compute_dtype(self, dtype: torch.dtype) -> None:
        if dtype not in (torch.float32, torch.bfloat16):
            raise ValueError(f"compute dtype must be torch.float32 or torch.bfloat16, got {dtype}")
        self.compute_dtype = dtype
        if dtype == torch.float32:
            self._reduced_net = None

    def _sampling_net(self) -> DiT:
        if self.compute_dtype == torch.float32:
            return self.net
        key = tuple((p.data_ptr(), p._version) for p in self.net.parameters())
        if self._reduced_net is None or self._reduced_net[0] != key:
            self._samplers = {k: v for k, v in self._samplers.items() if k[1] == torch.float32}
            self._reduced_net = (key, copy.deepcopy(self.net).to(self.compute_dtype).eval())
        return self._reduced_net[1]

    @property
    def chunk_length(self) -> int:
        return self.future_action_window_size + 1

    def loss(
        self,
        actions: Tensor,
        cognition: Tensor,
        repeated_diffusion_steps: int = 4,
        generator: torch.Generator | None = None,
    ) -> Tensor:
        """Noise-prediction MSE. actions (B, 16, 7) normalized, cognition (B, 1, token_size).

        Each example is used R = repeated_diffusion_steps times with its own noise and t ~ U{0..T-1}; each copy's
        cognition is replaced by `uncondition` with p = 0.1 (CFG dropout) while the module is in training mode.
        """
        self._check_inputs(actions, cognition)
        dtype = self.net.x_embedder.linear.weight.dtype
        x0, z = repeat_for_diffusion(actions.to(dtype), cognition.to(dtype), repeated_diffusion_steps)
        noise = torch.randn(x0.shape, device=x0.device, dtype=x0.dtype, generator=generator)
        t = self.diffusion.sample_timesteps(x0.shape[0], x0.device, generator)
        x_t = self.diffusion.q_sample(x0, t, noise)
        eps = self.net(x_t, t, z, drop_condition=self.training)
        return ((eps - noise) ** 2).mean()

    @torch.no_grad()
    def sample(
        self,
        cognition: Tensor,
        cfg_scale: float = 1.5,
        ddim_steps: int = 10,
        noise: Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> Tensor:
        """DDIM (eta 0) with classifier-free guidance (on iff cfg_scale > 1) -> normalized actions (B, 16, 7).

        Deterministic given `noise` (B, 16, 7) or a seeded `generator` (noise ~ N(0, I) drawn from it).
        """
        if not math.isfinite(cfg_scale) or cfg_scale < 0:
            raise ValueError(f"cfg_scale must be finite and >= 0, got {cfg_scale}")
        if cognition.dim() == 2:
            cognition = cognition[:, None]
        if cognition.dim() != 3 or cognition.shape[1] != 1 or cognition.shape[2] != self.token_size:
            raise ValueError(f"cognition must be (B, 1, {self.token_size}), got {tuple(cognition.shape)}")
        if noise is None:
            noise = self.initial_noise(cognition.shape[0], generator, cognition.device)
        expected = (cognition.shape[0], self.chunk_length, self.in_channels)
        if tuple(noise.shape) != expected:
            raise ValueError(f"noise must be {expected}, got {tuple(noise.shape)}")
        net = self._sampling_net()
        sampler = self._samplers.get((ddim_steps, self.compute_dtype))
        if sampler is None or sampler.net is not net:
            sampler = self._samplers[(ddim_steps, self.compute_dtype)] = FastDDIMSampler(net, self.diffusion, ddim_steps)
        sampler.inference_mode = self.sample_in_inference_mode
        return sampler.sample(cognition, noise.to(cognition.device), cfg_scale).clone()

    def initial_noise(
        self, batch: int, generator: torch.Generator | None = None, device: torch.device | str | None = None
    ) -> Tensor:
        device = device if device is not None else self.net.x_embedder.linear.weight.device
        gen_device = generator.device if generator is not None else device
        noise = torch.randn(batch, self.chunk_length, self.in_channels, generator=generator, device=gen_device)
        return noise.to(device)

    def _check_inputs(self, actions: Tensor, cognition: Tensor) -> None:
        if actions.dim() != 3 or actions.shape[1:] != (self.chunk_length, self.in_channels):
            raise ValueError(f"actions must be (B, {self.chunk_length}, {self.in_channels}), got {tuple(actions.shape)}")
        if cognition.shape != (actions.shape[0], 1, self.token_size):
            raise ValueError(
                f"cognition must be ({actions.shape[0]}, 1, {self.token_size}), got {tuple(cognition.shape)}"
            )
