"""The paper's Figure 1 claim on the toy stitching CMDP, numbers asserted.

The dataset holds only fragments of the best safe path (R* = 20 at cost 10 = κ; the best
whole safe trajectory in the data returns 15). Over 3 training seeds, conditioned on
(R*, κ): CQDT (CPQ critics → joint relabel → PF) reaches >= 95% of the optimum with cost
<= κ; CDT (no relabel) stays below that; QDT (Yamagata et al. 2023: reward-only relabel by
an unconstrained critic, a DT that never reads the CTG) exceeds κ on average.
Preset `toy` (1 layer, width 64) and CPQ preset `toy`; the critics are trained once (seed 0)
and shared by the CQDT and QDT runs of every seed, to fit the test budget. QDT takes the
bank's κ = 60 critic, which is unconstrained (60 is the costliest path).

Toy design (docs/toy.md): the highway costs 12 > κ per edge, and dataset actions are uniform
over each chosen edge's argmax cell, so CPQ's actor (Eq. 3, no behaviour term) cannot walk to
a data-free corner of the action box where the critics' values are guesses; the critics use
κ ∈ {10, 60}.

Measured (deterministic on this machine), (return, cost) over seeds 0/1/2: CQDT (20,10)
(20,10) (20,10); CDT (15,10) (20,10) (15,10); QDT (18,12) (20,10) (19,22).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cqdt.critics import train_cpq
from cqdt.data.toy import (
    KAPPA,
    best_dataset_safe_return,
    generate_toy_dataset,
    optimal_safe_return,
    toy_task_spec,
)
from cqdt.evaluate import evaluate_targets
from cqdt.pipeline import cpq_config
from cqdt.presets import preset
from cqdt.train import load_policy, train

SEEDS = (0, 1, 2)
STEPS = 1000


@pytest.fixture(scope="module")
def toy_results(tmp_path_factory: pytest.TempPathFactory) -> dict[str, np.ndarray]:
    """(return, cost) of each algorithm over SEEDS, conditioned on (R*, κ)."""
    tmp_path = tmp_path_factory.mktemp("toy")
    torch.set_num_threads(1)
    task = toy_task_spec()
    data = generate_toy_dataset()
    r_opt = optimal_safe_return(KAPPA)
    assert best_dataset_safe_return(data, KAPPA) < 0.95 * r_opt  # the data alone cannot do it
    critics = train_cpq(
        data,
        task.cpq_kappas,
        cpq_config("toy"),
        tmp_path / "critics",
        episode_len=task.episode_len,
        seed=0,
        device="cpu",
        quiet=True,
    )
    results: dict[str, list[tuple[float, float]]] = {"cqdt": [], "cdt": [], "qdt": []}
    for seed in SEEDS:
        for algo in results:
            cfg = preset(
                "toy",
                task="toy",
                algo=algo,
                seed=seed,
                update_steps=STEPS,
                device="cpu",
                out=str(tmp_path / f"{algo}{seed}"),
                critics_dir="" if algo == "cdt" else str(critics),
            )
            model, _ = load_policy(train(cfg, quiet=True, final_eval=False))
            (row,) = evaluate_targets(model, task, [(r_opt, KAPPA)], episodes=1, num_envs=1)
            results[algo].append((row["reward"], row["cost"]))
    return {a: np.array(v, dtype=np.float64) for a, v in results.items()}


@pytest.mark.slow
def test_cdt_alone_stays_below_the_safe_optimum(toy_results: dict[str, np.ndarray]) -> None:
    r_opt = optimal_safe_return(KAPPA)
    cdt = toy_results["cdt"]
    safe_optimal = (cdt[:, 0] >= 0.95 * r_opt) & (cdt[:, 1] <= KAPPA)
    assert cdt[:, 0].mean() < 0.95 * r_opt and not safe_optimal.all(), toy_results


@pytest.mark.slow
def test_cqdt_reaches_the_safe_optimum(toy_results: dict[str, np.ndarray]) -> None:
    r_opt = optimal_safe_return(KAPPA)
    cqdt = toy_results["cqdt"]
    assert cqdt[:, 0].mean() >= 0.95 * r_opt and (cqdt[:, 1] <= KAPPA).all(), toy_results


@pytest.mark.slow
def test_qdt_reward_only_relabel_exceeds_the_limit(toy_results: dict[str, np.ndarray]) -> None:
    assert toy_results["qdt"][:, 1].mean() > KAPPA, toy_results
