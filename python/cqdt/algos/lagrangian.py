"""What BCQ-L and BEAR-L share (OSRL's `bcql.py` / `bearl.py`): a behaviour VAE, double-
ensemble reward and cost critics with soft clipped double-Q targets over 10 next actions
from a target actor, a PID-Lagrangian cost penalty on the actor, and Polyak targets.

The subclasses differ only in their actor (`make_actor`), the target actor's next actions
(`next_actions`), the actor loss and the evaluation action. The update order (VAE, reward
critic, cost critic, actor, targets) and the random draws follow OSRL's, which is what lets
`benchmarks/osrl_baselines.py` compare them update for update.
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Iterator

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
    lr_of,
    member_mse,
    repeat_kappas,
    soft_double_q,
    vae_update,
)
from cqdt.critics.nets import EnsembleCritic, soft_update
from cqdt.critics.vae import CVAE
from cqdt.presets import TrainConfig

OSRL_LR = 1e-3  # actor, critics and VAE alike


class LagrangianActorCritic(Baseline):
    """The shared half of BCQ-L and BEAR-L (see the module docstring)."""

    def build(self, cfg: TrainConfig, table: TransitionTable) -> None:
        m, obs_dim, act_dim, hidden = self.m, self.obs_dim, self.act_dim, self.hidden
        self.vae = CVAE(
            obs_dim, act_dim, cfg.baselines.mlp_vae_hidden, 2 * act_dim, self.max_action
        )
        self.actor = self.make_actor()
        self.critic_r = EnsembleCritic(m, 2 * NUM_Q, obs_dim, act_dim, hidden)
        self.critic_c = EnsembleCritic(m, 2 * NUM_Q, obs_dim, act_dim, hidden)
        self.critic_r.reset_parameters()
        self.critic_c.reset_parameters()
        self.actor_targ = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_r_targ = copy.deepcopy(self.critic_r).requires_grad_(False)
        self.critic_c_targ = copy.deepcopy(self.critic_c).requires_grad_(False)
        self.pid = PIDLagrangian(m, cfg.baselines.pid)
        self.lr = lr_of(cfg, OSRL_LR)

    def make_actor(self) -> torch.nn.Module:
        """The m policies, initialised."""
        raise NotImplementedError

    def next_actions(self, obs: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """The target actor's actions for obs [R, S]: [m, R, A]."""
        raise NotImplementedError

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
        """max over 10 next actions of the soft clipped double Q: [m, B]."""
        k, b = SAMPLE_ACTIONS, next_obs.shape[0]
        with torch.no_grad():
            obs_k = next_obs.repeat_interleave(k, 0)
            a_next = self.next_actions(obs_k, gen)
            return soft_double_q(critic(obs_k, a_next)).view(self.m, b, k).amax(-1)

    def vae_and_critics(self, batch: Transitions, gen: torch.Generator) -> dict[str, torch.Tensor]:
        """OSRL's first three steps: the VAE, then both critics (y_c has no done mask)."""
        loss_vae = vae_update(self.vae, self.opt["vae"], batch.obs, batch.act, gen)
        act_m = repeat_kappas(batch.act, self.m)
        y_r = batch.reward + self.gamma * (1 - batch.done) * self._target(
            self.critic_r_targ, batch.next_obs, gen
        )
        y_c = batch.cost + self.gamma * self._target(self.critic_c_targ, batch.next_obs, gen)
        loss_r = member_mse(self.critic_r(batch.obs, act_m), y_r)
        loss_c = member_mse(self.critic_c(batch.obs, act_m), y_c)
        self.opt["critic_r"].zero_grad(set_to_none=True)
        self.opt["critic_c"].zero_grad(set_to_none=True)
        (loss_r.sum() + loss_c.sum()).backward()  # type: ignore[no-untyped-call]
        self.opt["critic_r"].step()
        self.opt["critic_c"].step()
        return {
            "loss/vae": loss_vae.expand(self.m),
            "loss/critic_r": loss_r.detach(),
            "loss/critic_c": loss_c.detach(),
        }

    @contextlib.contextmanager
    def frozen_critics(self) -> Iterator[None]:
        """The actor step: gradients reach the actor only."""
        self.critic_r.requires_grad_(False)
        self.critic_c.requires_grad_(False)
        try:
            yield
        finally:
            self.critic_r.requires_grad_(True)
            self.critic_c.requires_grad_(True)

    def cost_penalty(self, qc_pi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """mean((Q_c − θ)·λ_PID) per κ [m], and λ_PID [m] (after its controller step)."""
        multiplier = self.pid(qc_pi.detach(), self.qc_thres)
        return ((qc_pi - self.qc_thres[:, None]) * multiplier[:, None]).mean(-1), multiplier

    def actor_step(self, loss: torch.Tensor) -> None:
        self.opt["actor"].zero_grad(set_to_none=True)
        loss.sum().backward()  # type: ignore[no-untyped-call]
        self.opt["actor"].step()

    def sync_targets(self) -> None:
        soft_update(self.critic_r_targ, self.critic_r, TAU)
        soft_update(self.critic_c_targ, self.critic_c, TAU)
        soft_update(self.actor_targ, self.actor, TAU)
