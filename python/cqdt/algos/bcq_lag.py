"""BCQ-Lag (OSRL's `bcql.py`): BCQ's perturbed VAE actions with a PID-Lagrangian cost term.

Per κ: a perturbation actor ξ(s, a) = clamp(a + φ·max_action·tanh(MLP_tanh(s, a))) on top of
the behaviour VAE's decoded action (z from the clipped prior), the shared critics and
targets of `lagrangian.py`, and the actor loss −min Q_r + λ_PID·(Q_c − θ) with
θ = κ(1−γ^T)/((1−γ)T). The evaluation action is ξ(s, decode(s)), stochastic through z.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from cqdt.algos.base import Transitions, double_q_min, latent_noise, repeat_kappas
from cqdt.algos.lagrangian import LagrangianActorCritic
from cqdt.critics.nets import BatchedMLP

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


class BCQLag(LagrangianActorCritic):
    name = "bcq-lag"

    def make_actor(self) -> torch.nn.Module:
        return PerturbationActor(self.m, self.obs_dim, self.act_dim, self.hidden, PHI)

    def _decoded(self, obs: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """The VAE's action for each state, z from the clipped prior: [R, A]."""
        with torch.no_grad():
            z = latent_noise(gen, (obs.shape[0], self.vae.latent_dim), obs.device)
            return self.vae.decode(obs, z)

    def next_actions(self, obs: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        out: torch.Tensor = self.actor_targ(obs, self._decoded(obs, gen))
        return out

    def update(self, batch: Transitions, gen: torch.Generator) -> dict[str, torch.Tensor]:
        stats = self.vae_and_critics(batch, gen)
        with self.frozen_critics():
            a_pi = self.actor(batch.obs, self._decoded(batch.obs, gen))
            q_pi = double_q_min(self.critic_r(batch.obs, a_pi))
            qc_pi = double_q_min(self.critic_c(batch.obs, a_pi))
            penalty, multiplier = self.cost_penalty(qc_pi)
            loss_a = -q_pi.mean(-1) + penalty
            self.actor_step(loss_a)
        self.sync_targets()
        return {
            **stats,
            "loss/actor": loss_a.detach(),
            "q/cost_pi": qc_pi.detach().mean(-1),
            "lagrangian": multiplier,
        }

    @torch.no_grad()
    def act(self, obs: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """OSRL's evaluation action ξ(s, decode(s)): stochastic through the clipped z."""
        out: torch.Tensor = self.actor(obs, self._decoded(obs, gen))
        return out
