"""Env construction under pytest's default fd capture, reproducible episodes, wrappers.

Run with plain `pytest` (no -s): building a bullet env under fd capture is part of the test.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from cqdt.data.envs import RewardScale, SparseReward
from cqdt.data.tasks import BULLET_TASKS, make_env

pytestmark = pytest.mark.bullet


def rollout(
    env, seed: int | None, actions: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    obs, _ = env.reset(seed=seed)
    observations, rewards, costs = [obs], [], []
    for a in actions:
        obs, r, terminated, truncated, info = env.step(a)
        assert isinstance(info["cost"], float)
        observations.append(obs)
        rewards.append(r)
        costs.append(info["cost"])
        if terminated or truncated:
            break
    return np.array(observations), np.array(rewards), np.array(costs)


@pytest.mark.parametrize("task", sorted(BULLET_TASKS))
def test_same_seed_same_actions_same_episode(task: str) -> None:
    spec = BULLET_TASKS[task]
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(40, spec.act_dim)).astype(np.float32)
    other = rng.uniform(-1, 1, size=(25, spec.act_dim)).astype(np.float32)
    env_a = make_env(task, seed=11)
    first = rollout(env_a, None, actions)  # episode 0 of seed 11
    assert first[0].shape[1] == spec.obs_dim
    rollout(env_a, 5, other)  # a different episode in between
    again = rollout(env_a, 11, actions)  # explicit reseed: episode 0 of seed 11 again
    fresh = rollout(make_env(task, seed=11), None, actions)
    for x, y in ((first, again), (first, fresh)):
        for u, v in zip(x, y, strict=True):
            np.testing.assert_array_equal(u, v)
    different = rollout(make_env(task, seed=12), None, actions)
    assert not np.array_equal(first[0][0], different[0][0])  # the seed matters


def test_episode_limit_and_global_rng_untouched() -> None:
    np.random.seed(123)
    expected = np.random.random()
    np.random.seed(123)
    env = make_env("CarRun", seed=0)
    _, rewards, _ = rollout(env, 0, np.zeros((500, 2), dtype=np.float32))
    assert len(rewards) == 200  # the TimeLimit of the task
    assert np.random.random() == expected  # seeding resets did not disturb np.random


class _Counting(gym.Env):
    """Reward t at step t (1-based), 23 steps per episode."""

    observation_space = gym.spaces.Box(-1, 1, (1,))
    action_space = gym.spaces.Box(-1, 1, (1,))

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        return np.zeros(1, dtype=np.float32), float(self.t), self.t == 23, False, {"cost": 0.0}


def test_sparse_reward_wrapper_pays_block_sums() -> None:
    env = SparseReward(_Counting(), block=10)
    for _ in range(2):  # state resets between episodes
        env.reset()
        rewards = []
        done = False
        while not done:
            _, r, terminated, truncated, _ = env.step(np.zeros(1))
            rewards.append(r)
            done = terminated or truncated
        rewards = np.array(rewards)
        assert rewards.sum() == sum(range(1, 24))
        assert np.flatnonzero(rewards).tolist() == [9, 19, 22]
        assert rewards[9] == sum(range(1, 11)) and rewards[22] == 21 + 22 + 23


def test_reward_scale_wrapper() -> None:
    env = RewardScale(_Counting(), 0.1)
    env.reset()
    assert env.step(np.zeros(1))[1] == pytest.approx(0.1)
