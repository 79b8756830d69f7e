"""Rollouts and scoring: target bookkeeping, batched == sequential, normalization."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cqdt.data.tasks import get_task
from cqdt.data.toy import HORIZON, toy_graph
from cqdt.errors import ConfigError
from cqdt.evaluate import (
    Episodes,
    aggregate,
    default_target_return,
    env_factory,
    evaluate_targets,
    rollout,
    score,
)
from cqdt.models.cdt import CDT

torch.set_num_threads(1)


class RecordingCDT(CDT):
    """A CDT that records what `act` was given (to check the target bookkeeping)."""

    def __init__(self) -> None:
        super().__init__(
            15, 3, seq_len=3, episode_len=HORIZON, embedding_dim=16, num_heads=2, num_layers=1
        )
        self.calls: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def act(self, states, actions, returns_to_go, costs_to_go, timesteps):  # type: ignore[no-untyped-def,override]
        self.calls.append(
            (returns_to_go.numpy().copy(), costs_to_go.numpy().copy(), timesteps.numpy().copy())
        )
        return super().act(states, actions, returns_to_go, costs_to_go, timesteps)


def test_targets_are_decremented_by_received_reward_and_cost() -> None:
    torch.manual_seed(0)
    model = RecordingCDT()
    task = get_task("toy")
    ep = rollout(model, env_factory(task), 20.0, 10.0, episodes=1, episode_len=HORIZON, num_envs=1)
    assert ep.lengths.tolist() == [HORIZON]
    rtg_last = [c[0][0, -1] for c in model.calls]
    ctg_last = [c[1][0, -1] for c in model.calls]
    # the reward/cost actually received are implied by consecutive targets
    rewards = -np.diff(rtg_last)
    costs = -np.diff(ctg_last)
    assert rtg_last[0] == 20.0 and ctg_last[0] == 10.0
    g = toy_graph()
    last_reward = float(ep.returns[0] - rewards.sum())  # the 5th step is seen by no model call
    assert set(np.round([*rewards, last_reward], 4)) <= set(np.round(g.reward.ravel(), 4))
    assert set(np.round(costs, 4)) <= set(np.round(g.cost.ravel().astype(float), 4))
    # context: last K = 3 steps, absolute time indices, never padded
    assert [c[2].tolist() for c in model.calls] == [
        [[0]],
        [[0, 1]],
        [[0, 1, 2]],
        [[1, 2, 3]],
        [[2, 3, 4]],
    ]


def test_batched_rollout_equals_one_env_at_a_time() -> None:
    torch.manual_seed(1)
    model = CDT(15, 3, seq_len=3, episode_len=HORIZON, embedding_dim=16, num_heads=2, num_layers=1)
    make = env_factory(get_task("toy"))
    # different targets make different edges likely; the toy is deterministic given actions
    for target in ((20.0, 10.0), (25.0, 30.0)):
        batched = rollout(model, make, *target, episodes=6, episode_len=HORIZON, num_envs=4)
        single = rollout(model, make, *target, episodes=6, episode_len=HORIZON, num_envs=1)
        np.testing.assert_allclose(batched.returns, single.returns)
        np.testing.assert_allclose(batched.costs, single.costs)


def test_env_factory_accepts_module_colon_id() -> None:
    make = env_factory("cqdt.data.toy:cqdt/ToyStitching-v0")
    env = make(0)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (15,)
    env.close()


def test_score_normalizes_like_dsrl_and_per_kappa() -> None:
    task = get_task("CarCircle")
    ep = Episodes(np.array([400.0, 500.0]), np.array([10.0, 30.0]), np.array([300, 300]))
    s = score(task, ep, kappa=20.0)
    want_r = (450.0 - task.min_reward) / (task.max_reward - task.min_reward)
    assert s["norm_reward"] == pytest.approx(want_r)
    assert s["norm_cost"] == pytest.approx(1.0)
    assert score(task, ep, kappa=0.0)["norm_cost"] == pytest.approx(21.0)


def test_aggregate_mean_and_std_over_seeds() -> None:
    rows = [
        [
            {
                "target_return": 1.0,
                "target_cost": 2.0,
                "kappa": 2.0,
                "reward": r,
                "cost": c,
                "norm_reward": r / 10,
                "norm_cost": c / 2,
                "length": 5.0,
            }
        ]
        for r, c in ((1.0, 2.0), (3.0, 4.0))
    ]
    (out,) = aggregate(rows)
    assert out["reward"] == 2.0 and out["reward_std"] == 1.0 and out["norm_cost"] == 1.5


def test_evaluate_targets_rows_and_errors() -> None:
    task = get_task("toy")
    model = CDT(15, 3, seq_len=3, episode_len=HORIZON, embedding_dim=16, num_heads=2, num_layers=1)
    rows = evaluate_targets(model, task, [(20.0, 10.0), (20.0, 5.0)], episodes=2, num_envs=2)
    assert [r["kappa"] for r in rows] == [10.0, 5.0]
    assert all(np.isfinite(r["norm_reward"]) and np.isfinite(r["norm_cost"]) for r in rows)
    assert default_target_return(task) == 20.0
    with pytest.raises(ConfigError):
        rollout(model, env_factory(task), 1.0, 1.0, episodes=0, episode_len=HORIZON)
