"""The Constrained Decision Transformer network (Liu et al. 2023) as OSRL implements it.

Per step the model reads four tokens (R_t, C_t, s_t, a_t), each a linear embedding plus a
learned timestep embedding; a pre-LN causal GPT encodes the interleaved sequence. The action
is read at the state token (it has seen R_t, C_t, s_t and the past), the per-step cost class
at the action token. The action head is a diagonal Gaussian without tanh or log-std clamp,
like OSRL's `DiagGaussianActor`; at evaluation the mean is used.

Input transforms live here, not in the data path, so training and rollouts cannot disagree:
RTG is fed as `R * reward_scale`; CTG as `cost_offset - C * cost_scale` when
`cost_transform` is on (OSRL's `50 - x`), else `C * cost_scale`. `condition_on_cost=False`
feeds a constant instead of the CTG: the cost-blind DT of QDT (Yamagata et al. 2023), which
keeps the token layout (and the auxiliary cost head) but carries no cost information.

Deviations from OSRL, all deliberate: attention is causal (`fast_ops.causal_attention`:
SDPA's fused kernel, or explicit weights with a cheap dropout mask when training on CPU) with
no key-padding mask (pads are on the right, so no valid query can see
one: valid outputs are identical); the state-prediction head (weight 0 in OSRL's loss) and
the unused `cost_prefix` / `*_cost_feat` options are left out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from cqdt.models.fast_ops import Dropout, LayerNorm, causal_attention, residual_dropout


class CausalSelfAttention(nn.Module):
    """Multi-head causal self-attention on a fused QKV projection."""

    def __init__(self, dim: int, num_heads: int, dropout: float) -> None:
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"embedding_dim {dim} is not divisible by num_heads {num_heads}")
        self.num_heads = num_heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.out = nn.Linear(dim, dim)
        self.dropout = dropout

    def forward(self, x: Tensor, rows: TokenRows | None = None) -> Tensor:
        """Attend from every token, or only from the token `rows`: then only those rows
        are projected to queries and returned ([B,M,D])."""
        b, n, d = x.shape
        heads = self.num_heads
        queries = None
        if rows is None:
            q, k, v = _heads_first(self.qkv(x), 3, heads)
        else:
            w, bias = self.qkv.weight, self.qkv.bias
            (q,) = _heads_first(F.linear(rows.take(x), w[:d], bias[:d]), 1, heads)
            k, v = _heads_first(F.linear(x, w[d:], bias[d:]), 2, heads)
            queries = rows.positions(n, x.device)
        y = causal_attention(q, k, v, self.dropout, self.training, queries)
        out: Tensor = self.out(y.transpose(1, 2).reshape(b, q.shape[2], d))
        return out


def _heads_first(proj: Tensor, parts: int, heads: int) -> tuple[Tensor, ...]:
    """[B,N,parts·D] projections as `parts` tensors [B,H,N,D/H], each contiguous.

    One copy into [parts,B,H,N,D/H] serves every part, so attention's batched matmuls read
    them without a copy of their own, and the backward pass gathers the parts' gradients
    with one stack instead of a stack plus a copy per part.
    """
    b, n, width = proj.shape
    hd = width // parts // heads
    grouped = proj.view(b, n, parts, heads, hd).permute(2, 0, 3, 1, 4).contiguous()
    return tuple(grouped.unbind(0))


@dataclass(frozen=True)
class TokenRows:
    """Tokens `first .. first + per - 1` of each 4-token step from step `from_step` on: the
    rows the last block computes. A strided slice, cheaper to copy and to scatter back
    than an index."""

    from_step: int
    first: int
    per: int

    def take(self, x: Tensor) -> Tensor:
        """The rows of x [B, 4K, D], as [B, M, D]."""
        b, n, d = x.shape
        steps = x.view(b, n // 4, 4, d)[:, self.from_step :]
        return steps[:, :, self.first : self.first + self.per].reshape(b, -1, d)

    def positions(self, n: int, device: torch.device) -> Tensor:
        """Token positions (int64 [M]) of the rows in a sequence of n tokens."""
        steps = torch.arange(self.from_step, n // 4, device=device)
        within = torch.arange(self.first, self.first + self.per, device=device)
        return (steps.view(-1, 1) * 4 + within).view(-1)


class Block(nn.Module):
    """Pre-LN transformer block: x + Drop(Attn(LN x)); x + Drop(MLP(LN x))."""

    def __init__(self, dim: int, num_heads: int, attn_dropout: float, resid_dropout: float):
        super().__init__()
        self.ln1 = LayerNorm(dim)
        self.attn = CausalSelfAttention(dim, num_heads, attn_dropout)
        self.resid_dropout = resid_dropout
        self.ln2 = LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, 4 * dim), nn.GELU(), nn.Linear(4 * dim, dim))

    def forward(self, x: Tensor, rows: TokenRows | None = None) -> Tensor:
        """All tokens, or only the token `rows` (the last block needs no others)."""
        h = self.attn(self.ln1(x), rows)
        x = residual_dropout(
            x if rows is None else rows.take(x), h, self.resid_dropout, self.training
        )
        return residual_dropout(x, self.mlp(self.ln2(x)), self.resid_dropout, self.training)


class CDT(nn.Module):
    """CDT policy network; `forward` returns (action mean, action log-std, cost logits).

    Shapes: states [B,K,S], actions [B,K,A], returns_to_go / costs_to_go [B,K] in raw
    (unscaled) units, timesteps [B,K] int64 absolute step indices. Outputs are [B,K,A],
    [B,K,A] and [B,K,2]. Inference may pass any K' <= seq_len.
    """

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        *,
        seq_len: int = 10,
        episode_len: int = 300,
        embedding_dim: int = 128,
        num_layers: int = 3,
        num_heads: int = 8,
        attention_dropout: float = 0.1,
        residual_dropout: float = 0.1,
        embedding_dropout: float = 0.1,
        action_head_layers: int = 1,
        max_action: float = 1.0,
        reward_scale: float = 0.1,
        cost_scale: float = 1.0,
        cost_transform: bool = True,
        cost_offset: float = 50.0,
        condition_on_cost: bool = True,
    ) -> None:
        super().__init__()
        self.state_dim, self.action_dim = state_dim, action_dim
        self.seq_len, self.episode_len = seq_len, episode_len
        self.max_action = max_action
        self.reward_scale, self.cost_scale = reward_scale, cost_scale
        self.cost_transform, self.cost_offset = cost_transform, cost_offset
        self.condition_on_cost = condition_on_cost
        e = embedding_dim
        # Pads carry time indices up to L-1+K-1, hence the K extra rows (as in OSRL).
        self.timestep_emb = nn.Embedding(episode_len + seq_len, e)
        self.state_emb = nn.Linear(state_dim, e)
        self.action_emb = nn.Linear(action_dim, e)
        self.return_emb = nn.Linear(1, e)
        self.cost_emb = nn.Linear(1, e)
        self.emb_norm = nn.LayerNorm(e)  # feeds the float32 residual stream
        self.emb_drop = Dropout(embedding_dropout)
        self.blocks = nn.ModuleList(
            Block(e, num_heads, attention_dropout, residual_dropout) for _ in range(num_layers)
        )
        self.out_norm = LayerNorm(e)
        trunk: list[nn.Module] = []
        for _ in range(action_head_layers - 1):
            trunk += [nn.Linear(e, e), nn.GELU()]
        self.action_trunk = nn.Sequential(*trunk)
        self.mu = nn.Linear(e, action_dim)
        self.log_std = nn.Linear(e, action_dim)
        self.cost_head = nn.Linear(e, 2)
        self.apply(self._init_weights)

    @staticmethod
    def _init_weights(module: nn.Module) -> None:
        # OSRL: N(0, 0.02) for Linear/Embedding, zero bias; its fused MHA in_proj keeps
        # PyTorch's xavier-uniform default, which the QKV projection reproduces.
        if isinstance(module, nn.Linear | nn.Embedding):
            nn.init.normal_(module.weight, 0.0, 0.02)
            if isinstance(module, nn.Linear) and module.bias is not None:
                nn.init.zeros_(module.bias)
        elif isinstance(module, nn.LayerNorm):
            nn.init.ones_(module.weight)
            nn.init.zeros_(module.bias)
        if isinstance(module, CausalSelfAttention):
            nn.init.xavier_uniform_(module.qkv.weight)

    def scale_inputs(self, returns_to_go: Tensor, costs_to_go: Tensor) -> tuple[Tensor, Tensor]:
        """OSRL's input transforms: R * reward_scale, (offset -) C * cost_scale; without
        `condition_on_cost` the cost token reads 0 (a DT that never sees the CTG)."""
        r = returns_to_go * self.reward_scale
        if not self.condition_on_cost:
            return r, torch.zeros_like(costs_to_go)
        c = costs_to_go * self.cost_scale
        if self.cost_transform:
            c = self.cost_offset - c
        return r, c

    def forward(
        self,
        states: Tensor,
        actions: Tensor,
        returns_to_go: Tensor,
        costs_to_go: Tensor,
        timesteps: Tensor,
    ) -> tuple[Tensor, Tensor, Tensor]:
        h_state, h_action = self._encode(
            states, actions, returns_to_go, costs_to_go, timesteps, last_only=False
        )
        assert h_action is not None  # only `last_only` drops it
        h = self.action_trunk(h_state)
        return self.mu(h), self.log_std(h), self.cost_head(h_action)

    def _encode(
        self,
        states: Tensor,
        actions: Tensor,
        returns_to_go: Tensor,
        costs_to_go: Tensor,
        timesteps: Tensor,
        *,
        last_only: bool,
    ) -> tuple[Tensor, Tensor | None]:
        """Final hidden states at the state and action tokens ([B,K,E] each), or with
        `last_only` at the last state token alone ([B,1,E], None).

        The last block runs only for the tokens whose outputs are read: the return and
        cost tokens only serve as keys and values there, so skipping their queries and MLP
        rows changes nothing but the work (a sixth of the matmuls in training).
        """
        b, k = states.shape[:2]
        if k > self.seq_len:
            raise ValueError(f"context of {k} steps exceeds seq_len {self.seq_len}")
        r, c = self.scale_inputs(returns_to_go, costs_to_go)
        t_emb = self.timestep_emb(timesteps.clamp(0, self.episode_len + self.seq_len - 1))
        tokens = torch.stack(
            (
                self.return_emb(r.unsqueeze(-1)) + t_emb,
                self.cost_emb(c.unsqueeze(-1)) + t_emb,
                self.state_emb(states) + t_emb,
                self.action_emb(actions) + t_emb,
            ),
            dim=2,
        ).reshape(b, 4 * k, -1)
        x = self.emb_drop(self.emb_norm(tokens))
        for block in self.blocks[:-1]:
            x = block(x)
        # The state token of the last step, or the state and action tokens of every step.
        rows = TokenRows(k - 1, 2, 1) if last_only else TokenRows(0, 2, 2)
        x = self.out_norm(self.blocks[-1](x, rows))
        if last_only:
            return x, None
        x = x.view(b, k, 2, -1)
        return x[:, :, 0], x[:, :, 1]

    @torch.no_grad()
    def act(
        self,
        states: Tensor,
        actions: Tensor,
        returns_to_go: Tensor,
        costs_to_go: Tensor,
        timesteps: Tensor,
    ) -> Tensor:
        """Deterministic action for the last context step: the Gaussian mean, clamped."""
        h, _ = self._encode(states, actions, returns_to_go, costs_to_go, timesteps, last_only=True)
        mu: Tensor = self.mu(self.action_trunk(h[:, -1]))
        return mu.clamp(-self.max_action, self.max_action)


def gaussian_terms(mu: Tensor, log_std: Tensor, actions: Tensor) -> tuple[Tensor, Tensor]:
    """Per-dimension log-likelihood and entropy of a diagonal Normal, [B,K,A] each."""
    ll = -0.5 * ((actions - mu) * torch.exp(-log_std)) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
    ent = 0.5 + 0.5 * math.log(2 * math.pi) + log_std
    return ll, ent
