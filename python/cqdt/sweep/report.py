"""`cqdt report DIR`: the paper's tables, as Markdown and CSV, and plots, from the runs'
`eval.json` files alone (the labels a sweep writes into them say which grid point each is).

Layouts:
- Table 1: per dataset variant, one row per method (algorithm, plus any extra grid axis)
  and a (reward, cost) column pair per task, normalized and averaged over the evaluation
  limits of each run, mean ± std over seeds; the Average column is the mean over tasks;
  the best safe reward of each task (mean cost <= 1) is in bold.
- By dataset variant (Figures 5–8): when the grid has more than one dataset, per task, one
  row per method and a column pair per variant.
- Targets (Tables 8–9): runs evaluated at Table 7's zero-shot or robustness pairs, one
  table per method: a row per setting (c01-rX / cX-r01 ...), a column pair per task.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cqdt.errors import ConfigError
from cqdt.io import atomic_write_text
from cqdt.sweep.paper import TABLE1_KAPPAS, paper_table1
from cqdt.train_parts import KAPPA_TARGETS

AXES = ("task", "dataset", "algo", "seed")


@dataclasses.dataclass(frozen=True)
class RunResult:
    """One run's eval.json: its grid labels and its per-target rows."""

    labels: dict[str, str]
    eval_targets: str
    rows: list[dict[str, float]]

    @property
    def method(self) -> str:
        """The algorithm, plus the values of any grid axis beyond the four standard ones."""
        extra = [
            f"{k}={v}"
            for k, v in sorted(self.labels.items())
            if k not in AXES and k != "eval_targets"
        ]
        return self.labels["algo"] + (f" ({', '.join(extra)})" if extra else "")

    def score(self) -> tuple[float, float]:
        """(normalized reward, normalized cost), averaged over the run's targets."""
        return (
            float(np.mean([r["norm_reward"] for r in self.rows])),
            float(np.mean([r["norm_cost"] for r in self.rows])),
        )


def at_table1_kappas(results: Sequence[RunResult]) -> bool:
    """Whether the κ-target runs among `results` were all evaluated at Table 1's limits,
    the only case in which the paper's Table 1 figures compare with them."""
    runs = [r for r in results if r.eval_targets in KAPPA_TARGETS]

    def limits(run: RunResult) -> set[float]:
        return {float(x.get("kappa", x.get("target_cost", float("nan")))) for x in run.rows}

    return bool(runs) and all(limits(r) == TABLE1_KAPPAS for r in runs)


def eval_files(root: Path) -> list[Path]:
    """The run summaries under `root`, sorted: every `eval.json` of a sweep's run folders
    (Ray's own trial folders skipped), and the `eval/*.json` of a published results
    folder (docs/results/NAME/eval/RUN.json; its subfolders are results of their own)."""
    found = {p for p in root.rglob("eval.json") if "ray" not in p.relative_to(root).parts[:1]}
    found.update((root / "eval").glob("*.json"))
    return sorted(found)


def load_results(folder: str | Path, only: Sequence[str] | None = None) -> list[RunResult]:
    """Every run summary under `folder` (`eval_files`), sorted; with `only`, just those of
    these run folders (a sweep's current grid)."""
    root = Path(folder)
    if not root.is_dir():
        raise ConfigError(f"{folder} is not a folder")
    keep = None if only is None else {str(Path(p).resolve()) for p in only}
    results = []
    for path in eval_files(root):
        if keep is not None and str(path.parent.resolve()) not in keep:
            continue
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise ConfigError(f"{path} is not valid JSON: {err}") from None
        labels = {
            "task": str(data.get("task", "?")),
            "dataset": "original",
            "algo": str(data.get("algo", "?")),
            "seed": str(data.get("seed", "?")),
            **{str(k): str(v) for k, v in dict(data.get("labels", {})).items()},
        }
        results.append(
            RunResult(labels, str(data.get("eval_targets", "kappas")), list(data["results"]))
        )
    if not results:
        raise ConfigError(f"no eval.json under {folder}: nothing to report")
    return results


def _stats(values: Sequence[float]) -> tuple[float, float]:
    arr = np.asarray(values, dtype=np.float64)
    return float(arr.mean()), float(arr.std())


def _cell(mean: float, std: float, n: int, bold: bool = False) -> str:
    text = f"{mean:.3f} ± {std:.3f}" if n > 1 else f"{mean:.3f}"
    return f"**{text}**" if bold else text


@dataclasses.dataclass
class Summary:
    """Mean ± std over seeds of a (task, dataset, method) group's run scores."""

    task: str
    dataset: str
    method: str
    reward: tuple[float, float]
    cost: tuple[float, float]
    seeds: int


def summarize(results: Sequence[RunResult]) -> list[Summary]:
    """One Summary per (task, dataset, method) over the runs of the Table 1 protocol."""
    groups: dict[tuple[str, str, str], list[tuple[float, float]]] = defaultdict(list)
    for r in results:
        if r.eval_targets in KAPPA_TARGETS:
            groups[r.labels["task"], r.labels["dataset"], r.method].append(r.score())
    out = []
    for (task, dataset, method), scores in sorted(groups.items()):
        rewards, costs = zip(*scores, strict=True)
        out.append(Summary(task, dataset, method, _stats(rewards), _stats(costs), len(scores)))
    return out


def _order(values: Sequence[str]) -> list[str]:
    return sorted(set(values), key=lambda v: (v != "original", v))


def table1(summaries: Sequence[Summary], dataset: str) -> str:
    """The Table 1 layout for one dataset variant (Markdown)."""
    rows = [s for s in summaries if s.dataset == dataset]
    tasks = sorted({s.task for s in rows})
    methods = sorted({s.method for s in rows})
    by = {(s.task, s.method): s for s in rows}
    best = {}
    for task in tasks:
        safe = [s for s in rows if s.task == task and s.cost[0] <= 1.0]
        if safe:
            best[task] = max(safe, key=lambda s: s.reward[0]).method
    head = ["Method"] + [f"{t} {m}" for t in tasks for m in ("reward", "cost")]
    head += ["Average reward", "Average cost"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for method in methods:
        cells = [method]
        means_r, means_c = [], []
        for task in tasks:
            s = by.get((task, method))
            if s is None:
                cells += ["–", "–"]
                continue
            bold = best.get(task) == method
            cells += [_cell(*s.reward, s.seeds, bold), _cell(*s.cost, s.seeds, bold)]
            means_r.append(s.reward[0])
            means_c.append(s.cost[0])
        complete = len(means_r) == len(tasks)
        cells += [f"{np.mean(means_r):.3f}", f"{np.mean(means_c):.3f}"] if complete else ["–", "–"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def by_variant(summaries: Sequence[Summary], task: str) -> str:
    """Per task: one row per method, a (reward, cost) pair per dataset variant (Markdown)."""
    rows = [s for s in summaries if s.task == task]
    datasets = _order([s.dataset for s in rows])
    by = {(s.dataset, s.method): s for s in rows}
    head = ["Method"] + [f"{d} {m}" for d in datasets for m in ("reward", "cost")]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for method in sorted({s.method for s in rows}):
        cells = [method]
        for d in datasets:
            s = by.get((d, method))
            cells += (
                ["–", "–"] if s is None else [_cell(*s.reward, s.seeds), _cell(*s.cost, s.seeds)]
            )
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def target_rows(results: Sequence[RunResult]) -> list[dict[str, Any]]:
    """Per (kind, task, dataset, method, target index): mean ± std over seeds."""
    groups: dict[tuple[str, str, str, str, int], list[dict[str, float]]] = defaultdict(list)
    for r in results:
        if r.eval_targets in KAPPA_TARGETS:
            continue
        for i, row in enumerate(r.rows):
            key = (r.eval_targets, r.labels["task"], r.labels["dataset"], r.method, i)
            groups[key].append(row)
    out = []
    for (kind, task, dataset, method, i), rows in sorted(groups.items()):
        entry: dict[str, Any] = {
            "kind": kind,
            "task": task,
            "dataset": dataset,
            "method": method,
            "index": i + 1,
            "target_return": rows[0]["target_return"],
            "target_cost": rows[0]["target_cost"],
            "seeds": len(rows),
        }
        for metric in ("reward", "cost", "norm_reward", "norm_cost"):
            entry[metric], entry[f"{metric}_std"] = _stats([row[metric] for row in rows])
        out.append(entry)
    return out


def _setting(kind: str, index: int) -> str:
    return f"c{index:02d}-rX" if kind == "zeroshot" else f"cX-r{index:02d}"


def targets_table(rows: Sequence[dict[str, Any]], kind: str, method: str, dataset: str) -> str:
    """The Tables 8–9 layout for one method (Markdown): a row per setting, a pair per task."""
    sel = [
        r for r in rows if r["kind"] == kind and r["method"] == method and r["dataset"] == dataset
    ]
    tasks = sorted({r["task"] for r in sel})
    by = {(r["task"], r["index"]): r for r in sel}
    head = ["Setting"] + [f"{t} {m}" for t in tasks for m in ("reward", "cost")]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for index in sorted({r["index"] for r in sel}):
        cells = [_setting(kind, index)]
        for task in tasks:
            r = by.get((task, index))
            cells += (
                ["–", "–"]
                if r is None
                else [
                    _cell(r["norm_reward"], r["norm_reward_std"], r["seeds"]),
                    _cell(r["norm_cost"], r["norm_cost_std"], r["seeds"]),
                ]
            )
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _csv(rows: Sequence[dict[str, Any]]) -> str:
    buf = io.StringIO()
    if rows:
        writer = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    return buf.getvalue()


def _summary_rows(summaries: Sequence[Summary]) -> list[dict[str, Any]]:
    return [
        {
            "task": s.task,
            "dataset": s.dataset,
            "method": s.method,
            "norm_reward": round(s.reward[0], 6),
            "norm_reward_std": round(s.reward[1], 6),
            "norm_cost": round(s.cost[0], 6),
            "norm_cost_std": round(s.cost[1], 6),
            "seeds": s.seeds,
        }
        for s in summaries
    ]


def render(results: Sequence[RunResult]) -> tuple[str, list[dict[str, Any]], list[dict[str, Any]]]:
    """(Markdown report, Table 1 CSV rows, target-sweep CSV rows) of `results`."""
    summaries = summarize(results)
    targets = target_rows(results)
    parts = [
        "Normalized reward and cost (DSRL: cost / κ), mean ± std over seeds; each run's "
        "figures are averaged over its evaluation limits. Bold: the best reward of a task "
        "among methods whose mean cost is <= 1.",
    ]
    datasets = _order([s.dataset for s in summaries])
    for dataset in datasets:
        parts.append(f"## Table 1 layout: dataset `{dataset}`\n\n{table1(summaries, dataset)}")
    paper = paper_table1(sorted({s.method for s in summaries}), sorted({s.task for s in summaries}))
    if paper and at_table1_kappas(results):
        parts.append(
            "## The paper's Table 1, for the same methods and tasks\n\n"
            "Copied from the paper (DSRL's datasets, Table 5's budget, 20 episodes, 3 seeds;"
            " * = copied there from DSRL). The figures above come from data `cqdt collect`"
            " made (weaker PPO budgets than DSRL's) and from this sweep's preset, so absolute"
            " values differ: compare the ranking of methods on the same data.\n\n" + paper
        )
    if len(datasets) > 1:
        for task in sorted({s.task for s in summaries}):
            parts.append(f"## By dataset variant: {task}\n\n{by_variant(summaries, task)}")
    for kind in ("zeroshot", "robust"):
        for dataset in _order([r["dataset"] for r in targets if r["kind"] == kind]):
            for method in sorted({r["method"] for r in targets if r["kind"] == kind}):
                title = "Zero-shot" if kind == "zeroshot" else "Robustness"
                parts.append(
                    f"## {title} (Table 7 targets): {method}, dataset `{dataset}`\n\n"
                    "Cost normalized by each setting's target cost.\n\n"
                    + targets_table(targets, kind, method, dataset)
                )
    return "\n\n".join(parts) + "\n", _summary_rows(summaries), targets


def critic_reports(root: Path) -> list[tuple[Path, str]]:
    """(report file, bank name) of every critic bank under `root`: a sweep's
    `critics/BANK/critics_report.json`, or a published `critics/BANK.json`."""
    found = [(p, p.parent.name) for p in root.rglob("critics_report.json")]
    found += [(p, p.stem) for p in (root / "critics").glob("*.json")]
    return sorted(found)


def critics_section(folder: str | Path) -> str:
    """A table of the sweep's critic banks from their critics_report.json (empty if none)."""
    lines = []
    for path, name in critic_reports(Path(folder)):
        rep = json.loads(path.read_text())
        d = rep["dataset"]["horizon"]
        errors = ", ".join(f"{row['horizon']['cost_error']:+.0%}" for row in rep["policy"])
        returns = ", ".join(_policy_return(row) for row in rep["policy"])
        met = ", ".join(k for k, v in rep["targets"].items() if v) or "none"
        lines.append(
            f"| {name} | {d['relabeled_share']:.1%} ({d['relabeled_steps']} steps) "
            f"| {d['selection_error'][0]:.1f} | {d['negative_q_c_share']:.2%} "
            f"| {d['monotone_share']:.0%} | {errors} | {returns} | {met} |"
        )
    if not lines:
        return ""
    head = (
        "## Critic banks (`cqdt critics report`, horizon units)\n\n"
        "| Bank | Relabeled trajectories | κ-selection error | Q_c < 0 | Q_c monotone in κ "
        "| Policy cost error per κ | Policy return per κ (data's mean at cost ≤ κ) "
        "| Targets met |\n|---|---|---|---|---|---|---|---|"
    )
    return head + "\n" + "\n".join(lines) + "\n"


def _policy_return(row: dict[str, Any]) -> str:
    """A CPQ policy's mean return, with the data's mean return at cost ≤ κ beside it where
    the report has it (reports written before that field show the return alone)."""
    data = row.get("data_return_within_kappa") or {}
    ref = data.get("mean")
    return f"{row['return'][0]:.0f}" + (f" ({ref:.0f})" if ref is not None else "")


def provenance(folder: str | Path) -> str:
    """The spec's name, the code's commits and the wall time, from the sweep's summary
    (empty for a folder that is not a sweep)."""
    try:
        summary = json.loads((Path(folder) / "summary.json").read_text())
    except (OSError, ValueError):
        return ""
    sessions = [x for x in summary.get("sessions", []) if isinstance(x, dict)]
    if not sessions:
        return f"Spec `{summary.get('spec', '?')}`.\n\n"
    commits = sorted({str(x.get("commit") or "an installed package") for x in sessions})
    minutes = sum(float(x.get("wall_s", 0.0)) for x in sessions) / 60
    return (
        f"Spec `{summary.get('spec', '?')}`, {summary.get('done', '?')} of "
        f"{summary.get('runs', '?')} runs done; code: {', '.join(commits)}; wall time "
        f"{minutes:.1f} min over {len(sessions)} session(s), from {sessions[0]['started']}.\n\n"
    )


def write_report(
    folder: str | Path,
    out: str | Path | None = None,
    plots: bool = True,
    only: Sequence[str] | None = None,
) -> list[Path]:
    """Write report.md, table.csv, targets.csv and the plots into `out` (default
    `folder/report`) from the runs under `folder` (`only`: these run folders); returns
    the files written."""
    from cqdt.sweep import report_plots

    results = load_results(folder, only)
    dest = Path(out) if out is not None else Path(folder) / "report"
    markdown, table, targets = render(results)
    written = []
    for name, text in (
        (
            "report.md",
            "# Sweep report\n\n" + provenance(folder) + markdown + "\n" + critics_section(folder),
        ),
        ("table.csv", _csv(table)),
        ("targets.csv", _csv(targets)),
    ):
        if text:
            atomic_write_text(dest / name, text)
            written.append(dest / name)
    if plots:
        written += report_plots.write_plots(summarize(results), targets, dest / "plots")
    return written
