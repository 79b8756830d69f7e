"""CarCircle (pybullet) smoke: a short CDT run on the packaged dataset, evaluated in the env.

Preset `cpu-small`, 600 updates (about 30 s on one core). The evaluated cost must respond
to the target cost on the trained model (higher target cost -> not lower cost over the
sweep), and every normalized metric must be finite.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

from cqdt.data.tasks import get_task
from cqdt.evaluate import evaluate_targets
from cqdt.presets import preset
from cqdt.train import load_policy, train

pytestmark = pytest.mark.numeric  # kernel/learning: run again on the portable path

SWEEP = (0.0, 50.0, 100.0)


@pytest.mark.slow
def test_short_cdt_run_evaluates_in_pybullet_and_cost_follows_target(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    cfg = preset(
        "cpu-small",
        task="CarCircle",
        algo="cdt",
        update_steps=600,
        checkpoint_every=300,
        eval_episodes=2,
        eval_envs=2,
        device="cpu",
        out=str(tmp_path / "run"),
    )
    run = train(cfg, quiet=True)
    report = json.loads((run / "eval.json").read_text())
    assert report["preset"] == "cpu-small" and report["step"] == 600
    from cqdt.runtime import numeric_path

    assert report["numeric_path"] == numeric_path()  # results say which rounding made them
    assert [r["kappa"] for r in report["results"]] == [10.0, 20.0, 40.0]
    for row in report["results"]:
        assert all(math.isfinite(row[k]) for k in ("norm_reward", "norm_cost", "reward"))
        assert row["length"] == 300.0
    model, _ = load_policy(run)
    rows = evaluate_targets(
        model, get_task("CarCircle"), [(500.0, c) for c in SWEEP], episodes=4, num_envs=4, seed=7
    )
    costs = [r["cost"] for r in rows]
    # 4 episodes per target: allow 5 cost units of noise between neighbours
    assert costs[-1] > costs[0] and all(
        b >= a - 5.0 for a, b in zip(costs, costs[1:], strict=False)
    ), costs
