"""docs/RESULTS.md is generated (`cqdt report docs/results/index.toml`): its tables against
hand-computed figures on a small published folder, its refusals, and the committed file
against a fresh rendering of the committed results, so no figure in it drifts from the
eval.json files it came from."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cqdt.errors import ConfigError
from cqdt.sweep.book import render_book, write_book

ROOT = Path(__file__).resolve().parents[1]


def _run(folder: Path, name: str, labels: dict[str, str], rows: list[tuple[float, ...]]) -> None:
    """A published run summary, eval/NAME.json; rows are (target R, target C, reward, cost,
    norm reward, norm cost)."""
    (folder / "eval").mkdir(parents=True, exist_ok=True)
    kind = labels.get("eval_targets", "kappas")
    results = [
        dict(
            zip(
                ("target_return", "target_cost", "reward", "cost", "norm_reward", "norm_cost"),
                r,
                strict=True,
            )
        )
        for r in rows
    ]
    payload = {"task": labels["task"], "algo": labels["algo"], "seed": int(labels["seed"])}
    payload.update(labels=labels, eval_targets=kind, results=results)
    (folder / "eval" / f"{name}.json").write_text(json.dumps(payload))


def _book(tmp_path: Path, notes: str, extra: str = "") -> Path:
    (tmp_path / "intro.md").write_text("# Results\n\nIntro.\n")
    (tmp_path / "exp" / "notes.md").parent.mkdir(exist_ok=True)
    (tmp_path / "exp" / "notes.md").write_text(notes)
    index = tmp_path / "index.toml"
    index.write_text(
        'out = "OUT.md"\nintro = "intro.md"\n[[section]]\ntitle = "An experiment"\n'
        f'folder = "exp"\n{extra}'
    )
    return index


def _labels(algo: str, seed: int, **more: str) -> dict[str, str]:
    return {"task": "CarCircle", "dataset": "original", "algo": algo, "seed": str(seed), **more}


def test_seed_table_against_hand_computed_figures(tmp_path: Path) -> None:
    exp = tmp_path / "exp"

    # cdt: per-run means (0.5, 0.6) and (0.7, 1.0) -> 0.600 ± 0.100 / 0.80 ± 0.20, safe;
    # every run at Table 1's κ = 10 / 20 / 40, so the paper's figures sit beside them
    def at_limits(*cells: tuple[float, float]) -> list[tuple[float, ...]]:
        return [(1, k, 0, 0, r, c) for k, (r, c) in zip((10, 20, 40), cells, strict=True)]

    _run(exp, "a", _labels("cdt", 0), at_limits((0.4, 0.5), (0.6, 0.7), (0.5, 0.6)))
    _run(exp, "b", _labels("cdt", 1), at_limits((0.6, 0.9), (0.8, 1.1), (0.7, 1.0)))
    _run(exp, "c", _labels("cqdt", 1), at_limits(*[(0.9, 1.5)] * 3))  # seed 0 missing; unsafe
    _run(exp, "d", _labels("bc-all", 0), at_limits(*[(0.1, 0.2)] * 3))  # not in the paper
    index = _book(tmp_path, "Before.\n\n<!-- tables -->\n\nAfter.\n", 'provenance = "by hand"\n')
    out, text = render_book(index)
    assert out == tmp_path / "OUT.md"
    assert text.index("Before.") < text.index("| method |") < text.index("After.")
    assert "## An experiment\n\n_by hand_\n\n" in text
    assert "| method | seed 0 | seed 1 | mean ± std (reward / cost) | the paper's |" in text
    assert (
        "| cdt | 0.500 / 0.60 | 0.700 / 1.00 | **0.600 ± 0.100 / 0.80 ± 0.20** | 0.750 / 0.95 |"
        in text
    )
    assert "| cqdt | – | 0.900 / 1.50 | 0.900 ± 0.000 / 1.50 ± 0.00 | 0.767 / 0.90 |" in text
    assert "| bc-all | 0.100 / 0.20 | – | 0.100 ± 0.000 / 0.20 ± 0.00 | — |" in text
    assert write_book(index) == out and out.read_text() == text


def test_variants_and_zero_shot_curves(tmp_path: Path) -> None:
    exp = tmp_path / "exp"
    _run(exp, "o", _labels("cdt", 0), [(1, 10, 0, 0, 0.5, 0.5)])
    _run(exp, "s", _labels("cdt", 0, dataset="sparse-10"), [(1, 10, 0, 0, 0.3, 0.2)])
    zs = _labels("cqdt", 2, eval_targets="zeroshot")
    _run(exp, "z", zs, [(600, 0, 394.4, 16.5, 0.5, 16.5), (600, 20, 402.0, 21.46, 0.6, 1.07)])
    text = render_book(_book(tmp_path, "Notes without a marker.\n"))[1]
    assert text.index("Notes without a marker.") < text.index("**CarCircle, dataset `original`**")
    assert "**CarCircle, dataset `sparse-10`**" in text  # no paper column off the original
    assert "| cdt | 0.300 / 0.20 | **0.300 ± 0.000 / 0.20 ± 0.00** |\n" in text
    assert "**CarCircle, by dataset variant**" in text
    assert "| method | seed | C* = 0 | C* = 20 |" in text
    assert "| cqdt | 2 | 394 / 16.5 | 402 / 21.5 |" in text


def test_a_folder_without_runs_is_its_notes(tmp_path: Path) -> None:
    text = render_book(_book(tmp_path, "Only prose and a benchmark's table.\n"))[1]
    assert text.endswith("## An experiment\n\nOnly prose and a benchmark's table.\n")
    assert text.splitlines()[1] == "# Results"


@pytest.mark.parametrize(
    ("notes", "extra", "runs", "match"),
    [
        ("<!-- tables -->\n", "", False, "holds no run summaries"),
        ("x\n", "colour = 1\n", False, "takes only"),
        ("x\n", "", "duplicate", "two runs of cdt on CarCircle"),
    ],
)
def test_refusals_name_the_problem(
    tmp_path: Path, notes: str, extra: str, runs: object, match: str
) -> None:
    if runs == "duplicate":
        for name in ("a", "b"):
            _run(tmp_path / "exp", name, _labels("cdt", 0), [(1, 10, 0, 0, 0.5, 0.5)])
    with pytest.raises(ConfigError, match=match):
        render_book(_book(tmp_path, notes, extra))


def test_missing_notes_and_bad_index_are_refused(tmp_path: Path) -> None:
    index = _book(tmp_path, "x\n")
    (tmp_path / "exp" / "notes.md").unlink()
    with pytest.raises(ConfigError, match="notes.md: missing"):
        render_book(index)
    index.write_text('out = "x.md"\nsections = []\n')
    with pytest.raises(ConfigError, match="unknown keys"):
        render_book(index)


def test_committed_results_md_is_the_rendering_of_the_committed_results() -> None:
    out, text = render_book(ROOT / "docs" / "results" / "index.toml")
    assert out == ROOT / "docs" / "RESULTS.md"
    assert out.read_text() == text, (
        "docs/RESULTS.md is stale: run `cqdt report docs/results/index.toml`"
    )
