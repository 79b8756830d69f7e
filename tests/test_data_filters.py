"""Even-spread and grid filters, Pareto frontier, dataset stats, against slow references."""

from __future__ import annotations

import numpy as np
import pytest
from test_data_transforms import build

from cqdt.data.filters import cost_cap, even_spread, grid_filter, shape_like_dsrl
from cqdt.data.stats import dataset_stats, pareto_front


def _cells_slow(r, c, rb, cb):
    def idx(v, x, bins):
        lo, hi = min(v), max(v)
        return 0 if hi <= lo else min(int((x - lo) / (hi - lo) * bins), bins - 1)

    return [idx(c, c[i], cb) * rb + idx(r, r[i], rb) for i in range(len(r))]


def test_even_spread_flattens_density() -> None:
    rng = np.random.default_rng(0)
    # a dense blob plus a sparse spread: the blob must not dominate what is kept
    r = np.r_[rng.normal(100, 2, 900), rng.uniform(0, 500, 100)]
    c = np.r_[rng.normal(5, 0.5, 900), rng.uniform(0, 100, 100)]
    keep = even_spread(r, c, 100, seed=1)
    assert keep.size == 100 and np.all(np.diff(keep) > 0)
    cells = np.array(_cells_slow(r.tolist(), c.tolist(), 10, 10))
    occupied = np.unique(cells)
    kept_cells, counts = np.unique(cells[keep], return_counts=True)
    assert occupied.size <= 100
    assert np.array_equal(kept_cells, occupied)  # every occupied cell got one first
    # round robin: counts differ by at most one among cells that still had points
    full = np.array([np.sum(cells == k) for k in kept_cells])
    capped = counts < full
    assert counts.max() - counts[capped].min() <= 1 if capped.any() else True
    assert np.mean(keep < 900) < 0.6  # the blob is 90% of the input
    assert np.array_equal(keep, even_spread(r, c, 100, seed=1))  # seeded
    assert even_spread(r[:50], c[:50], 100).tolist() == list(range(50))


def test_grid_filter_matches_dsrl_semantics() -> None:
    rng = np.random.default_rng(2)
    r = rng.integers(0, 5, 300).astype(float)
    c = rng.integers(0, 4, 300).astype(float)
    keep = grid_filter(r, c, cost_bins=4, reward_bins=5, max_per_bin=12, min_per_bin=14)
    cells = np.array(_cells_slow(r.tolist(), c.tolist(), 5, 4))
    for cell in np.unique(cells):
        n_in = np.sum(cells == cell)
        n_kept = np.sum(cells[keep] == cell)
        assert n_kept == (0 if n_in <= 14 else min(n_in, 12))


def _pareto_slow(c, r):
    keep = []
    for i in range(len(c)):
        dominated = any(
            c[j] <= c[i] and r[j] >= r[i] and (c[j] < c[i] or r[j] > r[i]) for j in range(len(c))
        )
        if not dominated:
            keep.append(i)
    return sorted(keep)


def test_pareto_front_matches_brute_force() -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        c = rng.integers(0, 8, 40).astype(float)
        r = rng.integers(0, 8, 40).astype(float)
        assert sorted(pareto_front(c, r).tolist()) == _pareto_slow(c.tolist(), r.tolist())
    assert sorted(pareto_front(np.array([1.0, 1.0]), np.array([2.0, 2.0])).tolist()) == [0, 1]


def test_shape_like_dsrl_and_stats() -> None:
    returns = [float(x) for x in range(0, 200, 10)]
    costs = [float(x % 7) * 20 for x in range(20)]
    data = build(returns, costs)
    assert cost_cap(np.array(costs), 100).tolist() == [i for i, x in enumerate(costs) if x <= 100]
    shaped, report = shape_like_dsrl(data, max_cost=100, capacity=10, seed=0)
    assert report == {"collected": 20, "over_max_cost": 2, "thinned": 8, "kept": 10}
    st = dataset_stats(shaped, kappas=(10, 40))
    assert st["trajectories"] == 10 and st["cost_max"] <= 100
    costs_kept = np.array(costs)[np.array(costs) <= 100]
    assert set(st["safe_fraction"]) == {10.0, 40.0}
    assert 0 <= st["safe_fraction"][10.0] <= st["safe_fraction"][40.0] <= 1
    full = dataset_stats(data, kappas=(20,))
    assert full["safe_fraction"][20.0] == pytest.approx(np.mean(np.array(costs) <= 20))
    assert full["reward_max"] == pytest.approx(190, rel=1e-5)
    assert costs_kept.size == 18
