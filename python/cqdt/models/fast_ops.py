"""Dropout and causal attention that are cheap on CPU, with the same law as PyTorch's.

Why: on CPU, `F.dropout` draws one Bernoulli per element through MT19937 (about 9 ns an
element), attention dropout forces `scaled_dot_product_attention` onto its math path, and
SDPA's fused bf16 backward is slow at CDT's shapes (191 ms vs 17 ms here for batch 256);
together they were over half of a CDT training step (profiled). Here the keep mask comes
from the Rust core (`_relabel.dropout_mask_into`: one byte per element, four elements per
SplitMix64 word, drop probability `round(p * 2^16) / 2^16`, within 2^-17 of p; kept values
are scaled by 1 / (1 - p) in float32 as in PyTorch), seeded by one draw from torch's CPU
generator, so `torch.manual_seed` and saved RNG states keep runs reproducible and resumable.
Other devices use PyTorch's ops.
"""

from __future__ import annotations

import math
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from cqdt import _relabel


def keep_mask(shape: torch.Size, p: float) -> Tensor:
    """A uint8 CPU tensor of 0 (drop) and 1 (keep), each entry kept with probability ~(1 - p).

    Callers fold the 1 / (1 - p) scale into the multiply (`addcmul`'s `value`), so the
    scale is applied in float32 exactly, whatever the activations' dtype.
    """
    mask = torch.empty(shape, dtype=torch.uint8)
    seed = int(torch.empty((), dtype=torch.int64).random_(-(1 << 63), None)) & ((1 << 64) - 1)
    _relabel.dropout_mask_into(mask.view(-1).numpy(), p, seed)
    return mask


def _zero(dtype: torch.dtype) -> Tensor:
    # One element, not 0-d: it takes part in type promotion, so the result has `dtype`.
    return torch.zeros(1, dtype=dtype)


def dropout(x: Tensor, p: float, training: bool) -> Tensor:
    """`F.dropout(x, p, training)`; on CPU with the Rust keep mask."""
    if not training or p == 0.0:
        return x
    if x.device.type != "cpu" or p >= 1.0:
        return F.dropout(x, p, True)
    return torch.addcmul(_zero(x.dtype), x, keep_mask(x.shape, p), value=1.0 / (1.0 - p))


def residual_dropout(x: Tensor, h: Tensor, p: float, training: bool) -> Tensor:
    """`x + dropout(h)`; on CPU one `addcmul` with the keep mask instead of two passes."""
    if not training or p == 0.0:
        return x + h
    if h.device.type != "cpu" or p >= 1.0:
        return x + F.dropout(h, p, True)
    return torch.addcmul(x, h, keep_mask(h.shape, p), value=1.0 / (1.0 - p))


class _SoftmaxDropout(torch.autograd.Function):
    """softmax in float32, then dropout, returned in the scores' dtype; CPU only.

    Written out so the float32 probabilities are saved once and the cast back to bf16 is
    fused into the mask multiply (forward) and the softmax backward (backward): two passes
    over the [B·H, M, N] weights fewer each way than the composed ops.
    """

    @staticmethod
    def forward(ctx: Any, scores: Tensor, p: float) -> Tensor:
        probs = torch.softmax(scores, dim=-1, dtype=torch.float32)
        ctx.p, ctx.scores_dtype = p, scores.dtype
        if p == 0.0:
            ctx.save_for_backward(probs)
            return probs.to(scores.dtype)
        mask = keep_mask(probs.shape, p)
        weights = torch.empty_like(scores)
        torch.addcmul(_zero(torch.float32), probs, mask, value=1.0 / (1.0 - p), out=weights)
        ctx.save_for_backward(probs, mask)
        return weights

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor, None]:
        probs, *mask = ctx.saved_tensors
        if mask:
            grad_probs = torch.addcmul(
                _zero(torch.float32), grad, mask[0], value=1.0 / (1.0 - ctx.p)
            )
        else:
            grad_probs = grad.float()
        return torch._softmax_backward_data(grad_probs, probs, -1, ctx.scores_dtype), None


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
    weights = _SoftmaxDropout.apply(scores, p if training else 0.0)
    return torch.matmul(weights.to(v.dtype), v.reshape(-1, n, d)).view(*lead, m, d)
