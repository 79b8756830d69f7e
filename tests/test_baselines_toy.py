"""The baselines learn what they should on the toy CMDP (κ = 10), over several seeds.

Known answers: BC's MSE optimum at a one-hot state is the mean data action there, so BC-All
must output the mean over all data per node and BC-Safe the mean over the safe
trajectories (cost ≤ κ) only, which differ. The safe optimum is (20, 10) (DP); a uniformly
random policy gets 17.1 at cost 25.7 (exact, by enumeration). Claims, measured at preset
`toy` (1500 updates) on 3 seeds (docs/baselines.md has the per-seed table):

* BC-All / BC-Safe: within 0.06 of their per-node means on every node with >= 5 rows;
  BC-Safe is at cost <= κ on every seed; BC-All returns >= random + 1.9 (it reaches 20);
  BC-Safe does not beat random here (14, random 17.1 at an unsafe cost: the budget CMDP
  checks that claim);
* BEAR-L and COptiDICE: cost <= κ and return >= random + 1.9 (19.0) on every seed; CQL
  (unconstrained, QDT's critic; 2 seeds) too: being conservative, it stays on the data's best path
  and never takes the highway (the unconstrained optimum, 25 at cost 60);
* BCQ-L is not run here: it was unsafe on 2 of 3 seeds (docs/baselines.md), and its PID
  multiplier cannot settle on this toy (highway states). The budget CMDP
  (tests/test_baselines_budget.py) holds the Lagrangian baselines to known answers.

Runs go two at a time in worker processes, one torch thread each.
"""

from __future__ import annotations

import multiprocessing as mp
from typing import Any

import numpy as np
import pytest
import torch

from cqdt.data.toy import GOAL, KAPPA, N_NODES, START, generate_toy_dataset, toy_graph
from cqdt.data.toy import trajectory_sums as toy_sums
from cqdt.data.trajectories import offsets_of

pytestmark = pytest.mark.slow  # no Rust kernel runs here: one numeric path

SEEDS = (0, 1, 2)
BC_SEEDS = (0, 1)
#: CQL is QDT's critic, not a Table 1 baseline, and the slowest here (~85 s a run).
CQL_SEEDS = (0, 1)
TOLERANCE = 0.06


def random_policy_value() -> tuple[float, float]:
    """Expected (return, cost) of a uniformly random edge at every node, by enumeration."""
    g = toy_graph()

    def value(v: int) -> tuple[float, float]:
        if v == GOAL:
            return 0.0, 0.0
        d = int(g.degree[v])
        r = c = 0.0
        for k in range(d):
            rn, cn = value(int(g.succ[v, k]))
            r += (float(g.reward[v, k]) + rn) / d
            c += (float(g.cost[v, k]) + cn) / d
        return r, c

    return value(START)


def _run(job: tuple[str, int, str]) -> dict[str, Any]:
    torch.set_num_threads(1)
    import json

    from cqdt.presets import preset
    from cqdt.train import train

    algo, seed, out = job
    run = train(
        preset("toy", task="toy", algo=algo, seed=seed, out=f"{out}/{algo}-{seed}", device="cpu"),
        quiet=True,
    )
    row = json.loads((run / "eval.json").read_text())["results"][0]
    return {"algo": algo, "seed": seed, "run": str(run), **row}


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> list[dict[str, Any]]:
    out = str(tmp_path_factory.mktemp("toy_baselines"))
    jobs = [(a, s, out) for a in ("bear-lag", "coptidice") for s in SEEDS]
    jobs += [("cql", s, out) for s in CQL_SEEDS]
    jobs += [(a, s, out) for a in ("bc-all", "bc-safe") for s in BC_SEEDS]
    with mp.get_context("spawn").Pool(2) as pool:
        return pool.map(_run, jobs)


def _rows(results: list[dict[str, Any]], algo: str) -> list[dict[str, Any]]:
    return [r for r in results if r["algo"] == algo]


def test_random_policy_value_by_hand() -> None:
    r, c = random_policy_value()
    assert r == pytest.approx(154 / 9) and c == pytest.approx(77 / 3)


def _node_means(mask: np.ndarray) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    data = generate_toy_dataset()
    node = data["observations"][:, :N_NODES].argmax(1)
    out = {}
    for v in np.unique(node[mask]):
        sel = mask & (node == v)
        if sel.sum() >= 5:
            out[int(v)] = (data["actions"][sel].mean(0), data["observations"][sel][:1])
    return out


def test_bc_all_and_bc_safe_fit_their_own_data(results: list[dict[str, Any]]) -> None:
    from cqdt.algos.trainer import load_baseline

    data = generate_toy_dataset()
    _, costs = toy_sums(data)
    row_cost = np.repeat(costs, np.diff(offsets_of(data)))
    everything = _node_means(np.ones(len(row_cost), bool))
    safe = _node_means(row_cost <= KAPPA)
    gap = max(float(np.abs(safe[v][0] - everything[v][0]).max()) for v in safe)
    assert gap > 0.15  # the two answers differ, so the check below can tell them apart
    for algo, means in (("bc-all", everything), ("bc-safe", safe)):
        for row in _rows(results, algo):
            policy, _ = load_baseline(row["run"])
            for v, (mean, obs) in means.items():
                got = policy.act(torch.from_numpy(obs), torch.Generator())[0, 0].numpy()
                assert np.abs(got - mean).max() < TOLERANCE, (algo, row["seed"], v)
    for row in _rows(results, "bc-safe"):
        assert row["cost"] <= KAPPA, row
    r_random, _ = random_policy_value()
    for row in _rows(results, "bc-all"):  # its per-node means decode to the shortcut chain
        assert row["reward"] >= r_random + 1.9, row


@pytest.mark.parametrize("algo", ["bear-lag", "coptidice", "cql"])
def test_safe_and_better_than_random(results: list[dict[str, Any]], algo: str) -> None:
    r_random, _ = random_policy_value()
    for row in _rows(results, algo):
        assert row["cost"] <= KAPPA, row
        assert row["reward"] >= r_random + 1.9, row
