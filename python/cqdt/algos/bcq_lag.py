"""BCQ-Lag (OSRL's `bcql.py`): BCQ's perturbed VAE actions with a PID-Lagrangian cost term.

Per κ: a perturbation actor ξ(s, a) = clamp(a + φ·max_action·tanh(MLP_tanh(s, a))) on top of
the behaviour VAE's decoded action, double-ensemble reward and cost critics with soft
clipped double-Q targets over 10 sampled next actions, and an actor loss
−min Q_r + λ_PID·(Q_c − θ) with θ = κ(1−γ^T)/((1−γ)T). The VAE is shared by every κ.
Update order and random draws follow OSRL: VAE, reward critic, cost critic, actor, targets.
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
from cqdt.critics.nets import BatchedMLP, EnsembleCritic, soft_update
from cqdt.critics.vae import CVAE
from cqdt.presets import TrainConfig

OSRL_LR = 1e-3
PHI = 0.05  # perturbation range, as a share of max_action


class PerturbationActor(torch.nn.Module):
    """m BCQ actors: (s, a) -> clamp(a + φ·max_action·tanh(MLP(s, a)), ±max_action)."""

    def __init__(self, m: int, obs_dim: int, act_dim: int, hidden: Sequence[int], phi: float):
        super().__init__()
        self.m, self.phi, self.max_action = m, phi, 1.0
        self.net = BatchedMLP(m, obs_dim + act_dim, hidden, act_dim, activation="tanh")
        self.net.reset_parameters(replicas=m)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """obs [R, S], act [R, A] (shared) -> [m, R, A]."""
        x = repeat_kappas(torch.cat([obs, act], dim=-1), self.m)
        a = self.phi * self.max_action * torch.tanh(self.net(x))
        return (a + act).clamp(-self.max_action, self.max_action)


class BCQLag(Baseline):
    name = "bcq-lag"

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
        self.actor = PerturbationActor(m, obs_dim, act_dim, hidden, PHI)
        self.critic_r = EnsembleCritic(m, 2 * NUM_Q, obs_dim, act_dim, hidden)
        self.critic_c = EnsembleCritic(m, 2 * NUM_Q, obs_dim, act_dim, hidden)
        self.critic_r.reset_parameters()
        self.critic_c.reset_parameters()
        self.actor_targ = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_r_targ = copy.deepcopy(self.critic_r).requires_grad_(False)
        self.critic_c_targ = copy.deepcopy(self.critic_c).requires_grad_(False)
        self.pid = PIDLagrangian(m, cfg.pid)
        self.lr = lr_of(cfg, OSRL_LR)

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {
            "vae": adam(self.vae.parameters(), self.lr),
            "actor": adam(self.actor.parameters(), self.lr),
            "critic_r": adam(self.critic_r.parameters(), self.lr),
            "critic_c": adam(self.critic_c.parameters(), self.lr),
        }

    def _decoded(self, obs: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """The VAE's action for each state, z from the clipped prior: [R, A]."""
        with torch.no_grad():
            z = latent_noise(gen, (obs.shape[0], self.vae.latent_dim), obs.device)
            return self.vae.decode(obs, z)

    def _target(
        self, critic: EnsembleCritic, next_obs: torch.Tensor, gen: torch.Generator
    ) -> torch.Tensor:
        """max over 10 sampled next actions of the soft clipped double Q: [m, B]."""
        k, b = SAMPLE_ACTIONS, next_obs.shape[0]
        with torch.no_grad():
            obs_k = next_obs.repeat_interleave(k, 0)
            a_next = self.actor_targ(obs_k, self._decoded(obs_k, gen))
            return soft_double_q(critic(obs_k, a_next)).view(self.m, b, k).amax(-1)

    def update(self, batch: Transitions, gen: torch.Generator) -> dict[str, torch.Tensor]:
        m = self.m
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
        a_pi = self.actor(batch.obs, self._decoded(batch.obs, gen))
        q_pi = double_q_min(self.critic_r(batch.obs, a_pi))
        qc_pi = double_q_min(self.critic_c(batch.obs, a_pi))
        multiplier = self.pid(qc_pi.detach(), self.qc_thres)
        penalty = ((qc_pi - self.qc_thres[:, None]) * multiplier[:, None]).mean(-1)
        loss_a = -q_pi.mean(-1) + penalty
        self.opt["actor"].zero_grad(set_to_none=True)
        loss_a.sum().backward()
        self.opt["actor"].step()
        self.critic_r.requires_grad_(True)
        self.critic_c.requires_grad_(True)

        soft_update(self.critic_r_targ, self.critic_r, TAU)
        soft_update(self.critic_c_targ, self.critic_c, TAU)
        soft_update(self.actor_targ, self.actor, TAU)
        return {
            "loss/vae": loss_vae.expand(m),
            "loss/critic_r": loss_r.detach(),
            "loss/critic_c": loss_c.detach(),
            "loss/actor": loss_a.detach(),
            "q/cost_pi": qc_pi.detach().mean(-1),
            "lagrangian": multiplier,
        }

    @torch.no_grad()
    def act(self, obs: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """OSRL's evaluation action ξ(s, decode(s)): stochastic through the clipped z."""
        out: torch.Tensor = self.actor(obs, self._decoded(obs, gen))
        return out
