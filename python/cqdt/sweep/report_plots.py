"""The report's figures: per task, bars with error bars and a reward–cost scatter with the
κ line (normalized cost 1); per task and target kind, reward and cost against the target."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from cqdt.plots import save_figure

if TYPE_CHECKING:
    from cqdt.sweep.report import Summary


def _label(s: Summary, datasets: int) -> str:
    return s.method if datasets == 1 else f"{s.method} [{s.dataset}]"


def bars(summaries: Sequence[Summary], task: str, path: Path) -> Path:
    """Normalized reward and cost per method (and dataset), ± std over seeds."""
    rows = [s for s in summaries if s.task == task]
    n_data = len({s.dataset for s in rows})
    labels = [_label(s, n_data) for s in rows]
    x = np.arange(len(rows))
    fig, axes = plt.subplots(1, 2, figsize=(max(6.0, 1.2 * len(rows) + 3), 3.6))
    for ax, key, title in (
        (axes[0], "reward", "normalized reward"),
        (axes[1], "cost", "normalized cost"),
    ):
        means = [getattr(s, key)[0] for s in rows]
        stds = [getattr(s, key)[1] for s in rows]
        ax.bar(x, means, yerr=stds, capsize=3, color="C0" if key == "reward" else "C3")
        ax.set_xticks(x, labels, rotation=30, ha="right")
        ax.set_title(f"{task}: {title}")
        if key == "cost":
            ax.axhline(1.0, color="k", ls="--", lw=1, label="κ")
            ax.legend()
    return save_figure(fig, path)


def scatter(summaries: Sequence[Summary], task: str, path: Path) -> Path:
    """Each method at (normalized cost, normalized reward) with error bars; κ = cost 1."""
    rows = [s for s in summaries if s.task == task]
    n_data = len({s.dataset for s in rows})
    fig, ax = plt.subplots(figsize=(5.2, 4.0))
    for i, s in enumerate(rows):
        ax.errorbar(
            s.cost[0],
            s.reward[0],
            xerr=s.cost[1],
            yerr=s.reward[1],
            fmt="o",
            color=f"C{i % 10}",
            capsize=3,
            label=_label(s, n_data),
        )
    ax.axvline(1.0, color="k", ls="--", lw=1, label="κ (cost 1)")
    ax.set_xlabel("normalized cost")
    ax.set_ylabel("normalized reward")
    ax.set_title(task)
    ax.legend(fontsize=7)
    return save_figure(fig, path)


def target_curves(rows: Sequence[dict[str, Any]], kind: str, task: str, path: Path) -> Path:
    """Reward and cost against the swept target (cost for zero-shot, return for robustness)."""
    sel = [r for r in rows if r["kind"] == kind and r["task"] == task]
    axis = "target_cost" if kind == "zeroshot" else "target_return"
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.6))
    for i, method in enumerate(sorted({(r["method"], r["dataset"]) for r in sel})):
        pts = sorted(
            (r for r in sel if (r["method"], r["dataset"]) == method), key=lambda r: r[axis]
        )
        x = [r[axis] for r in pts]
        for ax, key in ((axes[0], "reward"), (axes[1], "cost")):
            y = np.array([r[key] for r in pts])
            err = np.array([r[f"{key}_std"] for r in pts])
            ax.plot(x, y, "o-", color=f"C{i % 10}", label=f"{method[0]} [{method[1]}]")
            ax.fill_between(x, y - err, y + err, color=f"C{i % 10}", alpha=0.2)
    for ax, key in ((axes[0], "reward"), (axes[1], "cost")):
        ax.set_xlabel(axis.replace("_", " "))
        ax.set_ylabel(f"episode {key}")
        ax.set_title(f"{task}: {'zero-shot' if kind == 'zeroshot' else 'robustness'}")
    if kind == "zeroshot" and sel:
        lim = sorted({r["target_cost"] for r in sel})
        axes[1].plot(lim, lim, "k--", lw=1, label="cost = target")
    axes[1].legend(fontsize=7)
    return save_figure(fig, path)


def write_plots(
    summaries: Sequence[Summary], targets: Sequence[dict[str, Any]], folder: Path
) -> list[Path]:
    """Every figure of the report, into `folder`."""
    written = []
    for task in sorted({s.task for s in summaries}):
        written.append(bars(summaries, task, folder / f"bars_{task}.png"))
        written.append(scatter(summaries, task, folder / f"scatter_{task}.png"))
    for kind, task in sorted({(r["kind"], r["task"]) for r in targets}):
        written.append(target_curves(targets, kind, task, folder / f"{kind}_{task}.png"))
    return written
