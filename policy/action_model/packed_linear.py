"""y = x W^T + b with the weight pre-packed for MKL's sgemm (cblas_sgemm_pack / sgemm_compute).

Sampling one chunk runs every Linear of the DiT 10 times on the same small number of rows (2 x 17 = 34 for
batch 1 with CFG). Packing the weight once into MKL's internal GEMM layout removes the per-call repacking that a
plain `F.linear` pays; the arithmetic is the same sgemm, so results equal `F.linear`'s (bit-identical in our
measurements with torch 2.14 / MKL 2024.2; the tests allow float rounding). Used only for float32 on CPU when torch was built with MKL; otherwise it is plain `F.linear`.

bfloat16 on CPU (policy/inference_precision.py): the weight is reordered once into oneDNN's blocked layout for that
row count (`mkldnn._reorder_linear_weight`) and applied with `mkldnn._linear_pointwise`, which runs AMX-BF16 /
AVX512-BF16 kernels where the CPU has them; a CPU on which oneDNN has no bf16 path at all (AVX2 only) gets plain
`F.linear` in bf16 (emulated, slower than fp32: `auto` picks fp32 there). Measured on the 2-core development VM for a 1536 x 384 weight and 34
rows: 111 us packed against 141 us for `F.linear` in bf16 and 299 us for the packed fp32 sgemm.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def _packing_available(weight: Tensor, dtype: torch.dtype, backend: bool, ops: object, names: tuple[str, str]) -> bool:
    return weight.device.type == "cpu" and weight.dtype == dtype and backend and all(hasattr(ops, n) for n in names)


def onednn_bf16_supported() -> bool:
    """Whether oneDNN runs bf16 on this CPU at all. Its bf16 linear needs AVX512 (BW, VL, DQ) or AVX-NE-CONVERT; on
    an AVX2-only CPU (e.g. an AMD EPYC VM without AVX512) `_reorder_linear_weight` raises instead."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # pragma: no cover - a torch build without the query
        return False


def onednn_bf16_packing_available(weight: Tensor) -> bool:
    return _packing_available(weight, torch.bfloat16, torch.backends.mkldnn.is_available(), torch.ops.mkldnn,
                              ("_reorder_linear_weight", "_linear_pointwise")) and onednn_bf16_supported()


def mkl_packing_available(weight: Tensor) -> bool:
    return _packing_available(weight, torch.float32, torch.backends.mkl.is_available(), torch.ops.mkl,
                              ("_mkl_reorder_linear_weight", "_mkl_linear"))


class PackedLinear:
    """A frozen view of an nn.Linear, packed for inputs of exactly `rows` rows (other row counts still work)."""

    def __init__(self, linear: nn.Linear, rows: int, pack: bool = True) -> None:
        self.weight = linear.weight.detach()
        self.bias = linear.bias.detach() if linear.bias is not None else None
        self.rows = rows
        self.packed = None
        self.onednn = None
        if pack and mkl_packing_available(self.weight):
            self.packed = torch.ops.mkl._mkl_reorder_linear_weight(self.weight, rows)
        elif pack and onednn_bf16_packing_available(self.weight):
            self.onednn = torch.ops.mkldnn._reorder_linear_weight(self.weight, rows)

    def __call__(self, x: Tensor) -> Tensor:
        if self.packed is not None and x.dim() == 2 and x.shape[0] == self.rows and x.is_contiguous():
            return torch.ops.mkl._mkl_linear(x, self.packed, self.weight, self.bias, self.rows)
        if self.onednn is not None and x.dim() == 2 and x.shape[0] == self.rows and x.is_contiguous() \
                and x.dtype == torch.bfloat16:
            return torch.ops.mkldnn._linear_pointwise(x, self.onednn, self.bias, "none", [], "")
        return F.linear(x, self.weight, self.bias)

    @property
    def fuses_gelu(self) -> bool:
        return self.onednn is not None

    def linear_gelu_tanh(self, x: Tensor) -> Tensor:
        """GELU(tanh)(x W^T + b) in one oneDNN call (a post-op of the bf16 GEMM); only where `fuses_gelu`. Measured
        as above for the 1536 x 384 MLP weight: 133 us fused against 215 us for the GEMM and a separate GELU."""
        if self.onednn is None or x.dim() != 2 or x.shape[0] != self.rows or not x.is_contiguous():
            raise ValueError("linear_gelu_tanh needs the packed bf16 weight and an input of the packed row count")
        return torch.ops.mkldnn._linear_pointwise(x, self.onednn, self.bias, "gelu", [], "tanh")
