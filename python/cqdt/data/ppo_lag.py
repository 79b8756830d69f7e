"""A small PPO-Lagrangian (torch) used as the behaviour policy for data collection.

DSRL collected its Ant and Drone data with FSRL's TRPO/PPO-Lagrangian while the cost limit
moved over training (Table 2), so the recorded episodes sweep from unsafe to safe. This is
the minimal version of that learner: Gaussian MLP actor with a state-independent log-std,
separate reward and cost critics, GAE, the clipped surrogate on the Lagrangian advantage
(A_r - λ A_c) / (1 + λ), and λ updated by projected gradient ascent on (mean episode cost -
limit). Observations are normalized with running statistics that are saved with the policy.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import torch
from torch import nn

from cqdt.errors import CheckpointError, ConfigError


@dataclasses.dataclass(frozen=True)
class PPOLagConfig:
    """Hyper-parameters (defaults close to FSRL's PPO-Lag presets, smaller network)."""

    hidden: tuple[int, ...] = (64, 64)
    actor_lr: float = 3e-4
    critic_lr: float = 1e-3
    gamma: float = 0.99
    lam: float = 0.95
    clip: float = 0.2
    update_iters: int = 10
    minibatch: int = 512
    target_kl: float = 0.02
    init_log_std: float = -0.5
    lagrangian_lr: float = 0.05
    lagrangian_max: float = 100.0
    value_scale: float = 0.1  # critics regress scaled returns; advantages are normalized

    def __post_init__(self) -> None:
        if not (0 < self.gamma <= 1 and 0 <= self.lam <= 1 and self.clip > 0):
            raise ConfigError(f"invalid PPO-Lag settings: {self}")


class RunningNorm:
    """Running mean/variance (parallel Welford) of observations; clipped normalization."""

    def __init__(self, dim: int) -> None:
        self.mean = np.zeros(dim)
        self.var = np.ones(dim)
        self.count = 1e-4

    def update(self, x: np.ndarray) -> None:
        b_mean, b_var, b_n = x.mean(axis=0), x.var(axis=0), x.shape[0]
        delta, total = b_mean - self.mean, self.count + b_n
        self.mean = self.mean + delta * b_n / total
        m2 = self.var * self.count + b_var * b_n + delta**2 * self.count * b_n / total
        self.var, self.count = m2 / total, total

    def __call__(self, x: np.ndarray) -> np.ndarray:
        out: np.ndarray = np.clip((x - self.mean) / np.sqrt(self.var + 1e-8), -10.0, 10.0)
        return out

    def state(self) -> dict[str, Any]:
        return {"mean": self.mean.tolist(), "var": self.var.tolist(), "count": self.count}

    def load(self, state: dict[str, Any]) -> None:
        self.mean = np.asarray(state["mean"], dtype=np.float64)
        self.var = np.asarray(state["var"], dtype=np.float64)
        self.count = float(state["count"])


def _mlp(inp: int, hidden: tuple[int, ...], out: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(inp, h), nn.Tanh()]
        inp = h
    layers.append(nn.Linear(inp, out))
    return nn.Sequential(*layers)


class ActorCritic(nn.Module):
    """Gaussian actor plus reward and cost value heads (separate MLPs)."""

    def __init__(self, obs_dim: int, act_dim: int, cfg: PPOLagConfig) -> None:
        super().__init__()
        self.actor = _mlp(obs_dim, cfg.hidden, act_dim)
        self.log_std = nn.Parameter(torch.full((act_dim,), cfg.init_log_std))
        self.v_reward = _mlp(obs_dim, cfg.hidden, 1)
        self.v_cost = _mlp(obs_dim, cfg.hidden, 1)

    def dist(self, obs: torch.Tensor) -> torch.distributions.Normal:
        return torch.distributions.Normal(self.actor(obs), self.log_std.exp())


def _tensor(a: Any) -> torch.Tensor:
    return torch.as_tensor(np.asarray(a), dtype=torch.float32)


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    last_values: np.ndarray,
    ends: np.ndarray,
    terminal: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Advantages and returns for a rollout of whole episodes.

    `ends[t]` marks the last step of an episode, `terminal[t]` whether it died there (no
    bootstrap) rather than hit the time limit (bootstrap from `last_values[t]`, V(s_{t+1})).
    """
    n = rewards.size
    adv = np.zeros(n)
    running = 0.0
    for t in range(n - 1, -1, -1):  # one pass per rollout (a few thousand steps)
        if ends[t]:
            next_v, running = (0.0 if terminal[t] else last_values[t]), 0.0
        else:
            next_v = values[t + 1]
        delta = rewards[t] + gamma * next_v - values[t]
        running = delta + gamma * lam * running
        adv[t] = running
    return adv, adv + values


class PPOLag:
    """The learner: `act` for rollouts, `update` once per epoch of whole episodes."""

    def __init__(self, obs_dim: int, act_dim: int, cfg: PPOLagConfig, seed: int) -> None:
        self.cfg = cfg
        torch.manual_seed(seed)
        self.net = ActorCritic(obs_dim, act_dim, cfg)
        actor_params = [*self.net.actor.parameters(), self.net.log_std]
        critic_params = [*self.net.v_reward.parameters(), *self.net.v_cost.parameters()]
        self.actor_opt = torch.optim.Adam(actor_params, lr=cfg.actor_lr)
        self.critic_opt = torch.optim.Adam(critic_params, lr=cfg.critic_lr)
        self.norm = RunningNorm(obs_dim)
        self.lagrangian = 0.0
        self.rng = np.random.default_rng(seed)
        self.action_rng = np.random.default_rng([seed, 1])
        self._refresh_actor_copy()

    def _refresh_actor_copy(self) -> None:
        """NumPy copy of the actor: a rollout step then costs ~20 µs instead of torch's ~0.3 ms
        call overhead, which otherwise halves collection throughput."""
        linears = [m for m in self.net.actor if isinstance(m, nn.Linear)]
        self._layers = [
            (
                m.weight.detach().numpy().astype(np.float64).T,
                m.bias.detach().numpy().astype(np.float64),
            )
            for m in linears
        ]
        self._log_std = self.net.log_std.detach().numpy().astype(np.float64)

    def act(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """(action sent to the env, clipped to [-1, 1]; raw Gaussian sample; its log-prob)."""
        h = self.norm(np.asarray(obs, dtype=np.float64))
        for i, (w, b) in enumerate(self._layers):
            h = h @ w + b
            if i < len(self._layers) - 1:
                h = np.tanh(h)
        std = np.exp(self._log_std)
        z = self.action_rng.standard_normal(h.shape)
        raw = h + std * z
        logp = float(np.sum(-0.5 * z**2 - self._log_std - 0.5 * np.log(2 * np.pi)))
        return np.clip(raw, -1.0, 1.0).astype(np.float32), raw, logp

    @torch.no_grad()
    def values(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = torch.as_tensor(self.norm(obs), dtype=torch.float32)
        s = 1.0 / self.cfg.value_scale
        return (self.net.v_reward(x)[:, 0].numpy() * s, self.net.v_cost(x)[:, 0].numpy() * s)

    def update_lagrangian(self, mean_episode_cost: float, cost_limit: float) -> float:
        """λ <- clip(λ + lr (J_c - d), 0, λ_max); returns the new λ."""
        step = self.cfg.lagrangian_lr * (mean_episode_cost - cost_limit)
        self.lagrangian = float(np.clip(self.lagrangian + step, 0.0, self.cfg.lagrangian_max))
        return self.lagrangian

    def update(self, batch: dict[str, np.ndarray], cost_limit: float) -> dict[str, float]:
        """One PPO-Lag update from a rollout of whole episodes (keys: obs, next_obs, raw,
        logp, rewards, costs, ends, terminals, episode_costs)."""
        cfg = self.cfg
        lam_now = self.update_lagrangian(float(np.mean(batch["episode_costs"])), cost_limit)
        vr, vc = self.values(batch["obs"])
        lr_, lc_ = self.values(batch["next_obs"])
        adv_r, ret_r = gae(
            batch["rewards"], vr, lr_, batch["ends"], batch["terminals"], cfg.gamma, cfg.lam
        )
        adv_c, ret_c = gae(
            batch["costs"], vc, lc_, batch["ends"], batch["terminals"], cfg.gamma, cfg.lam
        )
        adv = (adv_r - lam_now * adv_c) / (1.0 + lam_now)
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        self.norm.update(batch["obs"])  # after computing values with the old statistics
        obs = _tensor(self.norm(batch["obs"]))
        raw, old_logp, adv_t = _tensor(batch["raw"]), _tensor(batch["logp"]), _tensor(adv)
        tr, tc = _tensor(ret_r * cfg.value_scale), _tensor(ret_c * cfg.value_scale)
        n = obs.shape[0]
        kl, iters = 0.0, 0
        for _ in range(cfg.update_iters):
            iters += 1
            perm = self.rng.permutation(n)
            for start in range(0, n, cfg.minibatch):
                mb = torch.as_tensor(perm[start : start + cfg.minibatch])
                d = self.net.dist(obs[mb])
                logp = d.log_prob(raw[mb]).sum(-1)  # type: ignore[no-untyped-call]
                ratio = (logp - old_logp[mb]).exp()
                clipped = ratio.clamp(1 - cfg.clip, 1 + cfg.clip)
                loss_pi = -torch.min(ratio * adv_t[mb], clipped * adv_t[mb]).mean()
                self.actor_opt.zero_grad()
                loss_pi.backward()
                self.actor_opt.step()
                loss_v = ((self.net.v_reward(obs[mb])[:, 0] - tr[mb]) ** 2).mean() + (
                    (self.net.v_cost(obs[mb])[:, 0] - tc[mb]) ** 2
                ).mean()
                self.critic_opt.zero_grad()
                loss_v.backward()
                self.critic_opt.step()
            with torch.no_grad():
                new_logp = self.net.dist(obs).log_prob(raw).sum(-1)  # type: ignore[no-untyped-call]
                kl = float((old_logp - new_logp).mean())
            if kl > 1.5 * cfg.target_kl:
                break
        self._refresh_actor_copy()
        return {
            "lagrangian": lam_now,
            "kl": kl,
            "update_iters": float(iters),
            "loss_pi": float(loss_pi.detach()),
            "loss_v": float(loss_v.detach()),
        }

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume (tensors and plain Python values only)."""
        return {
            "net": self.net.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "norm": self.norm.state(),
            "lagrangian": self.lagrangian,
            "rng": self.rng.bit_generator.state,
            "action_rng": self.action_rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        try:
            self.net.load_state_dict(state["net"])
            self.actor_opt.load_state_dict(state["actor_opt"])
            self.critic_opt.load_state_dict(state["critic_opt"])
            self.norm.load(state["norm"])
            self.lagrangian = float(state["lagrangian"])
            self.rng.bit_generator.state = state["rng"]
            self.action_rng.bit_generator.state = state["action_rng"]
            self._refresh_actor_copy()
        except (KeyError, RuntimeError, ValueError) as err:
            raise CheckpointError(f"PPO-Lag checkpoint does not fit this policy: {err}") from err
