"""`cqdt report docs/results/index.toml`: docs/RESULTS.md, generated from the published
results folders, so that no figure in it is typed by hand.

The index lists the sections in order:

```toml
out = "../RESULTS.md"                # relative to the index
intro = "intro.md"                   # prose before the first section
[[section]]
title = "Table 1 on full-size CarCircle, 3 seeds, `cpu-small`"
folder = "table1_carcircle"          # eval/*.json, critics/*.json, summary.json, notes.md
provenance = "commit 40c672e, ..."   # only where the folder has no summary.json
tables = false                       # notes only (runs not labelled by a sweep)
```

A section is its folder's `notes.md` (commands, data, what the figures show), with the
generated tables in place of its `<!-- tables -->` line: per task and dataset variant one
row per method with every seed, the mean ± std and the paper's figure; the variants side
by side; the zero-shot / robustness targets; the critic banks. A folder without run
summaries (a benchmark's output) is its notes alone.
"""

from __future__ import annotations

import os
import tomllib
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from cqdt.errors import ConfigError
from cqdt.io import atomic_write_text
from cqdt.sweep.paper import TABLE1, TASKS
from cqdt.sweep.report import (
    RunResult,
    _order,
    _stats,
    at_table1_kappas,
    by_variant,
    critics_section,
    eval_files,
    load_results,
    provenance,
    summarize,
    target_rows,
    targets_table,
)
from cqdt.train_parts import KAPPA_TARGETS

MARKER = "<!-- tables -->"
SECTION_KEYS = frozenset({"title", "folder", "provenance", "tables"})
INDEX_KEYS = frozenset({"out", "intro", "section"})


def seed_table(results: Sequence[RunResult], task: str, dataset: str) -> str:
    """One row per method of `task` on `dataset` (Markdown): each seed's normalized
    (reward / cost) averaged over its limits, the mean ± std, and the paper's figure (on
    the original data at Table 1's limits only). Bold: the best mean reward among methods
    of mean cost <= 1."""
    scores: dict[str, dict[str, tuple[float, float]]] = defaultdict(dict)
    included = []
    for r in results:
        if r.eval_targets in KAPPA_TARGETS and (r.labels["task"], r.labels["dataset"]) == (
            task,
            dataset,
        ):
            included.append(r)
            if r.labels["seed"] in scores[r.method]:
                raise ConfigError(
                    f"two runs of {r.method} on {task} ({dataset}) with seed "
                    f"{r.labels['seed']}: label the axis that tells them apart"
                )
            scores[r.method][r.labels["seed"]] = r.score()
    seeds = sorted({s for by_seed in scores.values() for s in by_seed}, key=_seed_key)
    stats = {  # method -> ((reward mean, std), (cost mean, std)) over its seeds
        m: tuple(_stats(v) for v in zip(*by_seed.values(), strict=True))
        for m, by_seed in scores.items()
    }
    safe = [m for m, (_, cost) in stats.items() if cost[0] <= 1.0]
    best = max(safe, key=lambda m: stats[m][0][0]) if safe else None
    paper = dataset == "original" and task in TASKS and at_table1_kappas(included)
    head = ["method", *(f"seed {s}" for s in seeds), "mean ± std (reward / cost)"]
    head += ["the paper's"] if paper else []
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for method in sorted(scores):
        by_seed = scores[method]
        cells = [method]
        cells += [_pair(*by_seed[s]) if s in by_seed else "–" for s in seeds]
        (r_mean, r_std), (c_mean, c_std) = stats[method]
        mean = f"{r_mean:.3f} ± {r_std:.3f} / {c_mean:.2f} ± {c_std:.2f}"
        cells.append(f"**{mean}**" if method == best else mean)
        if paper:
            row = TABLE1.get(method)
            cells.append("—" if row is None else _pair(*row[1][TASKS.index(task)]))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def target_seed_table(results: Sequence[RunResult], kind: str, task: str, dataset: str) -> str:
    """The zero-shot (or robustness) curves of `task` on `dataset`, per run (Markdown): a
    row per (method, seed), a column per target, cells the episode (return / cost)."""
    runs = [
        r
        for r in results
        if r.eval_targets == kind and (r.labels["task"], r.labels["dataset"]) == (task, dataset)
    ]
    axis = "target_cost" if kind == "zeroshot" else "target_return"
    columns = sorted({row[axis] for r in runs for row in r.rows})
    name = "C*" if kind == "zeroshot" else "R*"
    head = ["method", "seed", *(f"{name} = {c:g}" for c in columns)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in sorted(runs, key=lambda r: (r.method, _seed_key(r.labels["seed"]))):
        by = {row[axis]: row for row in r.rows}
        cells = [r.method, r.labels["seed"]]
        cells += [
            f"{by[c]['reward']:.0f} / {by[c]['cost']:.1f}" if c in by else "–" for c in columns
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _seed_key(seed: str) -> tuple[int, str]:
    return (int(seed), "") if seed.isdigit() else (1 << 30, seed)


def _pair(reward: float, cost: float) -> str:
    return f"{reward:.3f} / {cost:.2f}"


def tables(folder: Path) -> str:
    """The generated tables of one results folder (Markdown; empty without run summaries)."""
    if not eval_files(folder):
        return ""
    results = load_results(folder)
    parts = []
    kappa_runs = [r for r in results if r.eval_targets in KAPPA_TARGETS]
    keys = sorted({(r.labels["task"], r.labels["dataset"]) for r in kappa_runs})
    datasets = _order([d for _, d in keys])
    summaries = summarize(results)
    for task in sorted({t for t, _ in keys}):
        for dataset in [d for d in datasets if (task, d) in keys]:
            title = f"{task}, dataset `{dataset}`" if len(datasets) > 1 else task
            parts.append(f"**{title}** (normalized reward / cost, averaged over κ):\n\n")
            parts[-1] += seed_table(results, task, dataset)
        if len(datasets) > 1:
            parts.append(
                f"**{task}, by dataset variant** (mean ± std over seeds):\n\n"
                + by_variant(summaries, task)
            )
    targets = target_rows(results)
    for kind, name in (("zeroshot", "Zero-shot"), ("robust", "Robustness")):
        for task, dataset in sorted(
            {(r["task"], r["dataset"]) for r in targets if r["kind"] == kind}
        ):
            parts.append(
                f"**{name} on {task}, dataset `{dataset}`: each run's episode** (return /"
                " cost per target):\n\n" + target_seed_table(results, kind, task, dataset)
            )
        for dataset in _order([r["dataset"] for r in targets if r["kind"] == kind]):
            for method in sorted({r["method"] for r in targets if r["kind"] == kind}):
                parts.append(
                    f"**{name} (Table 7's targets): {method}, dataset `{dataset}`** (cost "
                    "normalized by each setting's target cost):\n\n"
                    + targets_table(targets, kind, method, dataset)
                )
    critics = critics_section(folder)
    if critics:
        parts.append(critics.replace("## Critic banks", "**Critic banks**", 1).rstrip())
    return "\n\n".join(parts)


def _section(root: Path, entry: dict[str, Any]) -> str:
    unknown = set(entry) - SECTION_KEYS
    if unknown or "title" not in entry or "folder" not in entry:
        raise ConfigError(
            f"{root / 'index.toml'}: a [[section]] needs title and folder, and takes only "
            f"{sorted(SECTION_KEYS)}; got {sorted(entry)}"
        )
    folder = root / str(entry["folder"])
    notes_path = folder / "notes.md"
    if not notes_path.is_file():
        raise ConfigError(f"{notes_path}: missing (every results folder has its notes)")
    notes = notes_path.read_text().strip()
    generated = tables(folder) if entry.get("tables", True) else ""
    if MARKER in notes:
        if not generated:
            raise ConfigError(f"{notes_path}: has {MARKER} but {folder} holds no run summaries")
        notes = notes.replace(MARKER, generated, 1)
    elif generated:
        notes += "\n\n" + generated
    made = provenance(folder).strip() or str(entry.get("provenance", "")).strip()
    head = f"## {entry['title']}\n\n"
    return head + (f"_{made}_\n\n" if made else "") + notes + "\n"


def render_book(index: str | Path) -> tuple[Path, str]:
    """(where to write, the Markdown) of the results index `index`."""
    path = Path(index)
    try:
        spec = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise ConfigError(f"{path}: cannot read the results index: {err}") from None
    unknown = set(spec) - INDEX_KEYS
    if unknown:
        raise ConfigError(f"{path}: unknown keys {sorted(unknown)}; use {sorted(INDEX_KEYS)}")
    root = path.parent
    parts = []
    if "intro" in spec:
        parts.append((root / str(spec["intro"])).read_text().strip() + "\n")
    sections = spec.get("section", [])
    if not isinstance(sections, list) or not sections:
        raise ConfigError(f"{path}: no [[section]] entries")
    parts += [_section(root, dict(entry)) for entry in sections]
    out = Path(os.path.normpath(root / str(spec.get("out", "../RESULTS.md"))))
    banner = (
        f"<!-- generated by `cqdt report` from {root.name}/{path.name} and the notes.md "
        "files it names: edit those, not this file -->\n"
    )
    return out, banner + "\n".join(parts)


def write_book(index: str | Path, out: str | Path | None = None) -> Path:
    """Render the results index and write it (default: the index's `out`); returns the path."""
    dest, text = render_book(index)
    dest = Path(out) if out is not None else dest
    atomic_write_text(dest, text)
    return dest
