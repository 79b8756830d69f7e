"""Trajectory-level filters that shape a collected dataset like DSRL's releases.

DSRL's buffer kept an even spread over the (reward return, cost return) plane rather than
following visit counts, and each release was cut at a per-task maximum cost. Both filters
here act on per-trajectory returns and are seeded (DSRL's used Python's global `random`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from cqdt.data.trajectories import Dataset, select_trajectories, trajectory_returns
from cqdt.errors import ConfigError


def _cells(rewards: np.ndarray, costs: np.ndarray, r_bins: int, c_bins: int) -> np.ndarray:
    """Cell id of each point on an r_bins x c_bins grid spanning the data's own range."""

    def index(v: np.ndarray, bins: int) -> np.ndarray:
        lo, hi = float(v.min()), float(v.max())
        if hi <= lo:
            return np.zeros(v.shape, dtype=np.int64)
        out: np.ndarray = np.minimum(((v - lo) / (hi - lo) * bins).astype(np.int64), bins - 1)
        return out

    cells: np.ndarray = index(costs, c_bins) * r_bins + index(rewards, r_bins)
    return cells


def _rank_in_cell(cells: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A random order inside each cell: rank 0..count-1 of every point within its cell."""
    order = np.lexsort((rng.random(cells.size), cells))
    sorted_cells = cells[order]
    starts = np.flatnonzero(np.r_[True, sorted_cells[1:] != sorted_cells[:-1]])
    counts = np.diff(np.r_[starts, cells.size])
    rank = np.empty(cells.size, dtype=np.int64)
    rank[order] = np.arange(cells.size) - np.repeat(starts, counts)
    return rank


def even_spread(
    rewards: np.ndarray,
    costs: np.ndarray,
    capacity: int,
    *,
    seed: int = 0,
    bins: int | None = None,
) -> np.ndarray:
    """Indices (sorted) of at most `capacity` points spread evenly over the reward-cost plane.

    FSRL's density flattening: a `bins` x `bins` grid (default ceil(sqrt(capacity))); one
    random point from every occupied cell first, then a second from every cell that still
    has one, and so on, cells in random order within a round, until `capacity` are chosen.
    """
    r = np.asarray(rewards, dtype=np.float64)
    c = np.asarray(costs, dtype=np.float64)
    if r.shape != c.shape or r.ndim != 1:
        raise ConfigError(f"rewards {r.shape} and costs {c.shape} must be equal-length vectors")
    if capacity < 1:
        raise ConfigError(f"capacity must be >= 1, got {capacity}")
    if r.size <= capacity:
        return np.arange(r.size, dtype=np.int64)
    n_bins = bins or max(1, math.ceil(math.sqrt(capacity)))
    rng = np.random.default_rng(seed)
    cells = _cells(r, c, n_bins, n_bins)
    rank = _rank_in_cell(cells, rng)
    cell_priority = rng.permutation(n_bins * n_bins)[cells]  # random cell order inside a round
    chosen = np.lexsort((cell_priority, rank))[:capacity]
    return np.sort(chosen).astype(np.int64)


def grid_filter(
    rewards: np.ndarray,
    costs: np.ndarray,
    *,
    cost_bins: int = 60,
    reward_bins: int = 50,
    max_per_bin: int = 1000,
    min_per_bin: int = 0,
    seed: int = 0,
) -> np.ndarray:
    """DSRL's release grid filter: cells with more than `max_per_bin` points keep a random
    `max_per_bin`; cells with `min_per_bin` or fewer are dropped. Returns sorted indices."""
    r = np.asarray(rewards, dtype=np.float64)
    c = np.asarray(costs, dtype=np.float64)
    if r.size == 0:
        return np.zeros(0, dtype=np.int64)
    cells = _cells(r, c, reward_bins, cost_bins)
    rank = _rank_in_cell(cells, np.random.default_rng(seed))
    counts = np.bincount(cells)[cells]
    keep = (rank < max_per_bin) & (counts > min_per_bin)
    return np.flatnonzero(keep).astype(np.int64)


def cost_cap(costs: np.ndarray, max_cost: float) -> np.ndarray:
    """Indices of trajectories whose cost return is at most `max_cost` (DSRL's release cut)."""
    return np.flatnonzero(np.asarray(costs, dtype=np.float64) <= max_cost).astype(np.int64)


def shape_like_dsrl(
    data: Mapping[str, np.ndarray],
    *,
    max_cost: float | None,
    capacity: int | None,
    seed: int = 0,
) -> tuple[Dataset, dict[str, int]]:
    """Cut at `max_cost`, then thin to an even spread of `capacity` trajectories.

    Returns the new dataset and counts {"collected", "over_max_cost", "thinned", "kept"}.
    """
    rewards, costs = trajectory_returns(data)
    idx = np.arange(rewards.size) if max_cost is None else cost_cap(costs, max_cost)
    over = rewards.size - idx.size
    if idx.size == 0:
        raise ConfigError(f"no trajectory has cost <= {max_cost}; nothing to keep")
    kept = idx
    if capacity is not None:
        kept = idx[even_spread(rewards[idx], costs[idx], capacity, seed=seed)]
    report = {
        "collected": int(rewards.size),
        "over_max_cost": int(over),
        "thinned": int(idx.size - kept.size),
        "kept": int(kept.size),
    }
    return select_trajectories(data, kept), report
