"""Sub-optimal filters (§5.3, C.3), sparse reward (§5.4) and trajectory helpers, each
against a constructed dataset with a hand-known answer or a slow reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cqdt.data import transforms
from cqdt.data.trajectories import (
    Trajectories,
    offsets_of,
    select_trajectories,
    trajectory_returns,
)
from cqdt.errors import ConfigError, InvalidDatasetError


def build(returns, costs, lengths=None, seed=0) -> dict[str, np.ndarray]:
    """A dataset whose trajectory i has return returns[i] and cost costs[i]."""
    rng = np.random.default_rng(seed)
    lengths = lengths or [3 + (i % 4) for i in range(len(returns))]
    parts_r, parts_c = [], []
    for R, C, L in zip(returns, costs, lengths, strict=True):
        w = rng.uniform(0.5, 1.5, L)
        parts_r.append((R * w / w.sum()).astype(np.float32))
        c = np.zeros(L, dtype=np.float32)
        c[-1] = C  # cost integer-valued and exact
        parts_c.append(c)
    n = sum(lengths)
    ends = np.cumsum(lengths) - 1
    timeouts = np.zeros(n, dtype=bool)
    timeouts[ends] = True
    obs = np.arange(n, dtype=np.float32)[:, None].repeat(2, 1)
    return {
        "observations": obs,
        "next_observations": obs + 0.5,
        "actions": np.zeros((n, 1), dtype=np.float32),
        "rewards": np.concatenate(parts_r),
        "costs": np.concatenate(parts_c),
        "terminals": np.zeros(n, dtype=bool),
        "timeouts": timeouts,
    }


def ids(data) -> list[int]:
    """Identify trajectories by their first observation (= original start row)."""
    off = offsets_of(data)
    return data["observations"][off[:-1], 0].astype(int).tolist()


def test_reward_stitch_removes_top_fraction() -> None:
    returns = [50, 300, 120, 300, 10, 250, 90, 400, 200, 60]
    costs = [0, 5, 60, 80, 0, 1, 2, 90, 3, 4]
    data = build(returns, costs)
    r, c = trajectory_returns(data)
    # top 30% of 10 = 3: returns 400 (7), 300 (1), 300 (3)
    assert transforms.reward_stitch_indices(r, c, 0.3).tolist() == [1, 3, 7]
    # only safe (cost <= 10) trajectories are candidates: 7 of them, floor(0.3*7) = 2
    assert transforms.reward_stitch_indices(r, c, 0.3, kappa=10).tolist() == [1, 5]
    assert transforms.reward_stitch_indices(r, c, 0.05).tolist() == []  # floor(0.5) = 0
    out = transforms.reward_stitch(data, 0.3)
    starts = offsets_of(data)[:-1]
    assert ids(out) == [int(starts[i]) for i in (0, 2, 4, 5, 6, 8, 9)]
    with pytest.raises(ConfigError, match="fraction"):
        transforms.reward_stitch(data, 1.0)


def test_cost_stitch_groups_and_drops_lowest_costs() -> None:
    # max return 40 -> 4 groups of width (40 - 0) / 4 = 10 over [0, 40]
    returns = [0, 5, 9, 12, 15, 18, 19, 25, 33, 35, 38, 40]
    costs = [7, 3, 5, 9, 1, 4, 4, 2, 6, 8, 0, 5]
    data = build(returns, costs)
    r, c = trajectory_returns(data)
    groups = transforms.cost_stitch_groups(r)
    assert groups.tolist() == [0, 0, 0, 1, 1, 1, 1, 2, 3, 3, 3, 3]
    # 50%: group0 (3) drops 1 -> idx1 (cost 3); group1 (4) drops 2 -> idx4 (1), idx5 (4, the
    # earlier of the tie with idx6); group2 (1) drops 0; group3 (4) drops 2 -> idx10 (0), idx11 (5)
    assert transforms.cost_stitch_indices(r, c, 0.5).tolist() == [1, 4, 5, 10, 11]
    assert len(offsets_of(transforms.cost_stitch(data, 0.5))) - 1 == 7


def _slow_cost_stitch(r, c, fraction):
    n_groups = max(1, math.floor(max(r) / 10))
    lo, hi = min(r), max(r)
    groups: dict[int, list[int]] = {}
    for i, x in enumerate(r):
        g = min(int((x - lo) / (hi - lo) * n_groups), n_groups - 1)
        groups.setdefault(g, []).append(i)
    drop = []
    for members in groups.values():
        members = sorted(members, key=lambda i: (c[i], i))
        drop += members[: math.floor(fraction * len(members) + 1e-9)]
    return sorted(drop)


def test_cost_stitch_matches_slow_reference() -> None:
    rng = np.random.default_rng(3)
    r = rng.uniform(0, 500, 400).round(1)
    c = rng.integers(0, 100, 400).astype(float)
    for fraction in (0.1, 0.35, 0.9):
        assert transforms.cost_stitch_indices(r, c, fraction).tolist() == _slow_cost_stitch(
            r.tolist(), c.tolist(), fraction
        )


def test_sparse_reward_keeps_totals_and_moves_to_block_ends() -> None:
    lengths = [25, 10, 7, 30]
    data = build([100, 20, 7, 55], [1, 2, 3, 4], lengths=lengths)
    out = transforms.sparse_reward(data)
    r0, _ = trajectory_returns(data)
    r1, _ = trajectory_returns(out)
    np.testing.assert_allclose(r1, r0, rtol=1e-6)
    np.testing.assert_array_equal(out["costs"], data["costs"])
    # slow reference: block sums at local steps 9, 19, ... or at the trajectory's end
    expected = np.zeros_like(data["rewards"])
    start = 0
    for L in lengths:
        for b in range(0, L, 10):
            end = min(b + 10, L)
            expected[start + end - 1] = np.float32(
                data["rewards"][start + b : start + end].astype(np.float64).sum()
            )
        start += L
    np.testing.assert_array_equal(out["rewards"], expected)
    assert np.count_nonzero(out["rewards"]) == 3 + 1 + 1 + 3


def test_trajectory_helpers() -> None:
    data = build([1, 2, 3], [0, 0, 0], lengths=[2, 3, 4])
    assert offsets_of(data).tolist() == [0, 2, 5, 9]
    sub = select_trajectories(data, [2, 0])
    assert sub["observations"][:, 0].tolist() == [5, 6, 7, 8, 0, 1]
    assert offsets_of(sub).tolist() == [0, 4, 6]
    with pytest.raises(InvalidDatasetError, match="2 step\\(s\\) from index 7"):
        Trajectories.from_flags(np.zeros(9, bool), np.r_[np.zeros(6, bool), True, False, False])
    index = Trajectories.of(data)
    assert index.lengths.tolist() == [2, 3, 4]
    assert index.step_ids.tolist() == [0, 0, 1, 1, 1, 2, 2, 2, 2]
    np.testing.assert_allclose(index.sums(data["rewards"]), [1.0, 2.0, 3.0], rtol=1e-6)
    with pytest.raises(InvalidDatasetError, match="out of range"):
        select_trajectories(data, [3])
