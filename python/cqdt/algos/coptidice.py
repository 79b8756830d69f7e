"""COptiDICE (OSRL's `coptidice.py`): stationary-distribution correction with a cost
upper bound, then weighted behaviour cloning.

Per κ: state-value ensembles ν and χ (min-reduced), the multiplier λ = softplus(λ̃) and
the temperature τ = softplus(τ̃) (both raw values start at 1), and a squashed-Gaussian
policy. With e = r − λc + γ(1−d)ν(s') − ν(s) and w = relu((f')⁻¹(e/α)) under the soft-χ²
divergence (α = 0.5):
- ν loss (1−γ)·E[ν(s₀)] + E[w·e − α·f(w)];
- the cost bound: ℓ = (1−γ)χ(s₀) + w·(c + γ(1−d)χ(s') − χ(s)), weights = B·softmax(ℓ/τ),
  χ loss E[weights·ℓ], τ loss τ·(ε − KL(weights)), ĉ = E[weights·w·c];
- λ loss λ·(θ − ĉ), θ = κ(1−γ^T)/((1−γ)T);
- policy: −E[w·log N(a + ε_a | μ(s + ε_s), σ(s + ε_s))], the pre-tanh Normal's log-density
  of the (noised) data action, noise 0.1 × the data's std (as OSRL).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F

from cqdt.algos.base import (
    NUM_Q,
    Baseline,
    Transitions,
    TransitionTable,
    adam,
    lr_of,
    normal_log_prob,
)
from cqdt.critics.nets import BatchedMLP, SquashedGaussianActor
from cqdt.presets import TrainConfig

OSRL_LR = 1e-4  # actor, ν/χ and the scalars alike
ALPHA = 0.5  # weight of the f-divergence
COST_UB_EPSILON = 0.01
NOISE = 0.1  # state/action noise of the policy step, as a share of the data's std


def soft_chi(x: torch.Tensor) -> torch.Tensor:
    """f(x) = x(log x − 1) + 1 for x < 1, ½(x − 1)² otherwise."""
    return torch.where(x < 1, x * (torch.log(x + 1e-10) - 1) + 1, 0.5 * (x - 1) ** 2)


def soft_chi_prime_inv(y: torch.Tensor) -> torch.Tensor:
    """(f')⁻¹(y) = eʸ for y < 0, y + 1 otherwise."""
    return torch.where(y < 0, torch.exp(y.clamp(max=0.0)), y + 1)


class StateValues(torch.nn.Module):
    """m ensembles of n state-value MLPs, min over members: obs [R, S] -> [m, R]."""

    def __init__(self, m: int, n: int, obs_dim: int, hidden: Sequence[int]) -> None:
        super().__init__()
        self.m, self.n = m, n
        self.net = BatchedMLP(m * n, obs_dim, hidden, 1)
        self.net.reset_parameters(replicas=m)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs.unsqueeze(0).expand(self.m * self.n, *obs.shape)
        out: torch.Tensor = self.net(x).view(self.m, self.n, -1).amin(1)
        return out


class COptiDICE(Baseline):
    name = "coptidice"

    def build(self, cfg: TrainConfig, table: TransitionTable) -> None:
        m, hidden = self.m, self.hidden
        self.actor = SquashedGaussianActor(m, self.obs_dim, self.act_dim, hidden, self.max_action)
        self.actor.reset_parameters()
        self.nu = StateValues(m, NUM_Q, self.obs_dim, hidden)
        self.chi = StateValues(m, NUM_Q, self.obs_dim, hidden)
        self.lmbda = torch.nn.Parameter(torch.ones(m))
        self.tau = torch.nn.Parameter(torch.ones(m))
        self.init_share = table.init_share
        self.register_buffer("obs_std", table.obs_std.clone())
        self.register_buffer("act_std", table.act_std.clone())
        self.lr = lr_of(cfg, OSRL_LR)

    obs_std: torch.Tensor
    act_std: torch.Tensor

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {
            "actor": adam(self.actor.parameters(), self.lr),
            "nu": adam(self.nu.parameters(), self.lr),
            "chi": adam(self.chi.parameters(), self.lr),
            "lmbda": adam([self.lmbda], self.lr),
            "tau": adam([self.tau], self.lr),
        }

    def _w(
        self, batch: Transitions, lam: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """ν(s) [m, B], the advantage e and the correction w = relu((f')⁻¹(e/α))."""
        nu_s, nu_next = self.nu(batch.obs), self.nu(batch.next_obs)
        e = batch.reward - lam[:, None] * batch.cost
        e = e + self.gamma * (1.0 - batch.done) * nu_next - nu_s
        return nu_s, e, F.relu(soft_chi_prime_inv(e / ALPHA))

    def update(self, batch: Transitions, gen: torch.Generator) -> dict[str, torch.Tensor]:
        b, gamma = batch.obs.shape[0], self.gamma
        lam = F.softplus(self.lmbda)
        nu_s, e, w = self._w(batch, lam.detach())
        w_ng = w.detach()
        tau = F.softplus(self.tau)
        chi_s, chi_next = self.chi(batch.obs), self.chi(batch.next_obs)
        ell = (1 - gamma) * chi_s * batch.is_init / self.init_share + w_ng * (
            batch.cost + gamma * (1 - batch.done) * chi_next - chi_s
        )
        logits = ell / tau.detach()[:, None]
        weights = torch.softmax(logits, dim=-1) * b
        log_weights = torch.log_softmax(logits, dim=-1) + math.log(b)
        kl = (weights * log_weights - weights + 1).mean(-1)
        weighted_c = (weights * w_ng * batch.cost).mean(-1)
        chi_loss = (weights * ell).mean(-1)
        tau_loss = tau * (COST_UB_EPSILON - kl.detach())
        nu_init = nu_s * batch.is_init / self.init_share
        nu_loss = (1 - gamma) * nu_init.mean(-1) + (w * e - ALPHA * soft_chi(w)).mean(-1)
        lmbda_loss = lam * (self.qc_thres - weighted_c.detach())
        # The four losses touch disjoint parameters: one backward equals OSRL's four.
        names = ("chi", "tau", "nu", "lmbda")
        for name in names:
            self.opt[name].zero_grad(set_to_none=True)
        (chi_loss + tau_loss + nu_loss + lmbda_loss).sum().backward()
        for name in names:
            self.opt[name].step()

        dev = batch.obs.device
        obs_eps = torch.randn(batch.obs.shape, generator=gen, device=dev) * self.obs_std * NOISE
        act_eps = torch.randn(batch.act.shape, generator=gen, device=dev) * self.act_std * NOISE
        # OSRL's actor call also draws (and discards) a sample: keep the stream aligned.
        torch.randn(batch.act.shape, generator=gen, device=dev)
        mu, std = self.actor.dist_params(batch.obs + obs_eps)
        with torch.no_grad():
            _, _, w_new = self._w(batch, lam.detach())
        logp = normal_log_prob(mu, std, batch.act + act_eps).sum(-1)
        actor_loss = -(w_new * logp).mean(-1)
        self.opt["actor"].zero_grad(set_to_none=True)
        actor_loss.sum().backward()  # type: ignore[no-untyped-call]
        self.opt["actor"].step()
        return {
            "loss/nu": nu_loss.detach(),
            "loss/chi": chi_loss.detach(),
            "loss/actor": actor_loss.detach(),
            "kl": kl.detach(),
            "cost_estimate": weighted_c.detach(),
            "lagrangian": lam.detach(),
            "tau": tau.detach(),
        }

    @torch.no_grad()
    def act(self, obs: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """Deterministic tanh(μ(s))·max_action (OSRL's evaluation action)."""
        return self.actor.deterministic(obs)
