"""The diagnostic measures of benchmarks/label_mass.py, label_band.py and cost_timing.py against
hand-worked answers: they are the evidence docs/RESULTS.md cites for where CQDT's cost comes
from and why its κ selection under-reads DroneRun's costs."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType, SimpleNamespace

import numpy as np
import pytest

from cqdt.data.trajectories import Trajectories


def _load(name: str) -> ModuleType:
    path = Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


LM = _load("label_mass")
LB = _load("label_band")
CT = _load("cost_timing")

# Five output trajectories: labels at t = 0, what their actions really cost, their raw
# trajectory, and sampling weights (not normalized, to check the normalization).
R0 = np.array([500.0, 460.0, 300.0, 480.0, 455.0])
C0 = np.array([5.0, 10.0, 8.0, 30.0, 9.0])
TRUE = np.array([5.0, 40.0, 8.0, 30.0, 5.0])
SOURCE = np.array([7, 2, 3, 1, 7])
W = np.array([2.0, 1.0, 1.0, 4.0, 0.0])


def test_label_mass_by_hand() -> None:
    got = LM.label_mass(C0, TRUE, W, 10.0)
    # labels <= 10: trajectories 0, 1, 2, 4 with weights 2, 1, 1, 0 of 8 in all
    assert got["mass"] == pytest.approx(4 / 8)
    # of them only trajectory 1 really costs more than 10
    assert got["dear_share_of_mass"] == pytest.approx(1 / 4)
    assert got["mean_true_cost"] == pytest.approx((2 * 5 + 40 + 8) / 4)
    assert (got["trajectories"], got["dear_trajectories"]) == (4, 1)


def test_label_band_rows_by_hand() -> None:
    true_return = np.array([510.0, 250.0, 300.0, 480.0, 200.0])
    w = W / W.sum()
    band = (C0 >= 8.0) & (C0 <= 10.0)  # trajectories 1, 2, 4 (weights 1, 1, 0 of 8)
    got = LB.band_rows(R0, true_return, TRUE, w, band, 300.0)
    assert got["rows"] == 3
    assert got["mass"] == pytest.approx(2 / 8)
    assert got["rtg_label"] == pytest.approx((460 + 300) / 2)  # weight 0 counts for nothing
    assert got["true_return"] == pytest.approx((250 + 300) / 2)
    assert got["true_cost"] == pytest.approx((40 + 8) / 2)
    # raw return below 300: trajectory 1 (weight 1) and 4 (weight 0); 300 itself is not below
    assert got["mass_true_return_below_poor"] == pytest.approx(1 / 8)
    assert LB.band_rows(R0, true_return, TRUE, w, np.zeros(5, bool), 300.0) == {
        "rows": 0,
        "mass": 0.0,
    }
    only_unweighted = np.array([False, False, False, False, True])
    assert LB.band_rows(R0, true_return, TRUE, w, only_unweighted, 300.0)["mass"] == 0.0
    assert LB.parse_value("0.1") == 0.1 and LB.parse_value("near") == "near"


def test_near_query_mass_counts_raw_trajectories_not_copies() -> None:
    got = LM.near_query_mass(R0, C0, SOURCE, W, 10.0, 500.0, 50.0)
    # RTG >= 450 and CTG <= 10: trajectories 0 and 4 (both copies of raw 7; 4 weighs 0) and 1
    assert got["near_query_mass"] == pytest.approx(3 / 8)
    assert got["near_query_sources"] == 2
    none = LM.near_query_mass(R0, C0, SOURCE, W, 4.0, 500.0, 50.0)
    assert none == {"near_query_mass": 0.0, "near_query_sources": 0}


def test_near_query_mass_matches_a_loop_on_random_tables() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        n = int(rng.integers(1, 40))
        r0, c0 = rng.uniform(0, 600, n), rng.uniform(0, 100, n)
        source, w = rng.integers(0, 10, n), rng.uniform(0, 1, n) + 1e-3
        kappa, target, margin = rng.uniform(0, 100), rng.uniform(0, 600), rng.uniform(0, 100)
        got = LM.near_query_mass(r0, c0, source, w, kappa, target, margin)
        picked = [i for i in range(n) if c0[i] <= kappa and r0[i] >= target - margin]
        assert got["near_query_mass"] == pytest.approx(sum(w[i] for i in picked) / w.sum())
        assert got["near_query_sources"] == len({int(source[i]) for i in picked})


def test_top_source_sums_the_copies_of_one_raw_trajectory() -> None:
    picked = np.array([True, True, True, True, False])
    got = LM.top_source(SOURCE, TRUE, W, picked)
    # raw 1 (one copy, weight 4) beats raw 7 (one copy picked, weight 2)
    assert got == {"mass": pytest.approx(4 / 8), "copies": 1, "true_cost": 30.0}
    got = LM.top_source(SOURCE, TRUE, W, np.array([True, True, True, False, True]))
    # raw 7's two copies weigh 2 + 0, against 1 each for raws 2 and 3
    assert got == {"mass": pytest.approx(2 / 8), "copies": 2, "true_cost": 5.0}
    assert LM.top_source(SOURCE, TRUE, W, np.zeros(5, bool))["copies"] == 0


def _index(ends: np.ndarray, terminal: np.ndarray) -> Trajectories:
    """The trajectory index of back-to-back trajectories ending (exclusive) at `ends`, each
    in a terminal or a timeout as `terminal` says."""
    terminals, timeouts = np.zeros(int(ends[-1]), bool), np.zeros(int(ends[-1]), bool)
    terminals[ends[terminal] - 1] = True
    timeouts[ends[~terminal] - 1] = True
    return Trajectories.from_flags(terminals, timeouts)


def test_perfect_critic_ratio_by_hand() -> None:
    gamma = 0.9
    # three trajectories of 4, 2 and 3 steps: an even cost, one cost at the end, no cost
    costs = np.array([1.0, 1.0, 1.0, 1.0, 0.0, 2.0, 0.0, 0.0, 0.0])
    index = _index(np.array([4, 6, 9]), np.array([True, True, False]))
    got = CT.perfect_critic_ratio(costs, index, gamma, False)
    # even costs: the horizon units are exact
    assert got[0] == pytest.approx(1.0)
    # a cost of 2 at step 1 of 2: discounted 2·0.9, weight 1 + 0.9, n = 2
    assert got[1] == pytest.approx(2 * 0.9 * 2 / 1.9 / 2)
    assert got.shape == (2,)  # the cost-free trajectory has no ratio
    # bootstrapping a timeout changes only timed-out trajectories (here none has cost)
    assert np.allclose(CT.perfect_critic_ratio(costs, index, gamma, True), got)


def test_perfect_critic_ratio_matches_a_loop() -> None:
    rng = np.random.default_rng(1)
    lengths = rng.integers(1, 30, 12)
    ends = np.cumsum(lengths)
    costs = rng.integers(0, 2, int(ends[-1])).astype(float)
    terminal = rng.integers(0, 2, 12).astype(bool)
    for bootstrap in (False, True):
        got = CT.perfect_critic_ratio(costs, _index(ends, terminal), 0.97, bootstrap)
        want = []
        for start, end, term in zip(np.r_[0, ends[:-1]], ends, terminal, strict=True):
            c = costs[start:end]
            if c.sum() == 0:
                continue
            n = end - start
            weight = 1 / (1 - 0.97) if bootstrap and not term else (1 - 0.97**n) / (1 - 0.97)
            want.append(sum(x * 0.97**k for k, x in enumerate(c)) * n / weight / c.sum())
        assert got == pytest.approx(np.array(want))


def test_from_relabeled_reads_the_label_set_not_the_kind() -> None:
    # two raw trajectories of 3 and 2 steps (5 steps in label set 0); copies 2 and 3 read
    # label set 1, which starts at step 5
    table = SimpleNamespace(offsets=np.array([0, 3, 5]), label_start=np.array([0, 3, 5, 8, 0]))
    picked = np.array([False, True, True, True, True])
    got = LM.from_relabeled(table, W, picked)
    assert got == {"copies": 2, "mass": pytest.approx((1.0 + 4.0) / 8)}
    assert LM.from_relabeled(table, W, np.zeros(5, bool)) == {"copies": 0, "mass": 0.0}


KE = _load("kappa_error")


def test_kappa_error_groups_by_hand() -> None:
    import cqdt

    from relabel_reference import two_trajectories_kappa_case

    # A (C_0 = 2) read exactly by row 0; B (C_0 = 10) by row 1 with error 4 (see the case).
    d, q_r, q_c = two_trajectories_kappa_case()
    table = cqdt.relabel_dataset(d, q_r, q_c, pf_method="none")
    rows = KE.per_trajectory(table, q_c)
    np.testing.assert_array_equal(rows["kappa"], [0, 1])
    np.testing.assert_allclose(rows["error"], [0, 4])
    np.testing.assert_array_equal(rows["rtg_label"], [4, 3])  # 1 + 3, 0 + 3
    np.testing.assert_array_equal(rows["ctg_label"], [1.5, 5.5])  # 1 + 0.5, 5 + 0.5
    np.testing.assert_array_equal(rows["changed"], [True, True])
    # B is poor (return 0 < 1) and lands in the band [5, 6]; A is the other relabeled one.
    got = KE.groups(rows, (5.0, 6.0), 1.0, [3.0, 5.0], 2)
    assert (got["trajectories"], got["relabeled"]) == (2, 2)
    assert got["poor_in_band"]["trajectories"] == 1
    assert got["poor_in_band"]["raw_cost"] == [10, 10, 10]
    assert got["poor_in_band"]["kappa_histogram"] == [0, 1]
    assert got["other_relabeled"]["kappa_histogram"] == [1, 0]
    assert got["kept_by_gate"] == {
        "3.0": {"poor_in_band": 0, "other": 1},
        "5.0": {"poor_in_band": 1, "other": 1},
    }
