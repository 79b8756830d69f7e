"""CQL (Kumar et al. 2020): the unconstrained, conservative critic behind a faithful QDT.

QDT (Yamagata et al. 2023) relabels returns-to-go with V(s) = the mean, over 10 actions
drawn from CQL's policy, of the critic ensemble's mean Q(s, a). This is CQL(H) as d3rlpy
implements it, at d3rlpy's defaults: 2 critics with a min backup (no entropy term in the
target), a tanh-Gaussian SAC actor with a learned temperature (start 1, target entropy
−|A|), and the conservative term w·(logsumexp over 10 uniform, 10 current-policy and 10
next-state-policy actions, each importance-corrected, − Q(s, a_data)) with w = 5. One
difference: d3rlpy also learns a Lagrange multiplier on that term (threshold 10); here it
is fixed at 1 (d3rlpy's initial value). Learning rates: actor 1e-4, critic 3e-4,
temperature 1e-4 (`--mlp-lr` sets all three).
"""

from __future__ import annotations

import copy
import math

import torch
import torch.nn.functional as F

from cqdt.algos.base import (
    NUM_Q,
    TAU,
    Baseline,
    Transitions,
    TransitionTable,
    adam,
    member_mse,
    normal_log_prob,
)
from cqdt.critics.nets import EnsembleCritic, SquashedGaussianActor, soft_update
from cqdt.presets import TrainConfig

ACTOR_LR, CRITIC_LR, TEMP_LR = 1e-4, 3e-4, 1e-4
CONSERVATIVE_WEIGHT = 5.0
ACTION_SAMPLES = 10


def tanh_gaussian_log_prob(pre: torch.Tensor, mu: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """log π(tanh(u)) for pre-tanh samples u ~ N(μ, σ²), summed over action dims."""
    normal = normal_log_prob(mu, std, pre)  # first: it fixes the backward's summing order
    squash = 2 * (math.log(2) - pre - F.softplus(-2 * pre))
    return (normal - squash).sum(-1)


class CQL(Baseline):
    name = "cql"
    per_kappa = False

    def build(self, cfg: TrainConfig, table: TransitionTable) -> None:
        obs_dim, act_dim = self.obs_dim, self.act_dim
        self.actor = SquashedGaussianActor(1, obs_dim, act_dim, self.hidden, self.max_action)
        self.critic = EnsembleCritic(1, NUM_Q, obs_dim, act_dim, self.hidden)
        self.actor.reset_parameters()
        self.critic.reset_parameters()
        self.critic_targ = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_temp = torch.nn.Parameter(torch.zeros(1))
        self.lrs = (
            (cfg.baselines.mlp_lr, cfg.baselines.mlp_lr, cfg.baselines.mlp_lr)
            if cfg.baselines.mlp_lr is not None
            else (ACTOR_LR, CRITIC_LR, TEMP_LR)
        )

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        a, c, t = self.lrs
        return {
            "actor": adam(self.actor.parameters(), a),
            "critic": adam(self.critic.parameters(), c),
            "temp": adam([self.log_temp], t),
        }

    def _sample(
        self, obs: torch.Tensor, gen: torch.Generator, k: int = 1
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """k policy actions per state and their log-probs: [k·R, A], [k·R] (state-major)."""
        obs_k = obs.repeat_interleave(k, 0) if k > 1 else obs
        mu, std = self.actor.dist_params(obs_k)
        pre = mu + std * torch.randn(mu.shape, generator=gen, device=obs.device)
        act = torch.tanh(pre) * self.max_action
        return act[0], tanh_gaussian_log_prob(pre, mu, std)[0]

    def update(self, batch: Transitions, gen: torch.Generator) -> dict[str, torch.Tensor]:
        b, k, dev = batch.obs.shape[0], ACTION_SAMPLES, batch.obs.device
        with torch.no_grad():
            a_next, _ = self._sample(batch.next_obs, gen)
            q_next = self.critic_targ(batch.next_obs, a_next[None]).amin(1)  # [1, B]
            y = batch.reward + self.gamma * (1 - batch.done) * q_next
        q_data = self.critic(batch.obs, batch.act[None])  # [1, n, B]
        td = member_mse(q_data, y)
        # Conservative term: log-sum-exp over importance-corrected action samples.
        obs_k = batch.obs.repeat_interleave(k, 0)
        uniform = torch.rand(b * k, self.act_dim, generator=gen, device=dev) * 2 - 1
        with torch.no_grad():
            a_pi, logp_pi = self._sample(batch.obs, gen, k)
            a_pn, logp_pn = self._sample(batch.next_obs, gen, k)
        log_uniform = self.act_dim * math.log(0.5)
        parts = [
            self.critic(obs_k, uniform[None]) - log_uniform,
            self.critic(obs_k, a_pi[None]) - logp_pi,
            self.critic(obs_k, a_pn[None]) - logp_pn,
        ]  # each [1, n, B·k]
        stacked = torch.cat([p.view(1, NUM_Q, b, k) for p in parts], dim=-1)
        lse = torch.logsumexp(stacked, dim=-1)  # [1, n, B]
        conservative = CONSERVATIVE_WEIGHT * (lse - q_data).mean(-1).sum(1)  # [1]
        self.opt["critic"].zero_grad(set_to_none=True)
        (td + conservative).sum().backward()  # type: ignore[no-untyped-call]
        self.opt["critic"].step()

        self.critic.requires_grad_(False)
        a_new, logp = self._sample(batch.obs, gen)
        q_new = self.critic(batch.obs, a_new[None]).amin(1)[0]
        temp = self.log_temp.exp()
        loss_a = (temp.detach() * logp - q_new).mean()
        temp_loss = -(self.log_temp * (logp.detach() - self.act_dim)).mean()
        self.opt["actor"].zero_grad(set_to_none=True)
        self.opt["temp"].zero_grad(set_to_none=True)
        (loss_a + temp_loss).backward()  # type: ignore[no-untyped-call]
        self.opt["actor"].step()
        self.opt["temp"].step()
        self.critic.requires_grad_(True)
        soft_update(self.critic_targ, self.critic, TAU)
        return {
            "loss/critic_td": td.detach(),
            "loss/conservative": conservative.detach(),
            "loss/actor": loss_a.detach().reshape(1),
            "temperature": temp.detach(),
        }

    @torch.no_grad()
    def state_value(self, obs: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """QDT's V(s): the mean over 10 policy actions of the ensemble-mean Q, [R]."""
        r, k = obs.shape[0], ACTION_SAMPLES
        act, _ = self._sample(obs, gen, k)
        q = self.critic(obs.repeat_interleave(k, 0), act[None]).mean(1)[0]  # [R·k]
        return q.view(r, k).mean(-1)

    @torch.no_grad()
    def act(self, obs: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """Deterministic tanh(μ(s))·max_action."""
        return self.actor.deterministic(obs)
