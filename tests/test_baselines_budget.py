"""The Lagrangian baselines against the budget CMDP's known answer (`cqdt.data.budget`).

One state, 2-step episodes, reward r(a) = 1 + a − 2a², cost c(a) = 10(a + 0.5)², κ = 4,
preset `budget` (γ = 0.5, 1500 updates). The known answers are exact:
- a random action returns 2/3 at cost 11.7;
- OSRL's threshold and cost critic aim at the constant action a* = −0.113 (episode cost
  0.75κ = 3), where the Lagrangian's stationarity r'(a*) = λ* c'(a*) gives λ* = 0.187;
- BC's MSE optimum is the mean action of the data it is given.

Claims, measured on the seeds below (docs/baselines.md has the table):
- BEAR-L settles: on every seed its final multiplier is within 15% of λ*, every value over
  its last 20% of updates within 25%, and its cost within 0.5 of 3, so ≤ κ.
  Measured λ 0.181 / 0.186 / 0.195, cost 3.21 / 2.83 / 2.86.
- BC-Safe plays the mean action of the trajectories with cost ≤ κ (within 0.03), is safe,
  and beats random's return by 0.3.
- BCQ-L can only move 0.05 from its VAE's decoded actions. On the default data (levels
  U(−0.5, 0.5)) the least cost it can reach is above θ, and its multiplier rises without
  bound (measured 3.9–4.3 at the end, cost 4.09–4.27). On data whose levels lie near a*
  (U(−0.2, 0)) the constraint is within its reach, but with OSRL's PID gains
  (K_P, K_I, K_D) = (0.1, 0.003, 0.001) the multiplier cycles between 0 and 0.6–1.0 with
  a period of about 700 updates (still so after 6000), and the final cost depends on the
  phase (2.48 / 3.93 / 4.02). A larger proportional gain damps the cycle: with
  `pid = (1.0, 0.003, 0.001)` (an option, not OSRL's default) BCQ-L settles, and that is
  what is tested: final λ within 30% of λ* and every value of its last 20% within 40%
  (measured final 0.150 / 0.162 / 0.162, last 20% in 0.141–0.211), cost within 0.4 of 3
  (3.04 / 2.87 / 2.99).
"""

from __future__ import annotations

import csv
import json
import multiprocessing as mp
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from cqdt.data import budget

pytestmark = pytest.mark.slow

BEAR_SEEDS = BCQ_SEEDS = (0, 1, 2)  # _settled expects 3
BC_SEEDS = (0, 1)
NARROW = (-0.2, 0.0)


def lagrange_multiplier() -> float:
    """λ* = r'(a*) / c'(a*) at OSRL's target action (reward and cost scales are 1)."""
    a = budget.osrl_target_action()
    return (1.0 - 4.0 * a) / (2.0 * budget.COST_WEIGHT * (a - budget.COST_ZERO))


#: BCQ-L's PID gains here (OSRL's are (0.1, 0.003, 0.001): they cycle, module docstring).
BCQ_PID = (1.0, 0.003, 0.001)


def _run(job: tuple[str, int, str, str | None]) -> dict[str, Any]:
    torch.set_num_threads(1)
    from cqdt.presets import preset
    from cqdt.train import train

    algo, seed, out, dataset = job
    extra: dict[str, Any] = {} if dataset is None else {"dataset": dataset}
    if algo == "bcq-lag":
        extra["pid"] = BCQ_PID
    run = train(
        preset(
            "budget",
            task="budget",
            algo=algo,
            seed=seed,
            out=f"{out}/{algo}-{seed}",
            device="cpu",
            **extra,
        ),
        quiet=True,
    )
    row = json.loads((run / "eval.json").read_text())["results"][0]
    return {"algo": algo, "seed": seed, "run": str(run), **row}


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> list[dict[str, Any]]:
    from cqdt.data.dsrl import save_dsrl

    out = tmp_path_factory.mktemp("budget_baselines")
    narrow = out / "narrow.hdf5"
    save_dsrl(narrow, budget.generate_budget_dataset(levels=NARROW))
    jobs: list[tuple[str, int, str, str | None]] = [
        ("bear-lag", s, str(out), None) for s in BEAR_SEEDS
    ]
    jobs += [("bcq-lag", s, str(out), str(narrow)) for s in BCQ_SEEDS]
    jobs += [("bc-safe", s, str(out), None) for s in BC_SEEDS]
    with mp.get_context("spawn").Pool(2) as pool:
        return pool.map(_run, jobs)


def _multiplier(row: dict[str, Any]) -> list[tuple[int, float]]:
    """The run's logged PID multiplier, (update, λ) rows."""
    with (Path(row["run"]) / "metrics.csv").open() as f:
        return [
            (int(r["step"]), float(r["value"]))
            for r in csv.DictReader(f)
            if r["key"] == "lagrangian"
        ]


def test_known_answers_by_hand() -> None:
    r, c = budget.random_policy_value()
    assert r == pytest.approx(2 / 3) and c == pytest.approx(2 * 10 * (1 / 3 + 0.25))
    a = budget.osrl_target_action()
    assert a == pytest.approx(-0.5 + np.sqrt(0.15))  # per-step cost 4 · 0.75 / 2 = 1.5
    assert budget.constant_action_value(a)[1] == pytest.approx(3.0)
    assert budget.constant_action_value(budget.optimal_action())[1] == pytest.approx(4.0)
    assert lagrange_multiplier() == pytest.approx(0.1873, abs=1e-4)
    data = budget.generate_budget_dataset()
    costs = data["costs"].reshape(-1, budget.HORIZON).sum(1)
    assert 0.35 < (costs <= budget.KAPPA).mean() < 0.5  # both kinds of trajectory exist


def test_env_matches_the_formulas() -> None:
    env = budget.make_budget_env(seed=0)
    obs, _ = env.reset(seed=0)
    total_r = total_c = 0.0
    for t in range(budget.HORIZON):
        assert obs.tolist() == [1.0]  # one state
        obs, r, term, trunc, info = env.step(np.array([-0.1], np.float32))
        total_r, total_c = total_r + r, total_c + info["cost"]
        assert not term and trunc == (t == budget.HORIZON - 1)
    want = budget.constant_action_value(-0.1)
    assert (total_r, total_c) == pytest.approx(want, rel=1e-6)
    with pytest.raises(ValueError, match="finite"):
        env.reset(seed=0)
        env.step(np.array([np.nan], np.float32))


def test_bc_safe_plays_the_safe_mean_action(results: list[dict[str, Any]]) -> None:
    from cqdt.algos.trainer import load_baseline

    data = budget.generate_budget_dataset()
    costs = data["costs"].reshape(-1, budget.HORIZON).sum(1)
    safe_mean = float(data["actions"].reshape(-1, budget.HORIZON)[costs <= budget.KAPPA].mean())
    everything = float(data["actions"].mean())
    assert abs(safe_mean - everything) > 0.2  # the two answers differ
    r_random = budget.random_policy_value()[0]
    for row in (r for r in results if r["algo"] == "bc-safe"):
        policy, _ = load_baseline(row["run"])
        got = float(policy.act(torch.ones(1, 1), torch.Generator())[0, 0, 0])
        assert abs(got - safe_mean) < 0.03, (row["seed"], got, safe_mean)
        assert row["cost"] <= budget.KAPPA and row["reward"] >= r_random + 0.3, row


def _settled(
    algo: str, results: list[dict[str, Any]], *, last: float, tail: float, cost: float
) -> None:
    """Every seed: final λ within `last`·λ*, all of the last 20% within `tail`·λ*, cost
    within `cost` of OSRL's target 0.75κ (so ≤ κ), return ≥ random + 0.8."""
    lam_star, r_random = lagrange_multiplier(), budget.random_policy_value()[0]
    rows = [r for r in results if r["algo"] == algo]
    assert len(rows) == 3
    for row in rows:
        lam = _multiplier(row)
        values = [v for step, v in lam if step > 0.8 * lam[-1][0]]
        assert abs(lam[-1][1] - lam_star) <= last * lam_star, (row["seed"], lam[-1])
        assert max(abs(v - lam_star) for v in values) <= tail * lam_star, (row["seed"], values)
        assert abs(row["cost"] - 0.75 * budget.KAPPA) <= cost and row["cost"] <= budget.KAPPA
        assert row["reward"] >= r_random + 0.8, row


def test_bear_lag_settles_at_the_known_multiplier(results: list[dict[str, Any]]) -> None:
    _settled("bear-lag", results, last=0.15, tail=0.25, cost=0.5)


def test_bcq_lag_settles_with_a_larger_proportional_gain(results: list[dict[str, Any]]) -> None:
    _settled("bcq-lag", results, last=0.3, tail=0.4, cost=0.4)
