"""`cqdt quickstart` end to end on its toy part (tiny budget), and its report lines."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from cqdt.commands import quickstart


def test_relabel_report_names_what_the_data_path_did() -> None:
    results = {
        "toy": {
            "task": "Toy",
            "algos": {
                "cqdt": {
                    "relabel": {
                        "steps": 1500,
                        "relabeled_steps": 42,
                        "relabeled_trajectories": 17,
                        "trajectories_out": 660,
                        "pf_method": "paper",
                        "augmented": 60,
                    }
                },
                "cdt": {"relabel": {"steps": 1500, "pf_method": "osrl", "trajectories_out": 308}},
            },
        }
    }
    lines = quickstart.format_relabel(results).splitlines()
    assert lines[0] == (
        "Toy CQDT: 42 of 1500 steps relabeled in 17 trajectories; "
        "660 trajectories after paper augmentation (60 augmented)"
    )
    assert lines[1].startswith("Toy CDT: 0 of 1500 steps relabeled")


@pytest.mark.slow
def test_quickstart_toy_part_runs_and_writes_its_outputs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    parser = argparse.ArgumentParser()
    quickstart.add_arguments(parser)
    args = parser.parse_args(
        ["--out", str(tmp_path), "--parts", "toy", "--steps", "30", "--device", "cpu"]
    )
    args.quiet = True
    assert quickstart.main(args) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    algos = results["toy"]["algos"]
    assert set(algos) == {"cqdt", "cdt"}
    for res in algos.values():
        (row,) = res["kappa_results"]
        assert row["kappa"] == 10.0 and row["reward"] == row["reward"]  # finite
    assert algos["cqdt"]["relabel"]["mode"] == "joint"
    assert algos["cdt"]["relabel"]["mode"] == "none"
    assert algos["cqdt"]["relabel"]["relabeled_steps"] > 0  # the toy critics do relabel
    out = capsys.readouterr().out
    assert "Toy CQDT:" in out and "normalized cost" in out
    assert (tmp_path / "toy_reward_cost_vs_target.png").stat().st_size > 0
    assert (tmp_path / "toy_learning_curves.png").stat().st_size > 0
