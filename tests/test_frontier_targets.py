"""Frontier evaluation targets: R* at each κ is the data's best return at cost ≤ κ."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest

from cqdt.commands.evaluate import run_targets
from cqdt.data.tasks import get_task
from cqdt.errors import ConfigError
from cqdt.evaluate import frontier_returns
from cqdt.presets import preset
from cqdt.sweep.report import RunResult, summarize
from cqdt.train import evaluation_targets, train, validate


def _dataset(returns: list[list[float]], costs: list[list[float]]) -> dict[str, np.ndarray]:
    """Trajectories given step by step (rewards, costs); the last step of each is terminal."""
    rewards = np.concatenate([np.asarray(r, np.float32) for r in returns])
    cost = np.concatenate([np.asarray(c, np.float32) for c in costs])
    terminals = np.concatenate([np.eye(len(r), dtype=bool)[-1] for r in returns])
    n = rewards.shape[0]
    return {
        "observations": np.zeros((n, 2), np.float32),
        "actions": np.zeros((n, 1), np.float32),
        "rewards": rewards,
        "costs": cost,
        "terminals": terminals,
        "timeouts": np.zeros(n, bool),
    }


def test_frontier_returns_by_hand() -> None:
    # episode (return, cost): (10, 5), (20, 15), (15, 8), (30, 50)
    data = _dataset(
        [[4, 6], [20], [5, 5, 5], [10, 20]],
        [[5, 0], [15], [2, 3, 3], [25, 25]],
    )
    assert frontier_returns(data, [5, 10, 20, 50, 1000]) == [10.0, 15.0, 20.0, 30.0, 30.0]
    with pytest.raises(ConfigError, match=r"costs at most \[4.0\].*cheapest: 5"):
        frontier_returns(data, [10, 4])


def test_frontier_returns_match_a_per_trajectory_scan() -> None:
    rng = np.random.default_rng(3)
    lengths = rng.integers(1, 6, size=40)
    rewards = [rng.normal(size=n).tolist() for n in lengths]
    costs = [rng.integers(0, 4, size=n).astype(float).tolist() for n in lengths]
    data = _dataset(rewards, costs)
    kappas = [float(k) for k in rng.integers(3, 20, size=8)]
    episodes = [(sum(r), sum(c)) for r, c in zip(rewards, costs, strict=True)]
    expected = [max(r for r, c in episodes if c <= k) for k in kappas]
    np.testing.assert_allclose(frontier_returns(data, kappas), expected, rtol=1e-5)


def test_evaluation_targets_frontier_and_fixed() -> None:
    task = get_task("toy")
    data = task.generate()
    cfg = preset("toy", task="toy", eval_targets="frontier", eval_kappas=(10.0, 25.0))
    best = frontier_returns(data, [10.0, 25.0])
    assert evaluation_targets(cfg, task, data) == [(best[0], 10.0), (best[1], 25.0)]
    assert best[0] < best[1]  # the toy's dear trajectories earn more
    unchecked = evaluation_targets(cfg, task)  # a sweep's validation: no data yet
    assert [k for _, k in unchecked] == [10.0, 25.0] and all(math.isnan(r) for r, _ in unchecked)
    fixed = cfg.replace(eval_targets="kappas", target_return=7.0)
    assert evaluation_targets(fixed, task, data) == [(7.0, 10.0), (7.0, 25.0)]
    with pytest.raises(ConfigError, match="drop target_return"):
        evaluation_targets(cfg.replace(target_return=7.0), task, data)


def test_baselines_take_frontier_rows_as_kappa_rows() -> None:
    validate(preset("toy", task="toy", algo="bc-safe", eval_targets="frontier"))
    rows = [{"norm_reward": 0.5, "norm_cost": 0.5}, {"norm_reward": 0.7, "norm_cost": 1.5}]
    labels = {"task": "toy", "dataset": "original", "algo": "cdt", "seed": "0"}
    (summary,) = summarize([RunResult(labels, "frontier", rows)])
    assert summary.reward == pytest.approx((0.6, 0.0)) and summary.cost == pytest.approx((1.0, 0.0))


def test_a_run_and_cqdt_evaluate_use_the_frontier_of_its_data(tmp_path: Path) -> None:
    out = tmp_path / "run"
    cfg = preset(
        "toy",
        task="toy",
        out=str(out),
        algo="cdt",
        update_steps=2,
        eval_every=0,
        eval_episodes=2,
        eval_envs=2,
        log_every=1,
        num_threads=1,
        device="cpu",
        eval_targets="frontier",
    )
    train(cfg)
    task = get_task("toy")
    (best,) = frontier_returns(task.generate(), task.eval_kappas)
    rows = json.loads((out / "eval.json").read_text())["results"]
    assert [(r["target_return"], r["kappa"]) for r in rows] == [(best, task.eval_kappas[0])]

    args = argparse.Namespace(sweep=False, kappas=None, frontier=False, target_return=None)
    assert run_targets(args, str(out), cfg, task) == [(best, task.eval_kappas[0])]
    args.kappas = [10.0, 30.0]
    want = list(zip(frontier_returns(task.generate(), [10.0, 30.0]), [10.0, 30.0], strict=True))
    assert run_targets(args, str(out), cfg, task) == want
    args.target_return = 5.0
    assert run_targets(args, str(out), cfg, task) == [(5.0, 10.0), (5.0, 30.0)]
    args = argparse.Namespace(sweep=True, kappas=None, frontier=False, target_return=5.0)
    assert run_targets(args, str(out), cfg, task) == [(5.0, c) for c in task.cost_sweep[1]]
    fixed = cfg.replace(eval_targets="kappas")
    args = argparse.Namespace(sweep=False, kappas=None, frontier=True, target_return=None)
    assert run_targets(args, str(out), fixed, task) == [(best, task.eval_kappas[0])]
