"""Batched MLPs: G independent networks evaluated with one batched matmul per layer.

Every critic-based method in cqdt trains several networks of the same shape side by side
(ensemble members × cost limits κ). Stacking their weights along a leading group axis
[G, in, out] and running `torch.baddbmm` costs one kernel per layer instead of G, which is
what makes m cost limits in one run far cheaper than m runs. BCQ-L/BEAR-L reuse these.

Layout conventions: inputs are [G, R, in] (R rows per group), outputs [G, R, out]. A
critic ensemble for m limits × n members has G = m·n, member-major inside each κ
(group g = κ_index·n + member).

One exception, measured on CPU (benchmarks/osrl_baselines.py --speed): from about 1k rows
per group, G separate `addmm` chains ran 5–25% faster than one `baddbmm` per layer at every
G in 2–24 measured (with and without autograd; `baddbmm` copies its broadcast bias into one
fresh G-times-larger output). There `BatchedMLP` evaluates each group on its own
(`LOOP_ROWS`): the same arithmetic up to summation order, and no group depends on another.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import torch
from torch import nn


class BatchedLinear(nn.Module):
    """G independent affine maps: y[g] = x[g] @ W[g] + b[g]."""

    def __init__(self, groups: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.groups, self.in_features, self.out_features = groups, in_features, out_features
        self.weight = nn.Parameter(torch.empty(groups, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(groups, 1, out_features))

    def reset_parameters(self, generator: torch.Generator | None = None, replicas: int = 1) -> None:
        """nn.Linear's default init, U(±1/√in). With `replicas` r, G/r distinct draws are made
        and tiled r times along G, so replica k (e.g. one cost limit) starts exactly like a
        run with r = 1 and the same generator state."""
        if self.groups % replicas:
            raise ValueError(f"groups {self.groups} not divisible by replicas {replicas}")
        distinct = self.groups // replicas
        bound = 1.0 / math.sqrt(self.in_features)
        w = torch.rand(distinct, self.in_features, self.out_features, generator=generator)
        b = torch.rand(distinct, 1, self.out_features, generator=generator)
        with torch.no_grad():
            self.weight.copy_(((w * 2 - 1) * bound).repeat(replicas, 1, 1))
            self.bias.copy_(((b * 2 - 1) * bound).repeat(replicas, 1, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)

    def extra_repr(self) -> str:
        return f"groups={self.groups}, in={self.in_features}, out={self.out_features}"


#: rows per group from which a CPU float32 forward runs group by group (module docstring).
LOOP_ROWS = 1024


class BatchedMLP(nn.Module):
    """G independent MLPs with identical shapes (ReLU hidden layers, or tanh: BCQ's actor).

    The last layer always runs in float32 (autocast disabled): under bf16 autocast the
    hidden layers get the speed, while Q-values keep float32 resolution, which TD targets
    of size ~100 need (bf16 resolves only ~0.4 % of the value).
    """

    def __init__(
        self,
        groups: int,
        in_features: int,
        hidden: Sequence[int],
        out_features: int,
        activation: str = "relu",
    ) -> None:
        super().__init__()
        if activation not in ("relu", "tanh"):
            raise ValueError(f"activation must be 'relu' or 'tanh', got {activation!r}")
        sizes = [in_features, *hidden, out_features]
        self.groups, self.activation = groups, activation
        self.layers = nn.ModuleList(
            BatchedLinear(groups, a, b) for a, b in itertools.pairwise(sizes)
        )

    def reset_parameters(self, generator: torch.Generator | None = None, replicas: int = 1) -> None:
        for layer in self.layers:
            assert isinstance(layer, BatchedLinear)
            layer.reset_parameters(generator, replicas)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self._per_group(x):
            return self._forward_per_group(x)
        *hidden, last = self.layers
        for layer in hidden:
            # relu in place: baddbmm's backward needs only its inputs (tanh's needs its output)
            x = torch.relu_(layer(x)) if self.activation == "relu" else torch.tanh(layer(x))
        with torch.autocast(device_type=x.device.type, enabled=False):
            out: torch.Tensor = last(x.float())
        return out

    @staticmethod
    def _per_group(x: torch.Tensor) -> bool:
        return (
            x.shape[1] >= LOOP_ROWS
            and x.device.type == "cpu"
            and x.dtype == torch.float32
            and not torch.is_autocast_enabled("cpu")
        )

    def _forward_per_group(self, x: torch.Tensor) -> torch.Tensor:
        """The same network, one `addmm` chain per group (see the module docstring)."""
        act = torch.relu_ if self.activation == "relu" else torch.tanh
        # unbind: one backward node per tensor, not one full-size zero gradient per group
        linears = [layer for layer in self.layers if isinstance(layer, BatchedLinear)]
        weights = [layer.weight.unbind(0) for layer in linears]
        biases = [layer.bias.unbind(0) for layer in linears]
        last = len(linears) - 1
        outs = []
        for g, y in enumerate(x.unbind(0)):
            for i in range(last + 1):
                y = torch.addmm(biases[i][g], y, weights[i][g])
                if i < last:
                    y = act(y)
            outs.append(y)
        return torch.stack(outs)


class EnsembleCritic(nn.Module):
    """Q-ensembles for m cost limits: n members each, returned as [m, n, R]. `value` reduces
    the members by `reduce`: "min" (TD3-style, optimistic for a cost) or "max" (pessimistic).
    `head="softplus"` maps each member's output through softplus, so Q ≥ 0 at every (s, a):
    the true value of a non-negative cost is, and an actor cannot exploit a negative one."""

    def __init__(
        self,
        m: int,
        n: int,
        obs_dim: int,
        act_dim: int,
        hidden: Sequence[int],
        reduce: str = "min",
        head: str = "linear",
    ) -> None:
        super().__init__()
        if reduce not in ("min", "max"):
            raise ValueError(f"reduce must be 'min' or 'max', got {reduce!r}")
        if head not in ("linear", "softplus"):
            raise ValueError(f"head must be 'linear' or 'softplus', got {head!r}")
        self.m, self.n, self.reduce, self.head = m, n, reduce, head
        self.net = BatchedMLP(m * n, obs_dim + act_dim, hidden, 1)

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        self.net.reset_parameters(generator, replicas=self.m)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """obs [R, S] (shared by all κ) or [m, R, S]; act [m, R, A] -> Q [m, n, R]."""
        m, rows = act.shape[0], act.shape[1]
        if obs.dim() == 2:
            obs = obs.unsqueeze(0).expand(m, rows, obs.shape[-1])
        x = torch.cat([obs, act.to(obs.dtype)], dim=-1)
        x = x.unsqueeze(1).expand(m, self.n, rows, x.shape[-1]).reshape(m * self.n, rows, -1)
        q: torch.Tensor = self.net(x)
        if self.head == "softplus":
            q = nn.functional.softplus(q)
        return q.view(m, self.n, rows)

    def value(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """The ensemble's value, members reduced element-wise by `reduce`: [m, R]."""
        q = self.forward(obs, act)
        return q.amin(dim=1) if self.reduce == "min" else q.amax(dim=1)


class SquashedGaussianActor(nn.Module):
    """m tanh-Gaussian policies (one per κ): obs -> (μ, log σ) with log σ clamped to [-20, 2]."""

    def __init__(
        self, m: int, obs_dim: int, act_dim: int, hidden: Sequence[int], max_action: float
    ) -> None:
        super().__init__()
        self.m, self.act_dim, self.max_action = m, act_dim, max_action
        self.net = BatchedMLP(m, obs_dim, hidden, 2 * act_dim)

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        self.net.reset_parameters(generator, replicas=self.m)

    def dist_params(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs [R, S] or [m, R, S] -> μ, σ each [m, R, A] (pre-tanh)."""
        if obs.dim() == 2:
            obs = obs.unsqueeze(0).expand(self.m, *obs.shape)
        out = self.net(obs)
        mu, log_std = out.split(self.act_dim, dim=-1)
        return mu, log_std.clamp(-20.0, 2.0).exp()

    def sample(self, obs: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """Reparameterised actions tanh(μ + σ·ε)·max_action, [m, R, A].

        `noise` ε is [R, A] and shared by every κ: each κ still sees i.i.d. N(0, I) noise,
        and a run with m limits reproduces m separate runs with the same seed exactly.
        """
        mu, std = self.dist_params(obs)
        return torch.tanh(mu + std * noise) * self.max_action

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        """tanh(μ)·max_action, [m, R, A] (evaluation action)."""
        mu, _ = self.dist_params(obs)
        return torch.tanh(mu) * self.max_action


@torch.no_grad()
def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Polyak averaging θ' ← (1-τ)θ' + τθ in one fused call over all tensors."""
    tgt: list[torch.Tensor] = list(target.parameters())
    src: list[torch.Tensor] = list(source.parameters())
    torch._foreach_lerp_(tgt, src, tau)
