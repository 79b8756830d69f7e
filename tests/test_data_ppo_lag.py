"""PPO-Lagrangian: GAE known answer, multiplier update, and smoke runs that must learn
(return up when unconstrained, cost held at the limit by the multiplier when constrained)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from cqdt.data.collect import ppo_batch, ppo_episode
from cqdt.data.ppo_lag import PPOLag, PPOLagConfig, gae


def test_gae_known_answer() -> None:
    # two episodes: [r=1, 1] dies (no bootstrap); [r=2] hits the time limit (bootstrap 10)
    rewards = np.array([1.0, 1.0, 2.0])
    values = np.array([0.5, 0.25, 1.0])
    last = np.array([0.0, 99.0, 10.0])
    ends = np.array([False, True, True])
    terminal = np.array([False, True, False])
    g, lam = 0.9, 0.5
    adv, ret = gae(rewards, values, last, ends, terminal, g, lam)
    d1 = 1.0 + 0.0 - 0.25  # no bootstrap after death (last[1] = 99 must be ignored)
    d0 = 1.0 + g * 0.25 - 0.5
    d2 = 2.0 + g * 10.0 - 1.0
    np.testing.assert_allclose(adv, [d0 + g * lam * d1, d1, d2])
    np.testing.assert_allclose(ret, adv + values)


class Throttle(gym.Env):
    """Reward = throttle a in [-1, 1]; cost 1 whenever a > 0.5; 20 steps."""

    observation_space = gym.spaces.Box(-1, 1, (2,))
    action_space = gym.spaces.Box(-1, 1, (1,))

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return np.array([0.0, 1.0]), {}

    def step(self, action):
        a = float(np.clip(action[0], -1, 1))
        self.t += 1
        obs = np.array([self.t / 20, 1.0])
        return obs, a, False, self.t >= 20, {"cost": float(a > 0.5)}


def _train(cost_limit: float, epochs: int, seed: int = 0) -> tuple[list[float], list[float], float]:
    torch.set_num_threads(1)
    env = Throttle()
    agent = PPOLag(2, 1, PPOLagConfig(hidden=(16,), lagrangian_lr=0.1, actor_lr=3e-3), seed)
    returns, costs = [], []
    for epoch in range(epochs):
        episodes = [ppo_episode(env, agent, 20, epoch * 100 + i) for i in range(25)]
        agent.update(ppo_batch(episodes), cost_limit)
        returns.append(float(np.mean([e["rewards"].sum() for e in episodes])))
        costs.append(float(np.mean([e["costs"].sum() for e in episodes])))
    return returns, costs, agent.lagrangian


@pytest.mark.slow
def test_ppo_lag_learns_and_respects_the_limit() -> None:
    free_r, free_c, free_lam = _train(cost_limit=1000.0, epochs=30)
    assert free_r[0] < 5 and np.mean(free_r[-3:]) > 14  # learns to push the throttle
    assert free_lam == 0.0 and np.mean(free_c[-3:]) > 15
    _, tight_c, tight_lam = _train(cost_limit=2.0, epochs=30)
    assert tight_lam > 0.5  # the multiplier rose because cost exceeded the limit
    assert np.mean(tight_c[-3:]) < 2.5  # and it held the cost near the limit of 2


def test_lagrangian_update_is_projected_ascent() -> None:
    agent = PPOLag(2, 1, PPOLagConfig(hidden=(4,), lagrangian_lr=0.5), seed=0)
    assert agent.update_lagrangian(12.0, 10.0) == pytest.approx(1.0)
    assert agent.update_lagrangian(11.0, 10.0) == pytest.approx(1.5)
    assert agent.update_lagrangian(0.0, 10.0) == 0.0  # never negative


def test_state_round_trip_resumes_identically() -> None:
    env = Throttle()
    a = PPOLag(2, 1, PPOLagConfig(hidden=(8,)), seed=3)
    a.update(ppo_batch([ppo_episode(env, a, 20, i) for i in range(5)]), 0.0)
    b = PPOLag(2, 1, PPOLagConfig(hidden=(8,)), seed=99)
    b.load_state_dict(a.state_dict())
    ea = ppo_episode(env, a, 20, 7)
    eb = ppo_episode(env, b, 20, 7)
    np.testing.assert_array_equal(ea["actions"], eb["actions"])
    assert a.lagrangian == b.lagrangian > 0
