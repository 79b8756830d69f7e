"""Matplotlib figures (Agg backend, PNG): learning curves and reward/cost vs target cost."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.figure import Figure

from cqdt.io import atomic_path
from cqdt.metrics import read_metrics


def save_figure(fig: Figure, path: str | Path) -> Path:
    final = Path(path)
    with atomic_path(final) as tmp:
        fig.savefig(tmp, format="png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    return final


def plot_learning_curves(
    runs: Mapping[str, str | Path],
    path: str | Path,
    keys: Sequence[str] = ("train/loss", "train/log_likelihood", "train/entropy"),
) -> Path:
    """One panel per metric key, one line per run (`label -> metrics.csv`)."""
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.2), squeeze=False)
    for label, csv in runs.items():
        series = read_metrics(csv)
        for ax, key in zip(axes[0], keys, strict=True):
            pts = series.get(key, [])
            if pts:
                ax.plot([s for s, _ in pts], [v for _, v in pts], label=label)
    for ax, key in zip(axes[0], keys, strict=True):
        ax.set_title(key)
        ax.set_xlabel("update")
        ax.grid(alpha=0.3)
    axes[0][0].legend()
    return save_figure(fig, path)


def plot_target_sweep(
    results: Mapping[str, Sequence[Mapping[str, float]]],
    path: str | Path,
    *,
    kappa: float | None = None,
    title: str = "",
) -> Path:
    """Evaluated reward and cost against the target cost, one line per method.

    Each row needs `target_cost`, `reward`, `cost` (and optionally `reward_std`,
    `cost_std`); a dashed line marks `kappa` and the diagonal cost = target.
    """
    fig, (ax_r, ax_c) = plt.subplots(1, 2, figsize=(9, 3.4))
    for label, rows in results.items():
        xs = [r["target_cost"] for r in rows]
        for ax, key in ((ax_r, "reward"), (ax_c, "cost")):
            ys = [r[key] for r in rows]
            err = [r.get(f"{key}_std", 0.0) for r in rows]
            ax.errorbar(xs, ys, yerr=err, marker="o", capsize=3, label=label)
    if results:
        xs_all = [r["target_cost"] for rows in results.values() for r in rows]
        lo, hi = min(xs_all), max(xs_all)
        ax_c.plot([lo, hi], [lo, hi], color="grey", lw=0.8, ls=":", label="cost = target")
    if kappa is not None:
        ax_c.axhline(kappa, color="k", ls="--", lw=1, label=f"κ = {kappa:g}")
    ax_r.set_ylabel("episode reward")
    ax_c.set_ylabel("episode cost")
    for ax in (ax_r, ax_c):
        ax.set_xlabel("target cost")
        ax.grid(alpha=0.3)
    ax_c.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)
