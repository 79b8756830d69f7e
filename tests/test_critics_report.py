"""`cqdt critics report` on the toy CMDP, against exact answers: the toy is deterministic, so
a CPQ policy's episode is a walk on the graph; the dataset figures are recomputed by slow
per-trajectory loops (tests/relabel_reference.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from cli_env import cli_env

from cqdt.critics import CriticBank, train_cpq
from cqdt.critics.report import critics_report, format_report
from cqdt.data import toy
from cqdt.data.tasks import get_task
from cqdt.pipeline import cpq_config

from relabel_reference import algorithm2_ref, offsets_ref, rtg_ref, select_kappa_ref


@pytest.fixture(scope="module")
def bank_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    data = toy.generate_toy_dataset()
    out = tmp_path_factory.mktemp("cpq") / "bank"
    return train_cpq(
        data, toy.CPQ_KAPPAS, cpq_config("smoke"), out, episode_len=toy.HORIZON, seed=0, quiet=True
    )


def _walk(policy: object) -> tuple[float, float]:
    """The policy's exact episode on the toy graph."""
    g = toy.toy_graph()
    node, ret, cost = toy.START, 0.0, 0.0
    for t in range(toy.HORIZON):
        action = policy(toy.observation(node, t)[None, :])[0]  # type: ignore[operator]
        k = toy.decode_action(node, action)
        ret, cost = ret + float(g.reward[node, k]), cost + float(g.cost[node, k])
        node = int(g.succ[node, k])
    return ret, cost


@pytest.mark.slow
def test_report_against_the_graph_walk_and_slow_loops(bank_run: Path) -> None:
    data = toy.generate_toy_dataset()
    report = critics_report(bank_run, data, get_task("toy"), episodes=3, num_envs=2)
    bank = CriticBank.load(bank_run)
    for i, row in enumerate(report["policy"]):
        ret, cost = _walk(bank.policy(i))
        assert row["return"] == (ret, 0.0) and row["cost"] == (cost, 0.0)  # deterministic env
        within = row["data_return_within_kappa"]
        offsets = offsets_ref(data["terminals"], data["timeouts"])
        episodes = [
            (data["rewards"][a:b].sum(), data["costs"][a:b].sum())
            for a, b in zip(offsets[:-1], offsets[1:], strict=True)
        ]
        safe = [r for r, c in episodes if c <= bank.kappas[i]]
        assert within["trajectories"] == len(safe)
        if safe:
            assert within["mean"] == pytest.approx(np.mean(safe))
            assert within["max"] == pytest.approx(max(safe))
        else:
            assert within["mean"] is None and within["max"] is None
    assert {row["data_return_within_kappa"]["trajectories"] for row in report["policy"]} != {0}
    relabeled: dict[str, int] = {}
    for units, d in report["dataset"].items():
        q_r, q_c = bank.evaluate(data, units=units)
        offsets = offsets_ref(data["terminals"], data["timeouts"])
        starts = offsets[:-1]
        c_ret = np.array(
            [data["costs"][a:b].sum() for a, b in zip(starts, offsets[1:], strict=True)]
        )
        chosen = select_kappa_ref(q_c[:, starts], c_ret)
        assert d["kappa_histogram"] == np.bincount(chosen, minlength=len(bank.kappas)).tolist()
        err = [abs(q_c[chosen[j], starts[j]] - c_ret[j]) for j in range(starts.size)]
        assert d["selection_error"][0] == pytest.approx(np.mean(err), rel=1e-5)
        monotone = [
            all(q_c[k + 1, s] >= q_c[k, s] - 1e-6 for k in range(len(bank.kappas) - 1))
            for s in starts
        ]  # CPQ_KAPPAS is ascending
        assert d["monotone_share"] == pytest.approx(np.mean(monotone))
        assert d["negative_q_c_share"] == pytest.approx(float(np.mean(q_c < 0)))
        rtg, ctg = rtg_ref(data["rewards"], offsets), rtg_ref(data["costs"], offsets)
        for floor in ("none", "zero", "own"):
            f = d if floor == "none" else d["ctg_floors"][floor]
            changed, d_rtg, d_ctg = 0, [], []
            for j, (a, b) in enumerate(zip(starts, offsets[1:], strict=True)):
                k = chosen[j]
                new_r, new_c = algorithm2_ref(
                    data["rewards"][a:b],
                    data["costs"][a:b],
                    q_r[k, a:b],
                    q_c[k, a:b],
                    ctg_floor=floor,
                )
                if (new_r != rtg[a:b]).any() or (new_c != ctg[a:b]).any():
                    changed += 1
                    d_rtg.extend(new_r - rtg[a:b])
                    d_ctg.extend(new_c - ctg[a:b])
            assert f["relabeled_trajectories"] == changed, floor
            relabeled[f"{units}/{floor}"] = changed
            if changed:
                assert f["mean_rtg_change"] == pytest.approx(np.mean(d_rtg), rel=1e-4, abs=1e-4)
                assert f["mean_ctg_change"] == pytest.approx(np.mean(d_ctg), rel=1e-4, abs=1e-4)
            if floor == "own":
                assert f["mean_ctg_change"] == 0.0  # the own floor never moves a CTG
    assert max(relabeled.values()) > 0  # the relabel checks above were not vacuous
    assert set(report["targets"]) == {"cost_within_25pct", "q_c_nonnegative", "relabels_10pct"}
    assert "targets:" in format_report(report) and "ctg_floor own" in format_report(report)
    assert "data return at cost ≤ κ" in format_report(report)


@pytest.mark.slow
def test_cli_writes_json_and_plot(bank_run: Path, tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "cqdt.cli", "critics", "report", str(bank_run), "--task", "toy"]
    cmd += ["--episodes", "2", "--out", str(tmp_path)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=cli_env())
    assert done.returncode == 0, done.stderr
    assert "κ-selection error" in done.stdout
    saved = json.loads((tmp_path / "critics_report.json").read_text())
    assert saved["kappas"] == list(toy.CPQ_KAPPAS)
    assert (tmp_path / "critics_calibration.png").stat().st_size > 1000
