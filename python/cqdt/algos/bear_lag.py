"""BEAR-Lag (OSRL's `bearl.py`): a squashed-Gaussian actor kept on the data's support by an
MMD constraint (dual variable α), with a PID-Lagrangian cost term.

Per κ: double-ensemble reward and cost critics with soft clipped double-Q targets over 10
next actions from the target actor; actor loss mean(−min Q_r(s, a₀) + α·(MMD − ε)) +
λ_PID·(Q_c − θ), where the MMD (Gaussian kernel, σ = 50) compares 10 pre-tanh VAE samples
with 10 pre-tanh actor samples and a₀ is the first actor sample. log α follows
α·(MMD − ε) with rate 1e-3, clamped to [−5, 5]. OSRL's config starts the policy term at
step 0 (`start_update_policy_step = 0`), and so does this one.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import torch

from cqdt.algos.base import (
    NUM_Q,
    SAMPLE_ACTIONS,
    TAU,
    Baseline,
    PIDLagrangian,
    Transitions,
    TransitionTable,
    adam,
    double_q_min,
    latent_noise,
    lr_of,
    member_mse,
    repeat_kappas,
    soft_double_q,
    vae_update,
)
from cqdt.critics.nets import EnsembleCritic, SquashedGaussianActor, soft_update
from cqdt.critics.vae import CVAE
from cqdt.presets import TrainConfig

OSRL_LR = 1e-3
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


class BEARLag(Baseline):
    name = "bear-lag"

    def __init__(
        self,
        kappas: Sequence[float],
        obs_dim: int,
        act_dim: int,
        episode_len: int,
        cfg: TrainConfig,
        table: TransitionTable,
    ) -> None:
        super().__init__(kappas, obs_dim, act_dim, episode_len, cfg, table)
        m, hidden = self.m, self.hidden
        self.vae = CVAE(obs_dim, act_dim, cfg.mlp_vae_hidden, 2 * act_dim, self.max_action)
        self.actor = SquashedGaussianActor(m, obs_dim, act_dim, hidden, self.max_action)
        self.critic_r = EnsembleCritic(m, 2 * NUM_Q, obs_dim, act_dim, hidden)
        self.critic_c = EnsembleCritic(m, 2 * NUM_Q, obs_dim, act_dim, hidden)
        for net in (self.actor, self.critic_r, self.critic_c):
            net.reset_parameters()
        self.actor_targ = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_r_targ = copy.deepcopy(self.critic_r).requires_grad_(False)
        self.critic_c_targ = copy.deepcopy(self.critic_c).requires_grad_(False)
        self.pid = PIDLagrangian(m, cfg.pid)
        self.register_buffer("log_alpha", torch.zeros(m))
        self.lr = lr_of(cfg, OSRL_LR)

    log_alpha: torch.Tensor

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {
            "vae": adam(self.vae.parameters(), self.lr),
            "actor": adam(self.actor.parameters(), self.lr),
            "critic_r": adam(self.critic_r.parameters(), self.lr),
            "critic_c": adam(self.critic_c.parameters(), self.lr),
        }

    def _target(
        self, critic: EnsembleCritic, next_obs: torch.Tensor, gen: torch.Generator
    ) -> torch.Tensor:
        k, b = SAMPLE_ACTIONS, next_obs.shape[0]
        with torch.no_grad():
            obs_k = next_obs.repeat_interleave(k, 0)
            noise = torch.randn(obs_k.shape[0], self.act_dim, generator=gen, device=obs_k.device)
            a_next = self.actor_targ.sample(obs_k, noise)
            return soft_double_q(critic(obs_k, a_next)).view(self.m, b, k).amax(-1)

    def update(self, batch: Transitions, gen: torch.Generator) -> dict[str, torch.Tensor]:
        m, (b, s), n = self.m, batch.obs.shape, MMD_SAMPLES
        loss_vae = vae_update(self.vae, self.opt["vae"], batch.obs, batch.act, gen)
        act_m = repeat_kappas(batch.act, m)
        y_r = batch.reward + self.gamma * (1 - batch.done) * self._target(
            self.critic_r_targ, batch.next_obs, gen
        )
        y_c = batch.cost + self.gamma * self._target(self.critic_c_targ, batch.next_obs, gen)
        qr = self.critic_r(batch.obs, act_m)
        qc = self.critic_c(batch.obs, act_m)
        loss_r, loss_c = member_mse(qr, y_r), member_mse(qc, y_c)
        self.opt["critic_r"].zero_grad(set_to_none=True)
        self.opt["critic_c"].zero_grad(set_to_none=True)
        (loss_r.sum() + loss_c.sum()).backward()  # type: ignore[no-untyped-call]
        self.opt["critic_r"].step()
        self.opt["critic_c"].step()

        self.critic_r.requires_grad_(False)
        self.critic_c.requires_grad_(False)
        with torch.no_grad():  # the behaviour samples, pre-tanh: [B, N, A]
            z = latent_noise(gen, (b, n, self.vae.latent_dim), batch.obs.device)
            obs_n = batch.obs.unsqueeze(1).expand(b, n, s)
            raw_vae = self.vae.decoder(torch.cat([obs_n, z], dim=-1)).float()
        stacked = batch.obs.repeat_interleave(n, 0)
        noise = torch.randn(b * n, self.act_dim, generator=gen, device=batch.obs.device)
        mu, std = self.actor.dist_params(stacked)
        pre = mu + std * noise  # [m, B·N, A]
        a_pi = (torch.tanh(pre) * self.max_action).view(m, b, n, self.act_dim)
        mmd = mmd_gaussian(raw_vae.unsqueeze(0), pre.view(m, b, n, self.act_dim), MMD_SIGMA)
        a0 = a_pi[:, :, 0]
        q_pi = double_q_min(self.critic_r(batch.obs, a0))
        qc_pi = double_q_min(self.critic_c(batch.obs, a0))
        multiplier = self.pid(qc_pi.detach(), self.qc_thres)
        penalty = ((qc_pi - self.qc_thres[:, None]) * multiplier[:, None]).mean(-1)
        alpha = self.log_alpha.exp()
        loss_a = (-q_pi + alpha[:, None] * (mmd - MMD_THRESHOLD)).mean(-1) + penalty
        self.opt["actor"].zero_grad(set_to_none=True)
        loss_a.sum().backward()
        self.opt["actor"].step()
        self.critic_r.requires_grad_(True)
        self.critic_c.requires_grad_(True)
        with torch.no_grad():
            gap = (mmd.detach() - MMD_THRESHOLD).mean(-1)
            self.log_alpha.add_(ALPHA_LR * alpha * gap).clamp_(-5.0, 5.0)

        soft_update(self.critic_r_targ, self.critic_r, TAU)
        soft_update(self.critic_c_targ, self.critic_c, TAU)
        soft_update(self.actor_targ, self.actor, TAU)
        return {
            "loss/vae": loss_vae.expand(m),
            "loss/critic_r": loss_r.detach(),
            "loss/critic_c": loss_c.detach(),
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
