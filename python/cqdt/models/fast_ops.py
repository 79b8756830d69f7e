"""Dropout and causal attention that are cheap on CPU, with the same law as PyTorch's.

Why: on CPU, `F.dropout` draws one Bernoulli per element through MT19937 (about 9 ns an
element) and stores the mask; under autocast every residual add and the attention weights
also pay float32/bf16 casts; attention dropout forces `scaled_dot_product_attention` onto
its math path, and SDPA's fused bf16 backward is slow at CDT's shapes (191 ms vs 17 ms here
for batch 256). Together that was over half of a CDT training step (profiled).

Here dropout is one Rust pass (`_kernels.dropout_apply`) that draws the mask, scales by
1 / (1 - p) in float32, casts and optionally adds the residual; backward regenerates the
same mask from the same seed, so no mask is stored. The drop probability is
`round(p * 2^16) / 2^16`, within 2^-17 of p. Each call draws its seed from torch's CPU
generator, so `torch.manual_seed` and saved RNG states keep runs reproducible and
resumable. The attention weights' softmax and dropout are one Rust pass each way
(`_kernels.softmax_dropout`, float32 accumulation, the same mask as `dropout_apply`),
and under bf16 autocast so is a LayerNorm that feeds a matmul (it writes the bf16 input).
The kernels run on torch's own OpenMP threads once `cqdt.tuning.apply` (called by the
training entry points) has chosen them: between torch ops a separate pool shared the cores
with torch's spinning workers and ran about 2x slower. Nothing here changes process state.
Other devices, and dtypes other than float32/bf16, use PyTorch's ops.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from cqdt import _kernels

_FUSED = (torch.float32, torch.bfloat16)


def _seed() -> int:
    return int(torch.empty((), dtype=torch.int64).random_(-(1 << 63), None)) & ((1 << 64) - 1)


def _flat(t: Tensor) -> np.ndarray:
    """A flat NumPy view of a contiguous CPU tensor (bf16 as its int16 bit patterns)."""
    t = t.detach().reshape(-1)
    return (t.view(torch.int16) if t.dtype == torch.bfloat16 else t).numpy()


def _fusable(*ts: Tensor) -> bool:
    # Under torch.compile the Rust calls would break the graph; inductor fuses dropout itself.
    if torch.compiler.is_compiling():
        return False
    return all(t.device.type == "cpu" and t.dtype in _FUSED for t in ts)


def _apply(
    src: Tensor,
    dtype: torch.dtype,
    p: float,
    seed: int,
    out: Tensor | None = None,
    residual: Tensor | None = None,
) -> Tensor:
    """Dropout of `src` (plus float32 `residual`) into `out`: a fresh `dtype` tensor unless
    given (it may be `src`)."""
    if out is None:
        out = torch.empty(src.shape, dtype=dtype)
    res = None if residual is None else _flat(residual.contiguous())
    _kernels.dropout_apply(_flat(src.contiguous()), _flat(out), p, seed, residual=res)
    return out


class _Dropout(torch.autograd.Function):
    """y = x * keep / (1 - p); the gradient gets the same mask."""

    @staticmethod
    def forward(ctx: Any, x: Tensor, p: float) -> Tensor:
        ctx.p, ctx.seed, ctx.dtype = p, _seed(), x.dtype
        return _apply(x, x.dtype, p, ctx.seed)

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor, None]:
        return _apply(grad, ctx.dtype, ctx.p, ctx.seed), None


class _ResidualDropout(torch.autograd.Function):
    """y = x + h * keep / (1 - p) in float32 (x float32; h float32 or bf16)."""

    @staticmethod
    def forward(ctx: Any, x: Tensor, h: Tensor, p: float) -> Tensor:
        ctx.p, ctx.seed, ctx.dtype = p, _seed(), h.dtype
        return _apply(h, torch.float32, p, ctx.seed, residual=x)

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor, Tensor, None]:
        return grad, _apply(grad, ctx.dtype, ctx.p, ctx.seed), None


class _SoftmaxDropout(torch.autograd.Function):
    """softmax in float32 and dropout, one Rust pass each way; CPU float32/bf16 only.

    Saves the float32 probabilities, which the backward pass needs. The weights overwrite
    the scores, which nothing needs afterwards, so no fresh [B·H, M, N] buffer is faulted
    in per layer.
    """

    @staticmethod
    def forward(ctx: Any, scores: Tensor, p: float) -> Tensor:
        ctx.p, ctx.seed, ctx.dtype = p, _seed(), scores.dtype
        in_place = scores.is_contiguous() and not scores.is_leaf
        weights = scores if in_place else scores.clone(memory_format=torch.contiguous_format)
        probs = torch.empty(scores.shape, dtype=torch.float32)
        _kernels.softmax_dropout(_flat(weights), _flat(probs), scores.shape[-1], p, ctx.seed)
        ctx.save_for_backward(probs)
        if in_place:
            ctx.mark_dirty(scores)
        return weights

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor, None]:
        (probs,) = ctx.saved_tensors
        out = torch.empty(grad.shape, dtype=ctx.dtype)
        _kernels.softmax_dropout_backward(
            _flat(grad.contiguous()), _flat(probs), _flat(out), probs.shape[-1], ctx.p, ctx.seed
        )
        return out, None


class _LayerNorm(torch.autograd.Function):
    """LayerNorm of float32 rows, output in `out_dtype`; saves x, mean and 1 / std."""

    @staticmethod
    def forward(
        ctx: Any, x: Tensor, weight: Tensor, bias: Tensor, eps: float, out_dtype: torch.dtype
    ) -> Tensor:
        x = x.contiguous()
        out = torch.empty(x.shape, dtype=out_dtype)
        mean, rstd = torch.empty(x.shape[:-1]), torch.empty(x.shape[:-1])
        _kernels.layer_norm(
            _flat(x),
            x.shape[-1],
            _flat(weight),
            _flat(bias),
            eps,
            _flat(out),
            _flat(mean),
            _flat(rstd),
        )
        ctx.save_for_backward(x, weight, mean, rstd)
        return out

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor, Tensor, Tensor, None, None]:
        x, weight, mean, rstd = ctx.saved_tensors
        dx, dw, db = torch.empty_like(x), torch.empty_like(weight), torch.empty_like(weight)
        _kernels.layer_norm_backward(
            _flat(grad.contiguous()),
            _flat(x),
            x.shape[-1],
            _flat(weight),
            _flat(mean),
            _flat(rstd),
            _flat(dx),
            _flat(dw),
            _flat(db),
        )
        return dx, dw, db, None, None


class LayerNorm(nn.LayerNorm):
    """`nn.LayerNorm` over the last dim, for a norm whose output feeds a matmul.

    Under bf16 autocast on CPU it is one Rust pass each way that writes bf16: the matmul
    would cast the float32 output to bf16 anyway, and writing bf16 saves that pass (and
    the cast of its gradient back). Without autocast there is no cast to save, and the
    float32 path stays torch's own kernel (the reference the fast path is compared with).
    """

    def forward(self, x: Tensor) -> Tensor:
        if not torch.is_autocast_enabled("cpu") or x.dtype != torch.float32 or not _fusable(x):
            return super().forward(x)
        out_dtype = torch.get_autocast_dtype("cpu")
        if out_dtype not in _FUSED:
            return super().forward(x)
        out: Tensor = _LayerNorm.apply(x, self.weight, self.bias, self.eps, out_dtype)
        return out


def dropout(x: Tensor, p: float, training: bool) -> Tensor:
    """`F.dropout(x, p, training)`; fused on CPU."""
    if not training or p == 0.0:
        return x
    if not _fusable(x) or p >= 1.0:
        return F.dropout(x, p, True)
    out: Tensor = _Dropout.apply(x, p)
    return out


def residual_dropout(x: Tensor, h: Tensor, p: float, training: bool) -> Tensor:
    """`x + dropout(h)`; on CPU one fused pass when x is float32 and shapes agree."""
    if not training or p == 0.0:
        return x + h
    if not _fusable(x, h) or x.dtype != torch.float32 or x.shape != h.shape or p >= 1.0:
        return x + F.dropout(h, p, True)
    out: Tensor = _ResidualDropout.apply(x, h, p)
    return out


def softmax_dropout(scores: Tensor, p: float, training: bool) -> Tensor:
    """softmax(scores) (float32 accumulation) with dropout `p`, in the scores' dtype."""
    if not training or p == 0.0:
        return torch.softmax(scores, dim=-1, dtype=torch.float32).to(scores.dtype)
    if not _fusable(scores) or p >= 1.0:
        probs = torch.softmax(scores, dim=-1, dtype=torch.float32)
        return F.dropout(probs, p, True).to(scores.dtype)
    out: Tensor = _SoftmaxDropout.apply(scores, p)
    return out


class Dropout(nn.Module):
    """`nn.Dropout` backed by `dropout` above."""

    def __init__(self, p: float) -> None:
        super().__init__()
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"dropout probability must be in [0, 1], got {p}")
        self.p = p

    def forward(self, x: Tensor) -> Tensor:
        return dropout(x, self.p, self.training)

    def extra_repr(self) -> str:
        return f"p={self.p}"


def causal_attention(
    q: Tensor, k: Tensor, v: Tensor, p: float, training: bool, queries: Tensor | None = None
) -> Tensor:
    """softmax(q kᵀ / √d + causal) · v with dropout `p` on the weights.

    q is [B,H,M,D] and k, v are [B,H,N,D]. Query row i sits at token position `queries[i]`
    (int64 [M]; default: M = N and row i at position i) and sees the keys at positions up
    to its own. On CPU the weights are built explicitly: the causal bias is folded into one
    `baddbmm`, the softmax accumulates in float32 (as autocast does) and dropout uses the
    mask above. Elsewhere this is SDPA's fused kernel.
    """
    *lead, m, d = q.shape
    n = k.shape[-2]
    if q.device.type != "cpu":
        drop = p if training else 0.0
        if queries is None:
            return F.scaled_dot_product_attention(q, k, v, dropout_p=drop, is_causal=True)
        allowed = torch.arange(n, device=q.device)[None, :] <= queries[:, None]
        return F.scaled_dot_product_attention(q, k, v, attn_mask=allowed, dropout_p=drop)
    if queries is None:
        bias = torch.full((n, n), float("-inf"), dtype=q.dtype).triu_(1)
    else:
        future = torch.arange(n, device=q.device)[None, :] > queries[:, None]
        bias = torch.zeros((m, n), dtype=q.dtype).masked_fill_(future, float("-inf"))
    scores = torch.baddbmm(
        bias, q.reshape(-1, m, d), k.reshape(-1, n, d).transpose(1, 2), alpha=1.0 / math.sqrt(d)
    )
    weights = softmax_dropout(scores, p, training)
    return torch.matmul(weights.to(v.dtype), v.reshape(-1, n, d)).view(*lead, m, d)
