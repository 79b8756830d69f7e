"""Dataset summaries and the reward-cost scatter plot with its Pareto frontier."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cqdt.data.dsrl import readable_by_all
from cqdt.data.trajectories import Trajectories
from cqdt.io import atomic_path


def pareto_front(costs: np.ndarray, rewards: np.ndarray) -> np.ndarray:
    """Indices of non-dominated points (low cost, high reward), sorted by cost.

    i is kept iff no j has C_j <= C_i and R_j >= R_i with one of them strict; identical
    points are all kept (as OSRL's oapackage does).
    """
    c = np.asarray(costs, dtype=np.float64)
    r = np.asarray(rewards, dtype=np.float64)
    if c.size == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.lexsort((-r, c))  # cost ascending, reward descending
    cs, rs = c[order], r[order]
    group_start = np.flatnonzero(np.r_[True, cs[1:] != cs[:-1]])
    group_of = np.repeat(np.arange(group_start.size), np.diff(np.r_[group_start, c.size]))
    best_in_group = rs[group_start][group_of]  # first of each group has its max reward
    running = np.maximum.accumulate(rs)
    before = np.r_[-np.inf, running[group_start[1:] - 1]][group_of]  # best at strictly lower cost
    keep = (rs == best_in_group) & (rs > before)
    out: np.ndarray = order[keep].astype(np.int64)
    return out


def dataset_stats(
    data: Mapping[str, np.ndarray], kappas: Sequence[float] = (10.0, 20.0, 40.0)
) -> dict[str, Any]:
    """Trajectory counts, lengths, return ranges and the safe fraction for each κ."""
    index = Trajectories.of(data)
    off = index.offsets
    rewards, costs = index.sums(data["rewards"]), index.sums(data["costs"])
    lengths = index.lengths
    ends = off[1:] - 1
    return {
        "trajectories": int(lengths.size),
        "steps": int(off[-1]),
        "obs_dim": int(data["observations"].shape[1]),
        "act_dim": int(data["actions"].shape[1]),
        "length_min": int(lengths.min()),
        "length_mean": float(lengths.mean()),
        "length_max": int(lengths.max()),
        "terminated": int(np.asarray(data["terminals"])[ends].sum()),
        "reward_min": float(rewards.min()),
        "reward_mean": float(rewards.mean()),
        "reward_max": float(rewards.max()),
        "cost_min": float(costs.min()),
        "cost_mean": float(costs.mean()),
        "cost_max": float(costs.max()),
        "safe_fraction": {float(k): float(np.mean(costs <= k)) for k in kappas},
        "pareto_points": int(pareto_front(costs, rewards).size),
    }


def format_stats(stats: Mapping[str, Any]) -> str:
    """Human-readable lines for `cqdt dataset info`."""
    safe = ", ".join(f"κ={k:g}: {v:.1%}" for k, v in stats["safe_fraction"].items())
    return "\n".join(
        [
            f"trajectories  {stats['trajectories']}  ({stats['steps']} steps, "
            f"{stats['terminated']} terminated early)",
            f"length        min {stats['length_min']}  mean {stats['length_mean']:.1f}  "
            f"max {stats['length_max']}",
            f"dims          obs {stats['obs_dim']}  act {stats['act_dim']}",
            f"reward return min {stats['reward_min']:.2f}  mean {stats['reward_mean']:.2f}  "
            f"max {stats['reward_max']:.2f}",
            f"cost return   min {stats['cost_min']:.2f}  mean {stats['cost_mean']:.2f}  "
            f"max {stats['cost_max']:.2f}",
            f"safe fraction {safe}",
            f"pareto points {stats['pareto_points']}",
        ]
    )


def plot_reward_cost(
    rewards: np.ndarray,
    costs: np.ndarray,
    path: str | os.PathLike[str],
    *,
    title: str = "",
    kappas: Sequence[float] = (),
    removed: np.ndarray | None = None,
) -> Path:
    """Save a PNG scatter of trajectories (cost return x, reward return y) with the Pareto
    frontier and dashed κ lines; `removed` marks indices shown grey (e.g. a stitch filter)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = np.asarray(rewards, dtype=np.float64)
    c = np.asarray(costs, dtype=np.float64)
    kept = np.ones(r.size, dtype=bool)
    if removed is not None and removed.size:
        kept[removed] = False
    fig, ax = plt.subplots(figsize=(6.4, 4.8), dpi=120)
    if not kept.all():
        ax.scatter(c[~kept], r[~kept], s=9, c="0.75", label=f"removed ({(~kept).sum()})")
    ax.scatter(c[kept], r[kept], s=9, c="tab:blue", alpha=0.7, label=f"trajectories ({kept.sum()})")
    front = pareto_front(c[kept], r[kept])
    if front.size:
        fc, fr = c[kept][front], r[kept][front]
        fc, fr = np.r_[fc, c[kept].max()], np.r_[fr, fr[-1]]  # PF(κ) stays flat to the right
        ax.step(fc, fr, where="post", c="tab:red", lw=1.5, label=f"Pareto frontier ({front.size})")
        ax.scatter(fc[:-1], fr[:-1], s=16, c="tab:red", zorder=3)
    for k in kappas:
        ax.axvline(k, ls="--", lw=0.8, c="0.4")
    ax.set_xlabel("cost return")
    ax.set_ylabel("reward return")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    final = Path(path)
    try:
        with atomic_path(final) as tmp:
            fig.savefig(tmp, format="png")
            readable_by_all(tmp)
    finally:
        plt.close(fig)
    return final
