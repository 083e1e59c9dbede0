"""A small cognition backbone for CPU and simulation: same data flow as CogACT, about 1/500 of its size.

    image (any H x W) --square crop, 224 Lanczos (deploy framing)--> resize S (bilinear) --> ImageNet normalize
        --CNN: 4 stride-2 residual stages (GroupNorm, SiLU), each FiLM-modulated by the instruction-->
        (B, (S/16)^2, D) patch tokens
    instruction --lowercase words, CRC32 hash into `text_buckets` rows--> (B, <= max_words, D) word tokens
    [cognition token, patch tokens + pos, word tokens + pos] --pre-LN transformer (padding masked)-->
        LayerNorm(output at the cognition token) = cognition feature (B, 1, D)
    cognition --ActionModel (DiT, DDIM 10 steps, CFG 1.5)--> normalized (B, 16, 7) --q01/q99--> actions

Like CogACT, the cognition feature is one token that attended to both the image and the instruction, and the DiT
is conditioned on it alone.

Instruction FiLM (`film_words` > 0; feature-wise linear modulation, Perez et al. 2018, as RT-1 and BC-Z condition
their image encoders on language): the first `film_words` word slots, each a `film_dim` embedding (zero for absent
words), are concatenated in order -> MLP -> per stage (gamma, beta) over its channels, and the stage's output becomes
``x * (1 + gamma) + beta``. The slots keep word order, so "the red block on the blue plate" and "the blue block on
the red plate" modulate differently. The last layer starts at zero (every stage the identity at step 0). Why it is
there: trained without it on 387 demonstrations, the cognition token learned to ignore the instruction (cosine
0.999 between the features of one image under three different instructions) and the DiT sampled the average
task. Files written before this option load with `film_words = 0`, as they were trained.

Spatial-softmax keypoints (`keypoints`; Levine et al. 2016, "End-to-end training of deep visuomotor policies"):
each channel c of the last feature map F_c (h x w) gives the expected image coordinates under softmax(F_c),
``(sum_ij softmax(F_c)_ij x_j, sum_ij softmax(F_c)_ij y_i)`` with x, y in [-1, 1]; the 2C numbers, projected to D,
are added to the cognition token before fusion. Attention starts uniform, and a uniform average of patch tokens
carries no position (the average of the position embeddings is a constant): without this the feature knows what
is in the image but not where, which is what a reaching action needs first.

Weights are random until trained (`loss()` gives the diffusion training objective
end-to-end); saved to and loaded from one file (`save_small_policy` / `load_small_policy`, `--small-model FILE`).
"""

from __future__ import annotations

import re
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from PIL import Image
from torch import Tensor, nn

from policy.action_model import ActionModel
from policy.cogact_policy import ChunkPredictor
from policy.vla.config import IMAGENET_MEAN, IMAGENET_STD
from policy.vla.preprocess import as_image_list, deploy_frame

FILE_FORMAT = "cogact-robot/small-policy"
FILE_VERSION = 1
_WORD = re.compile(r"[a-z0-9]+")

# Representative per-step limits for random-init benchmarks and simulation when no training data exists yet:
# translation +-2 cm, rotation +-0.1 rad per 0.2 s step (q01/q99), gripper not normalized. Replace with the
# dataset_statistics of the data the policy is trained on.
SIM_DEFAULT_STATISTICS: dict[str, Any] = {
    "sim_default": {
        "action": {
            "q01": [-0.02, -0.02, -0.02, -0.1, -0.1, -0.1, 0.0],
            "q99": [0.02, 0.02, 0.02, 0.1, 0.1, 0.1, 1.0],
            "min": [-0.03, -0.03, -0.03, -0.15, -0.15, -0.15, 0.0],
            "max": [0.03, 0.03, 0.03, 0.15, 0.15, 0.15, 1.0],
            "mean": [0.0] * 6 + [0.5],
            "std": [0.01] * 3 + [0.05] * 3 + [0.5],
            "mask": [True] * 6 + [False],
        },
    },
}


@dataclass(frozen=True)
class SmallPolicyConfig:
    image_size: int = 128
    cnn_channels: tuple[int, ...] = (32, 64, 128, 192)
    width: int = 256  # cognition feature size D (the DiT's token_size)
    text_buckets: int = 4096
    max_words: int = 32
    fusion_layers: int = 2
    fusion_heads: int = 4
    # The action module: CogACT's DiT at 4 blocks x 256 wide x 4 heads (3.4M parameters). DiT-S (6 x 384, the
    # paper's smallest) is ~2.5x slower per chunk on a shared 2-core CPU; pass those sizes for it.
    action_model_type: str = "DiT-XS"
    action_hidden_size: int | None = 256
    action_depth: int | None = 4
    action_num_heads: int | None = 4
    cfg_scale: float = 1.5
    ddim_steps: int = 10
    film_words: int = 12  # instruction FiLM of the CNN stages over the first N words (0: off)
    film_dim: int = 32
    keypoints: bool = True  # spatial-softmax keypoints of the last feature map added to the cognition token
    extra: dict[str, Any] = field(default_factory=dict)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "SmallPolicyConfig":
        d = dict(d)
        d["cnn_channels"] = tuple(d["cnn_channels"])
        d.setdefault("film_words", 0)  # files from before these options were trained without them
        d.setdefault("keypoints", False)
        return SmallPolicyConfig(**d)


def hash_words(instruction: str, buckets: int, max_words: int) -> list[int]:
    """Word ids in 1..buckets (0 is padding): crc32(word) mod buckets + 1, for the first max_words words."""
    if not isinstance(instruction, str):
        raise ValueError(f"instruction must be a string, got {type(instruction).__name__}")
    words = _WORD.findall(instruction.lower())
    if not words:
        raise ValueError(f"instruction {instruction!r} has no words")
    return [zlib.crc32(w.encode()) % buckets + 1 for w in words[:max_words]]


class ResidualStage(nn.Module):
    """conv3x3 stride 2 -> GN -> SiLU -> conv3x3 -> GN, plus a strided 1x1 shortcut, then SiLU."""

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        groups = 8 if c_out % 8 == 0 else 1
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride=2, padding=1, bias=False)
        self.norm1 = nn.GroupNorm(groups, c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, padding=1, bias=False)
        self.norm2 = nn.GroupNorm(groups, c_out)
        self.shortcut = nn.Conv2d(c_in, c_out, 1, stride=2, bias=False)
        self.act = nn.SiLU()

    def forward(self, x: Tensor) -> Tensor:
        y = self.act(self.norm1(self.conv1(x)))
        return self.act(self.norm2(self.conv2(y)) + self.shortcut(x))


class InstructionFiLM(nn.Module):
    """Word ids (B, W) -> per CNN stage (gamma, beta), each (B, C, 1, 1); see the module docstring."""

    def __init__(self, cfg: "SmallPolicyConfig") -> None:
        super().__init__()
        self.words = cfg.film_words
        self.channels = tuple(cfg.cnn_channels)
        self.embed = nn.Embedding(cfg.text_buckets + 1, cfg.film_dim, padding_idx=0)
        hidden = 2 * cfg.width
        self.mlp = nn.Sequential(nn.Linear(cfg.film_words * cfg.film_dim, hidden), nn.SiLU(),
                                 nn.Linear(hidden, 2 * sum(self.channels)))
        nn.init.zeros_(self.mlp[-1].weight)
        nn.init.zeros_(self.mlp[-1].bias)

    def forward(self, word_ids: Tensor) -> list[tuple[Tensor, Tensor]]:
        ids = word_ids[:, : self.words]
        if ids.shape[1] < self.words:
            ids = nn.functional.pad(ids, (0, self.words - ids.shape[1]))
        params = self.mlp(self.embed(ids).flatten(1))
        out, start = [], 0
        for c in self.channels:
            gamma = params[:, start:start + c, None, None]
            beta = params[:, start + c:start + 2 * c, None, None]
            out.append((gamma, beta))
            start += 2 * c
        return out


def spatial_softmax_keypoints(features: Tensor) -> Tensor:
    """(B, C, h, w) -> (B, 2C): per channel the softmax-weighted mean (x, y), each in [-1, 1]."""
    b, c, h, w = features.shape
    weights = torch.softmax(features.float().flatten(2), dim=-1).view(b, c, h, w)
    xs = torch.linspace(-1.0, 1.0, w, device=features.device)
    ys = torch.linspace(-1.0, 1.0, h, device=features.device)
    x = (weights.sum(2) * xs).sum(-1)
    y = (weights.sum(3) * ys).sum(-1)
    return torch.cat([x, y], dim=1)


class SmallCognitionBackbone(nn.Module):
    """(pixels (B, 3, S, S), word ids (B, W), word mask (B, W)) -> cognition (B, 1, D)."""

    def __init__(self, cfg: SmallPolicyConfig) -> None:
        super().__init__()
        chans = (3,) + tuple(cfg.cnn_channels)
        self.cnn = nn.Sequential(*[ResidualStage(a, b) for a, b in zip(chans[:-1], chans[1:])])
        self.film = InstructionFiLM(cfg) if cfg.film_words > 0 else None
        self.keypoint_proj = nn.Linear(2 * chans[-1], cfg.width) if cfg.keypoints else None
        self.patch_proj = nn.Linear(chans[-1], cfg.width)
        grid = cfg.image_size // 2 ** len(cfg.cnn_channels)
        self.image_pos = nn.Parameter(0.02 * torch.randn(grid * grid, cfg.width))
        self.word_embed = nn.Embedding(cfg.text_buckets + 1, cfg.width, padding_idx=0)
        self.word_pos = nn.Parameter(0.02 * torch.randn(cfg.max_words, cfg.width))
        self.cognition_token = nn.Parameter(0.02 * torch.randn(1, 1, cfg.width))
        layer = nn.TransformerEncoderLayer(cfg.width, cfg.fusion_heads, dim_feedforward=4 * cfg.width, dropout=0.0,
                                           activation="gelu", batch_first=True, norm_first=True)
        self.fusion = nn.TransformerEncoder(layer, cfg.fusion_layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(cfg.width)

    def forward(self, pixels: Tensor, word_ids: Tensor, word_mask: Tensor) -> Tensor:
        b = pixels.shape[0]
        x = pixels
        if self.film is None:
            x = self.cnn(x)
        else:
            for stage, (gamma, beta) in zip(self.cnn, self.film(word_ids)):
                x = stage(x) * (1.0 + gamma) + beta
        patches = self.patch_proj(x.flatten(2).transpose(1, 2)) + self.image_pos
        words = self.word_embed(word_ids) + self.word_pos[: word_ids.shape[1]]
        cognition = self.cognition_token.expand(b, -1, -1)
        if self.keypoint_proj is not None:
            cognition = cognition + self.keypoint_proj(spatial_softmax_keypoints(x).to(patches.dtype)).unsqueeze(1)
        tokens = torch.cat([cognition, patches, words], dim=1)
        keep = torch.cat([torch.ones(b, 1 + patches.shape[1], dtype=torch.bool, device=pixels.device), word_mask], 1)
        out = self.fusion(tokens, src_key_padding_mask=~keep)
        return self.norm(out[:, :1])


class SmallPolicy(ChunkPredictor, nn.Module):
    """A Policy (policy.cogact_policy) with the CogACT interface: predict_action / predict_action_batch / predict."""

    def __init__(self, cfg: SmallPolicyConfig, statistics: dict[str, Any] | None = None,
                 model_id: str = "cogact-small-cpu") -> None:
        super().__init__()
        self.config = cfg
        self.backbone = SmallCognitionBackbone(cfg)
        self.action_model = ActionModel(
            model_type=cfg.action_model_type, token_size=cfg.width, hidden_size=cfg.action_hidden_size,
            depth=cfg.action_depth, num_heads=cfg.action_num_heads,
        )
        self.statistics: dict[str, Any] = dict(SIM_DEFAULT_STATISTICS if statistics is None else statistics)
        self.model_id = model_id
        self.action_frame: str | None = None
        self.cfg_scale = cfg.cfg_scale
        self.ddim_steps = cfg.ddim_steps
        # inference precision of the backbone (policy/inference_precision.py): bfloat16 runs its forward under
        # autocast; the cognition feature handed on is float32 either way
        self.backbone_dtype = torch.float32
        self.register_buffer("pixel_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("pixel_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    @property
    def device(self) -> torch.device:
        return self.pixel_mean.device

    def set_backbone_dtype(self, dtype: torch.dtype) -> None:
        if dtype not in (torch.float32, torch.bfloat16):
            raise ValueError(f"backbone dtype must be torch.float32 or torch.bfloat16, got {dtype}")
        self.backbone_dtype = dtype

    def preprocess(self, images: Sequence[Any]) -> Tensor:
        s = self.config.image_size
        arrays = [np.asarray(deploy_frame(im).resize((s, s), Image.BILINEAR), dtype=np.float32) for im in images]
        # contiguous NCHW: torch 2.14's CPU conv backward corrupts memory on channels-last (permuted) inputs
        x = torch.from_numpy(np.stack(arrays)).permute(0, 3, 1, 2).contiguous().to(self.device) / 255.0
        return (x - self.pixel_mean) / self.pixel_std

    def encode_instructions(self, instructions: Sequence[str]) -> tuple[Tensor, Tensor]:
        seqs = [hash_words(t, self.config.text_buckets, self.config.max_words) for t in instructions]
        width = max(len(s) for s in seqs)
        ids = torch.zeros(len(seqs), width, dtype=torch.long)
        for i, s in enumerate(seqs):
            ids[i, : len(s)] = torch.tensor(s)
        return ids.to(self.device), (ids != 0).to(self.device)

    def cognition_features(self, images: Sequence[Any], instructions: Sequence[str]) -> Tensor:
        if isinstance(instructions, str):
            instructions = [instructions]
        images = as_image_list(images)
        if len(images) != len(instructions) or len(images) == 0:
            raise ValueError(f"need as many images as instructions (>= 1), got {len(images)} and {len(instructions)}")
        ids, mask = self.encode_instructions(instructions)
        return self.backbone(self.preprocess(images), ids, mask)

    @torch.inference_mode()
    def cognition(self, images: Sequence[Any], instructions: Sequence[str]) -> Tensor:
        """(B, 1, width) float32 cognition features."""
        if self.backbone_dtype == torch.float32:
            return self.cognition_features(images, instructions)
        with torch.autocast(self.device.type, dtype=self.backbone_dtype):
            return self.cognition_features(images, instructions).float()

    def loss(self, images: Sequence[Any], instructions: Sequence[str], actions: Tensor,
             repeated_diffusion_steps: int = 4) -> Tensor:
        """Diffusion training objective end-to-end (backbone + DiT); actions normalized (B, 16, 7)."""
        cognition = self.cognition_features(images, instructions)
        return self.action_model.loss(actions.to(cognition.device), cognition, repeated_diffusion_steps)


def build_small_policy(seed: int = 0, statistics: dict[str, Any] | None = None,
                       config: SmallPolicyConfig | None = None) -> SmallPolicy:
    """A randomly initialised SmallPolicy (deterministic given seed), in eval mode, for benchmarks and tests."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        policy = SmallPolicy(config or SmallPolicyConfig(), statistics)
    return policy.eval()


WEIGHT_DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16}


def save_small_policy(policy: SmallPolicy, path: "str | Path", weights_dtype: str = "float32") -> Path:
    """One file: {"format", "version", "config", "statistics", "model_id", "weights_dtype", "state_dict"}
    (torch.save). weights_dtype "bfloat16" halves the file (the shipped model: 14 MB instead of 28 MB); the loader
    casts every tensor back to float32, so a bf16 file runs exactly as its rounded float32 weights would."""
    if weights_dtype not in WEIGHT_DTYPES:
        raise ValueError(f"weights_dtype must be one of {', '.join(WEIGHT_DTYPES)}, got {weights_dtype!r}")
    dtype = WEIGHT_DTYPES[weights_dtype]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: (v.detach().cpu().to(dtype) if v.is_floating_point() else v.detach().cpu())
             for k, v in policy.state_dict().items()}
    torch.save({
        "format": FILE_FORMAT, "version": FILE_VERSION, "config": asdict(policy.config),
        "statistics": policy.statistics, "model_id": policy.model_id, "weights_dtype": weights_dtype,
        "state_dict": state,
    }, path)
    return path


def load_small_policy(path: "str | Path", device: "torch.device | str" = "cpu") -> SmallPolicy:
    """Load a file written by save_small_policy; a wrong file is a ValueError saying what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"small policy file not found: {path}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ValueError(f"{path}: cannot be read as a torch file ({type(exc).__name__}: {exc})") from exc
    if not isinstance(blob, dict) or blob.get("format") != FILE_FORMAT:
        raise ValueError(f"{path}: not a small-policy file (expected format {FILE_FORMAT!r})")
    if blob.get("version") != FILE_VERSION:
        raise ValueError(f"{path}: small-policy file version {blob.get('version')!r}, this code reads {FILE_VERSION}")
    policy = SmallPolicy(SmallPolicyConfig.from_dict(blob["config"]), blob["statistics"], blob.get("model_id", ""))
    state = {k: (v.float() if torch.is_tensor(v) and v.is_floating_point() else v) for k, v in blob["state_dict"].items()}
    result = policy.load_state_dict(state, strict=False)
    if result.missing_keys or result.unexpected_keys:
        raise ValueError(f"{path}: state dict does not match: missing {result.missing_keys[:8]}, "
                         f"unexpected {result.unexpected_keys[:8]}")
    return policy.to(device).eval()
