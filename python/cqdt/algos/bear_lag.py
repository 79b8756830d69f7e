"""BEAR-Lag (OSRL's `bearl.py`): a squashed-Gaussian actor kept on the data's support by an
MMD constraint (dual variable α), with a PID-Lagrangian cost term.

Per κ: the shared critics and targets of `lagrangian.py` (next actions from the target
actor); actor loss mean(−min Q_r(s, a₀) + α·(MMD − ε)) +
λ_PID·(Q_c − θ), where the MMD (Gaussian kernel, σ = 50) compares 10 pre-tanh VAE samples
with 10 pre-tanh actor samples and a₀ is the first actor sample. log α follows
α·(MMD − ε) with rate 1e-3, clamped to [−5, 5]. OSRL's config starts the policy term at
step 0 (`start_update_policy_step = 0`), and so does this one.
"""

from __future__ import annotations

import torch

from cqdt.algos.base import Transitions, TransitionTable, double_q_min, latent_noise
from cqdt.algos.lagrangian import LagrangianActorCritic
from cqdt.critics.nets import SquashedGaussianActor
from cqdt.presets import TrainConfig

ALPHA_LR = 1e-3  # BEARLTrainer's default (the config does not set it)
MMD_SIGMA = 50.0
MMD_THRESHOLD = 0.05
MMD_SAMPLES = 10


def mmd_gaussian(x: torch.Tensor, y: torch.Tensor, sigma: float) -> torch.Tensor:
    """OSRL's Gaussian-kernel MMD between sample sets x [..., N, A] and y [..., N, A]:
    sqrt(k(x,x) + k(y,y) − 2k(x,y) + 1e-6), k the mean of exp(−‖u−v‖²/(2σ)) over pairs."""

    def k(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        d = (a.unsqueeze(-2) - b.unsqueeze(-3)).pow(2).sum(-1)
        return torch.exp(-d / (2.0 * sigma)).mean((-2, -1))

    return (k(x, x) + k(y, y) - 2.0 * k(x, y) + 1e-6).sqrt()


class BEARLag(LagrangianActorCritic):
    name = "bear-lag"

    def build(self, cfg: TrainConfig, table: TransitionTable) -> None:
        super().build(cfg, table)
        self.register_buffer("log_alpha", torch.zeros(self.m))

    log_alpha: torch.Tensor

    def make_actor(self) -> torch.nn.Module:
        actor = SquashedGaussianActor(
            self.m, self.obs_dim, self.act_dim, self.hidden, self.max_action
        )
        actor.reset_parameters()
        return actor

    def next_actions(self, obs: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        noise = torch.randn(obs.shape[0], self.act_dim, generator=gen, device=obs.device)
        out: torch.Tensor = self.actor_targ.sample(obs, noise)
        return out

    def update(self, batch: Transitions, gen: torch.Generator) -> dict[str, torch.Tensor]:
        m, (b, s), n = self.m, batch.obs.shape, MMD_SAMPLES
        stats = self.vae_and_critics(batch, gen)
        with self.frozen_critics():
            with torch.no_grad():  # the behaviour samples, pre-tanh: [B, N, A]
                z = latent_noise(gen, (b, n, self.vae.latent_dim), batch.obs.device)
                obs_n = batch.obs.unsqueeze(1).expand(b, n, s)
                raw_vae = self.vae.decoder(torch.cat([obs_n, z], dim=-1)).float()
            stacked = batch.obs.repeat_interleave(n, 0)
            noise = torch.randn(b * n, self.act_dim, generator=gen, device=batch.obs.device)
            mu, std = self.actor.dist_params(stacked)
            pre = mu + std * noise  # pre-tanh actor samples [m, B·N, A]
            a_pi = (torch.tanh(pre) * self.max_action).view(m, b, n, self.act_dim)
            mmd = mmd_gaussian(raw_vae.unsqueeze(0), pre.view(m, b, n, self.act_dim), MMD_SIGMA)
            a0 = a_pi[:, :, 0]  # the first sample per state
            q_pi = double_q_min(self.critic_r(batch.obs, a0))
            qc_pi = double_q_min(self.critic_c(batch.obs, a0))
            penalty, multiplier = self.cost_penalty(qc_pi)
            alpha = self.log_alpha.exp()
            loss_a = (-q_pi + alpha[:, None] * (mmd - MMD_THRESHOLD)).mean(-1) + penalty
            self.actor_step(loss_a)
        with torch.no_grad():
            gap = (mmd.detach() - MMD_THRESHOLD).mean(-1)
            self.log_alpha.add_(ALPHA_LR * alpha * gap).clamp_(-5.0, 5.0)
        self.sync_targets()
        return {
            **stats,
            "loss/actor": loss_a.detach(),
            "mmd": mmd.detach().mean(-1),
            "q/cost_pi": qc_pi.detach().mean(-1),
            "lagrangian": multiplier,
            "alpha": self.log_alpha.exp(),
        }

    @torch.no_grad()
    def act(self, obs: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """Deterministic tanh(μ(s))·max_action (OSRL's evaluation action)."""
        return self.actor.deterministic(obs)
