"""Fast DDIM + classifier-free-guidance sampler for the CogACT DiT (the default behind ActionModel.sample).

Same mathematics as the reference loop (policy/reference_sampler.py), reorganised so that a denoising step does
only the work that depends on the current sample x_t:

  prepared once per (weights version, batch size), reused across calls:
    * the timestep embeddings t_emb(t_k) of the DDIM steps (sinusoid + MLP),
    * the projected uncondition z_u = W_z u + b_z,
    * the positional embedding of the 16 action tokens folded into the x-embedder bias,
    * every Linear's weight packed for MKL sgemm at the row count it will see (see packed_linear.py);
  once per call, before the loop:
    * z_c = W_z cognition + b_z, the condition tokens c_k = t_emb(t_k) + z + pos_0 of every step, and block 0's
      LayerNorm + qkv of those tokens (one GEMM for all steps);
    * the DDIM coefficients: x_{k+1} = a_k x_k + b_k eps_k (diffusion.DDIMPlan);
    * the buffers of the 17-token sequence and of block 0's qkv, reused by every step (the outputs of the packed
      GEMMs still come from torch's allocator: MKL's packed GEMM op has no out= variant);
  per step:
    * the 16 action tokens enter block 0 identical in the cond and uncond halves: their LN + qkv is computed
      once (B rows) and written into both halves;
    * fused attention (torch.nn.functional.scaled_dot_product_attention); GELU(tanh) in place in its sigmoid form
      (in bf16 on CPU: fused into the MLP's first GEMM as a oneDNN post-op, packed_linear.py);
    * the last block computes queries, projection and MLP only for the 16 action tokens (the model drops the
      condition token's output);
    * guided eps = u + s (c - u), on iff s > 1.
No autograd: everything runs under torch.inference_mode (or no_grad with inference_mode=False).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from policy.action_model.diffusion import GaussianDiffusion
from policy.action_model.dit import LN_EPS, DiT
from policy.action_model.packed_linear import PackedLinear


_GELU_C = math.sqrt(2.0 / math.pi)


def gelu_tanh_inplace(x: Tensor) -> Tensor:
    """GELU (tanh approximation) in place, via the identity 0.5 x (1 + tanh z) = x * sigmoid(2 z),
    z = sqrt(2/pi) (x + 0.044715 x^3). Same function as F.gelu(approximate="tanh") (within 1e-6 here), about twice
    as fast on CPU for the (34, 4H) activations of a sampling step, and no new buffer beyond one temporary."""
    u = x * x
    u.mul_(2.0 * _GELU_C * 0.044715).add_(2.0 * _GELU_C).mul_(x).sigmoid_()
    return x.mul_(u)


@dataclass
class _BlockKernels:
    qkv: PackedLinear
    proj: PackedLinear
    fc1: PackedLinear
    fc2: PackedLinear


@dataclass
class _Prepared:
    t_emb: Tensor  # (S, H)
    z_uncond: Tensor  # (1, H)
    x_bias: Tensor  # (B*16, H): x_embedder bias + positional_embedding[1:], tiled over the batch
    blocks: list[_BlockKernels]
    final: PackedLinear


class FastDDIMSampler:
    """Deterministic (eta = 0) DDIM sampler bound to one DiT and one number of DDIM steps."""

    def __init__(self, net: DiT, diffusion: GaussianDiffusion, ddim_steps: int = 10, pack_weights: bool = True,
                 inference_mode: bool = True) -> None:
        self.net = net
        self.inference_mode = inference_mode  # False: plain no_grad (outputs usable as ordinary tensors)
        self.plan = diffusion.ddim_plan(ddim_steps)
        self.ddim_steps = ddim_steps
        self.pack_weights = pack_weights
        self._weights_version: tuple | None = None
        self._prepared: dict[tuple[int, bool], _Prepared] = {}  # (batch, guided) -> kernels, oldest first

    MAX_PREPARED = 2  # packed weight sets kept (each is one copy of the DiT's Linear weights)

    def __getstate__(self) -> dict:
        """Copies and pickles leave the prepared kernels behind (MKL-packed weights are opaque tensors)."""
        state = self.__dict__.copy()
        state["_prepared"] = {}
        state["_weights_version"] = None
        return state

    def invalidate(self) -> None:
        """Drop everything derived from the weights (done automatically when a parameter changes)."""
        self._prepared.clear()
        self._weights_version = None

    def sample(self, cognition: Tensor, noise: Tensor, cfg_scale: float = 1.5) -> Tensor:
        """cognition (B, 1, token_size), noise (B, 16, 7) -> actions (B, 16, 7) in the normalized space."""
        with torch.inference_mode() if self.inference_mode else torch.no_grad():
            prepared = self._prepare(noise.shape[0], cfg_scale > 1.0)
            return self._sample(prepared, cognition, noise, cfg_scale)

    # ------------------------------------------------------------------------------------------------------
    def _weights_key(self) -> tuple:
        return tuple((p.data_ptr(), p._version, p.dtype, p.device) for p in self.net.parameters())

    def _prepare(self, batch: int, guided: bool) -> _Prepared:
        version = self._weights_key()
        if version != self._weights_version:
            self.invalidate()  # release the old packed weights before packing new ones
            self._weights_version = version
        key = (batch, guided)
        if key in self._prepared:
            return self._prepared[key]
        while len(self._prepared) >= self.MAX_PREPARED:
            self._prepared.pop(next(iter(self._prepared)))
        net = self.net
        length = net.chunk_length
        n = 2 * batch if guided else batch
        pack = self.pack_weights
        t = torch.tensor(self.plan.timesteps, device=net.x_embedder.linear.weight.device)
        zl = net.z_embedder.linear
        kernels = []
        depth = len(net.blocks)
        for i, block in enumerate(net.blocks):
            rows = n * length if i == depth - 1 else n * (length + 1)
            kernels.append(
                _BlockKernels(
                    qkv=PackedLinear(block.attn.qkv, batch * length if i == 0 else n * (length + 1), pack),
                    proj=PackedLinear(block.attn.proj, rows, pack),
                    fc1=PackedLinear(block.mlp.fc1, rows, pack),
                    fc2=PackedLinear(block.mlp.fc2, rows, pack),
                )
            )
        self._prepared[key] = _Prepared(
            t_emb=net.t_embedder(t).contiguous(),
            z_uncond=F.linear(net.z_embedder.uncondition, zl.weight, zl.bias),
            x_bias=(net.x_embedder.linear.bias[None] + net.positional_embedding[1:]).repeat(batch, 1).contiguous(),
            blocks=kernels,
            final=PackedLinear(net.final_layer.linear, n * length, pack),
        )
        return self._prepared[key]

    def _sample(self, prep: _Prepared, cognition: Tensor, noise: Tensor, cfg_scale: float) -> Tensor:
        net = self.net
        dtype = net.x_embedder.linear.weight.dtype
        device = noise.device
        b, length, channels = noise.shape
        hidden, heads = net.hidden_size, net.num_heads
        head_dim = hidden // heads
        tokens = length + 1
        guided = cfg_scale > 1.0
        n = 2 * b if guided else b
        depth = len(prep.blocks)
        norm = (hidden,)

        # per call, before the loop: condition tokens of every step and their block-0 qkv
        zl = net.z_embedder.linear
        z = F.linear(cognition.reshape(b, -1).to(dtype), zl.weight, zl.bias)  # (B, H)
        if guided:
            z = torch.cat([z, prep.z_uncond.expand(b, hidden)], dim=0)  # (2B, H) = [cond; uncond]
        cond_tokens = prep.t_emb[:, None, :] + z[None] + net.positional_embedding[0]  # (S, n, H)
        qkv0 = net.blocks[0].attn.qkv
        cond_qkv = F.linear(F.layer_norm(cond_tokens, norm, eps=LN_EPS), qkv0.weight, qkv0.bias)  # (S, n, 3H)
        wx_t = net.x_embedder.linear.weight.t()

        h = torch.empty(n, tokens, hidden, dtype=dtype, device=device)  # the 17-token sequence
        h_rows = h.view(n * tokens, hidden)
        qkv_first = torch.empty(n, tokens, 3 * hidden, dtype=dtype, device=device)
        emb = torch.empty(b * length, hidden, dtype=dtype, device=device)
        x = noise.float().clone()  # the DDIM state stays float32 whatever the network computes in

        def attend(qkv: Tensor, skip_condition_query: bool) -> Tensor:
            q, k, v = qkv.view(n, tokens, 3, heads, head_dim).permute(2, 0, 3, 1, 4).unbind(0)
            if skip_condition_query:
                q = q[:, :, 1:]
            out = F.scaled_dot_product_attention(q, k, v)  # (n, heads, rows, head_dim)
            return out.transpose(1, 2).reshape(-1, hidden)

        for step in range(len(self.plan.timesteps)):
            torch.addmm(prep.x_bias, x.view(b * length, channels).to(dtype), wx_t, out=emb)  # action tokens + pos
            emb3 = emb.view(b, length, hidden)
            h[:, 0] = cond_tokens[step]
            h[:b, 1:] = emb3
            if guided:
                h[b:, 1:] = emb3
            rows = h_rows
            for i, kern in enumerate(prep.blocks):
                last = i == depth - 1
                if i == 0:
                    qkv_actions = kern.qkv(F.layer_norm(emb, norm, eps=LN_EPS)).view(b, length, 3 * hidden)
                    qkv_first[:, 0] = cond_qkv[step]
                    qkv_first[:b, 1:] = qkv_actions
                    if guided:
                        qkv_first[b:, 1:] = qkv_actions
                    qkv = qkv_first
                else:
                    qkv = kern.qkv(F.layer_norm(rows, norm, eps=LN_EPS))
                attn_out = kern.proj(attend(qkv, skip_condition_query=last))
                if last:
                    rows = h[:, 1:].reshape(n * length, hidden) + attn_out
                else:
                    rows.add_(attn_out)
                normed = F.layer_norm(rows, norm, eps=LN_EPS)
                if kern.fc1.fuses_gelu and normed.shape[0] == kern.fc1.rows:
                    hidden_act = kern.fc1.linear_gelu_tanh(normed)  # bf16: GELU as the GEMM's post-op
                else:
                    hidden_act = gelu_tanh_inplace(kern.fc1(normed))
                rows.add_(kern.fc2(hidden_act))
            eps = prep.final(F.layer_norm(rows, norm, eps=LN_EPS)).view(n, length, channels).float()
            if guided:
                cond_eps, uncond_eps = eps[:b], eps[b:]
                eps = uncond_eps + cfg_scale * (cond_eps - uncond_eps)
            x = self.plan.coef_x[step] * x + self.plan.coef_eps[step] * eps
        return x
