"""CogACT: fused vision featurizer -> projector -> LLaMA-2 cognition feature -> DiT action module.

    pixels {dino, siglip} --featurizer--> (B, 256, 2176) --projector--> (B, 256, 4096)
    ids [BOS, prompt, ▁, EOS] --embed--> (B, L, 4096)
    decoder input  [BOS, 256 patch embeddings, prompt, ▁, EOS]    (right-padded with <PAD> in a batch)
    cognition      final-norm hidden state at the last non-pad position (the EOS)   (B, 1, 4096)
    actions        ActionModel.sample(cognition): DDIM + CFG -> (B, 16, 7) in [-1, 1] -> unnormalize (q01/q99)

Precision: the backbone (vision, projector, LLM) runs in `backbone_dtype` (bf16 by default on a GPU that supports
it, fp32 on CPU); the action module stays fp32 and the cognition feature is cast to fp32 before it, as in the
reference release.
"""

from __future__ import annotations

from typing import Any, Sequence

import torch
from torch import Tensor, nn

from policy.action_model import ActionModel
from policy.cogact_policy import ChunkPredictor
from policy.vla.config import VLAArchitecture
from policy.vla.language import LlamaBackbone, PromptTokenizer, right_pad
from policy.vla.preprocess import DinoSigLIPTransform, as_image_list, deploy_frame
from policy.vla.projector import FusedMLPProjector
from policy.vla.vision import DinoSigLIPFeaturizer

ImageLike = "np.ndarray | Image.Image"


def default_backbone_dtype(device: "torch.device | str") -> torch.dtype:
    """bf16 on a CUDA device that supports it, else fp32 (CPU bf16 matmuls are slow on most CPUs)."""
    device = torch.device(device)
    if device.type == "cuda" and torch.cuda.is_available() and torch.cuda.is_bf16_supported():
        return torch.bfloat16
    return torch.float32


def build_action_model(arch: VLAArchitecture) -> ActionModel:
    """The DiT action module of `arch`, freshly initialised, conditioned on the LLM's hidden size."""
    a = arch.action
    return ActionModel(
        model_type=a.model_type, token_size=arch.llm.hidden_size, in_channels=a.in_channels,
        future_action_window_size=a.future_action_window_size, past_action_window_size=a.past_action_window_size,
        hidden_size=a.hidden_size, depth=a.depth, num_heads=a.num_heads,
    )


class CogACT(ChunkPredictor, nn.Module):
    """The full model. Submodule names match the checkpoint: vision_backbone, projector, llm_backbone, action_model."""

    def __init__(
        self,
        arch: VLAArchitecture,
        tokenizer: PromptTokenizer | None = None,
        statistics: dict[str, Any] | None = None,
        model_id: str = "cogact",
        center_crop: bool = False,
        square_crop: bool = True,
        cfg_scale: float = 1.5,
        ddim_steps: int = 10,
    ) -> None:
        super().__init__()
        arch.validate()
        self.arch = arch
        self.vision_backbone = DinoSigLIPFeaturizer(arch.dino, arch.siglip)
        self.projector = FusedMLPProjector(arch.fused_vision_dim, arch.llm.hidden_size)
        self.llm_backbone = LlamaBackbone(arch.llm)
        self.action_model = build_action_model(arch)
        self.image_transform = DinoSigLIPTransform(arch.dino, arch.siglip)
        self.tokenizer: PromptTokenizer | None = None
        if tokenizer is not None:
            self.set_tokenizer(tokenizer)
        self.statistics: dict[str, Any] = dict(statistics or {})
        self.model_id = model_id
        self.action_frame: str | None = None  # the runtime's robot YAML names the frame the checkpoint was trained in
        self.center_crop = center_crop
        self.square_crop = square_crop
        self.cfg_scale = cfg_scale
        self.ddim_steps = ddim_steps

    # ---- setup ------------------------------------------------------------------------------------------------
    def set_tokenizer(self, tokenizer: PromptTokenizer) -> None:
        if len(tokenizer) > self.arch.llm.vocab_size:
            raise ValueError(
                f"tokenizer has {len(tokenizer)} tokens but the LLM embedding has {self.arch.llm.vocab_size} rows"
            )
        self.tokenizer = tokenizer

    def set_precision(self, device: "torch.device | str", backbone_dtype: torch.dtype | None = None) -> "CogACT":
        """Move to `device`; backbone in backbone_dtype (default: default_backbone_dtype(device)), DiT in fp32."""
        dtype = backbone_dtype or default_backbone_dtype(device)
        # one tensor at a time to (device, dtype): a 7B fp32 checkpoint never sits on the GPU in fp32 as a whole
        for module in (self.vision_backbone, self.projector, self.llm_backbone):
            module.to(device=device, dtype=dtype)
        self.action_model.to(device=device, dtype=torch.float32)
        self.llm_backbone.reset_rotary(device)
        return self

    @property
    def device(self) -> torch.device:
        return self.projector.projector[0].weight.device

    @property
    def backbone_dtype(self) -> torch.dtype:
        return self.projector.projector[0].weight.dtype

    # ---- forward pieces -----------------------------------------------------------------------------------------
    @torch.inference_mode()
    def cognition(self, images: Sequence[ImageLike], instructions: Sequence[str]) -> Tensor:
        """(B, 1, llm_hidden) float32 cognition features for B (image, instruction) pairs."""
        return self.cognition_features(images, instructions)

    def loss(self, images: Sequence[ImageLike], instructions: Sequence[str], actions: Tensor,
             repeated_diffusion_steps: int = 4) -> Tensor:
        """Training loss (full finetune): noise-prediction MSE of the action module on normalized (B, 16, 7)."""
        cognition = self.cognition_features(images, instructions)
        return self.action_model.loss(actions.to(cognition.device), cognition, repeated_diffusion_steps)

    def cognition_features(self, images: Sequence[ImageLike], instructions: Sequence[str]) -> Tensor:
        """cognition() with autograd available (for training); prefer cognition() for inference."""
        if self.tokenizer is None:
            raise RuntimeError("no tokenizer set: load the model with a tokenizer directory")
        if isinstance(instructions, str):
            instructions = [instructions]
        images = as_image_list(images)
        if len(images) != len(instructions) or len(images) == 0:
            raise ValueError(f"need as many images as instructions (>= 1), got {len(images)} and {len(instructions)}")
        frames = [deploy_frame(im, self.center_crop, self.square_crop) for im in images]
        pixels = {k: v.to(self.device, self.backbone_dtype) for k, v in self.image_transform(frames).items()}
        patches = self.projector(self.vision_backbone(pixels))  # (B, P, H)
        ids, mask = right_pad([self.tokenizer.encode(t) for t in instructions], self.tokenizer.pad_id)
        if ids.shape[1] + patches.shape[1] > self.arch.llm.max_position_embeddings:
            raise ValueError(f"prompt of {ids.shape[1]} tokens + {patches.shape[1]} image tokens exceeds the LLM's "
                             f"{self.arch.llm.max_position_embeddings} positions")
        ids, mask = ids.to(self.device), mask.to(self.device)
        text = self.llm_backbone.embed(ids).to(patches.dtype)  # (B, L, H)
        embeds = torch.cat([text[:, :1], patches, text[:, 1:]], dim=1)
        patch_mask = torch.ones(mask.shape[0], patches.shape[1], dtype=torch.bool, device=self.device)
        full_mask = torch.cat([mask[:, :1], patch_mask, mask[:, 1:]], dim=1)
        padded = not bool(full_mask.all())
        hidden = self.llm_backbone.last_hidden_state(embeds, full_mask.long() if padded else None)
        last = full_mask.sum(dim=1) - 1  # right padding: the last True is the EOS
        feature = hidden[torch.arange(hidden.shape[0], device=self.device), last]
        return feature[:, None].float()
