"""Every public relabel function against the slow references, on random data."""

from __future__ import annotations

import numpy as np
import pytest

import cqdt

from relabel_reference import (
    offsets_ref,
    pf_ref,
    random_dataset,
    relabel_all_ref,
    rtg_ref,
    select_kappa_ref,
    window_ref,
)


@pytest.mark.parametrize("seed", range(5))
def test_offsets_and_rtg_match_reference(seed):
    rng = np.random.default_rng(seed)
    d = random_dataset(rng, min_len=1, max_len=1 if seed == 0 else 40)
    off = cqdt.episode_offsets(d["terminals"], d["timeouts"])
    np.testing.assert_array_equal(off, offsets_ref(d["terminals"], d["timeouts"]))
    for key in ("rewards", "costs"):
        got = cqdt.returns_to_go(d[key], off)
        np.testing.assert_array_equal(got, rtg_ref(d[key], off))
        assert got.dtype == np.float32


def test_algorithm2_hand_worked():
    # r = [1,2,3], c = [1,0,1], critics at t=1: (10, 0), t=2: (4, 5) -> see the Rust test.
    rtg, ctg = cqdt.joint_relabel([1, 2, 3], [1, 0, 1], [0, 10, 4], [0, 0, 5], [0, 3])
    np.testing.assert_array_equal(rtg, [11, 5, 3])
    np.testing.assert_array_equal(ctg, [1, 1, 1])
    rtg, ctg = cqdt.joint_relabel(
        [1, 2, 3], [1, 0, 1], [0, 10, 4], [0, 0, 5], [0, 3], separate=True
    )
    np.testing.assert_array_equal(rtg, [11, 6, 3])
    rtg, ctg = cqdt.joint_relabel(
        [1, 2, 3], [1, 0, 1], [0, 10, 4], [0, 0, 5], [0, 3], reward_only=True
    )
    np.testing.assert_array_equal((rtg, ctg), ([11, 6, 3], [2, 1, 1]))


def test_ctg_floors_hand_worked():
    # The same trajectory with Q_c = -3 at t=1 (a cost critic biased low): the published
    # rule writes CTG 1 + (-3) = -2; zero counts Q_c as 0 (CTG 1); own as the trajectory's
    # own cost-to-go at s_1, 1, so its CTG stays the plain 2. The RTG rises to 11 in all.
    args = ([1, 2, 3], [1, 0, 1], [0, 10, 4], [0, -3, 5], [0, 3])
    for floor, ctg0 in (("none", -2), ("zero", 1), ("own", 2)):
        rtg, ctg = cqdt.joint_relabel(*args, ctg_floor=floor)
        np.testing.assert_array_equal(rtg, [11, 5, 3])
        np.testing.assert_array_equal(ctg, [ctg0, 1, 1])


@pytest.mark.parametrize("ctg_floor", ["zero", "own"])
@pytest.mark.parametrize("mode", ["joint", "separate"])
@pytest.mark.parametrize("seed", range(4))
def test_ctg_floors_match_reference(ctg_floor, mode, seed):
    rng = np.random.default_rng(200 + seed)
    d = random_dataset(rng, max_len=25)
    off = offsets_ref(d["terminals"], d["timeouts"])
    true_r = rtg_ref(d["rewards"], off)
    true_c = rtg_ref(d["costs"], off)
    n = len(true_r)
    # A cost critic biased low, with negative values, so every floor binds somewhere.
    q_r = (true_r + rng.normal(1.0, 1.0, n)).astype(np.float32)
    q_c = (true_c + rng.normal(-2.0, 1.5, n)).astype(np.float32)
    got = cqdt.joint_relabel(
        d["rewards"], d["costs"], q_r, q_c, off, separate=mode == "separate", ctg_floor=ctg_floor
    )
    want = relabel_all_ref(d["rewards"], d["costs"], q_r, q_c, off, mode, ctg_floor)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    plain = relabel_all_ref(d["rewards"], d["costs"], q_r, q_c, off, mode)
    assert (got[0] >= true_r).all()
    if ctg_floor == "own":
        np.testing.assert_array_equal(got[1], true_c)
    else:
        assert (got[1] >= 0).all() and (got[1] >= plain[1]).all()
        assert (plain[1] < 0).any()  # the floor had something to do


@pytest.mark.parametrize("mode", ["joint", "separate", "reward_only"])
@pytest.mark.parametrize("seed", range(6))
def test_relabel_matches_paper_pseudocode(mode, seed):
    rng = np.random.default_rng(100 + seed)
    d = random_dataset(rng, max_len=1 if seed == 0 else 25)
    off = offsets_ref(d["terminals"], d["timeouts"])
    true_r = rtg_ref(d["rewards"], off)
    true_c = rtg_ref(d["costs"], off)
    n = len(true_r)
    # Critics near the truth so both branches fire; some exact ties.
    q_r = (true_r + rng.normal(0, 1.0, n)).astype(np.float32)
    q_c = (true_c + rng.normal(0, 1.0, n)).astype(np.float32)
    q_r[::7] = true_r[::7]
    got = cqdt.joint_relabel(
        d["rewards"],
        d["costs"],
        q_r,
        q_c,
        off,
        separate=mode == "separate",
        reward_only=mode == "reward_only",
    )
    want = relabel_all_ref(d["rewards"], d["costs"], q_r, q_c, off, mode)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    assert (got[0] >= true_r).all() and (got[1] <= true_c).all()


def test_select_kappa_reference_and_ties():
    rng = np.random.default_rng(3)
    q = rng.integers(0, 5, size=(4, 50)).astype(np.float32)
    c = rng.integers(0, 5, size=50).astype(np.float32)
    np.testing.assert_array_equal(cqdt.select_kappa(q, c), select_kappa_ref(q, c))
    np.testing.assert_array_equal(cqdt.select_kappa([[1, 5], [3, 3]], [2.9, 4.0]), [1, 0])


def test_pareto_frontier_reference():
    rng = np.random.default_rng(4)
    r = rng.uniform(0, 100, 200).astype(np.float32)
    c = rng.integers(0, 30, 200).astype(np.float32)
    kappas = np.linspace(-1, 35, 73)
    got = cqdt.pareto_frontier(r, c, kappas)
    np.testing.assert_array_equal(got, [pf_ref(r, c, k) for k in kappas])
    assert got[0] == -np.inf


@pytest.mark.parametrize("K", [1, 3, 10, 50])
def test_consistent_windows_reference(K):
    rng = np.random.default_rng(K)
    d = random_dataset(rng, max_len=12)
    off = offsets_ref(d["terminals"], d["timeouts"])
    n = len(d["rewards"])
    rtg = rng.normal(0, 5, n).astype(np.float32)
    ctg = rng.normal(0, 5, n).astype(np.float32)
    starts = rng.integers(0, n, 64)
    wr, wc, m = cqdt.consistent_windows(d["rewards"], d["costs"], rtg, ctg, off, starts, K)
    assert wr.shape == (64, K) and wr.dtype == np.float32
    for b, s in enumerate(starts):
        R, C, M = window_ref(d["rewards"], d["costs"], rtg, ctg, off, int(s), K)
        np.testing.assert_array_equal(wr[b], R)
        np.testing.assert_array_equal(wc[b], C)
        np.testing.assert_array_equal(m[b], M)


def test_all_zero_costs_relabel_only_rewards():
    rng = np.random.default_rng(9)
    d = random_dataset(rng)
    off = offsets_ref(d["terminals"], d["timeouts"])
    zeros = np.zeros_like(d["costs"])
    true_r = rtg_ref(d["rewards"], off)
    rtg, ctg = cqdt.joint_relabel(d["rewards"], zeros, true_r + 1, zeros, off)
    assert (ctg == 0).all()
    assert (rtg >= true_r).all() and (rtg > true_r).any()


def test_inputs_are_never_modified():
    rng = np.random.default_rng(10)
    d = random_dataset(rng)
    before = {k: v.copy() for k, v in d.items()}
    n = len(d["rewards"])
    q = rng.normal(size=(2, n)).astype(np.float32)
    q_before = q.copy()
    cqdt.relabel_dataset(d, q, q, pf_method="osrl")
    for k in d:
        np.testing.assert_array_equal(d[k], before[k])
    np.testing.assert_array_equal(q, q_before)
