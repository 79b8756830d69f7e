"""relabel_dataset: the table it builds means what Algorithm 1 says."""

from __future__ import annotations

import numpy as np
import pytest

import cqdt
from cqdt.relabel import KIND_AUGMENTED, KIND_ORIGINAL, KIND_RELABELED

from relabel_reference import offsets_ref, pf_ref, random_dataset, relabel_all_ref, rtg_ref


def _critics(rng, d, m=3):
    off = offsets_ref(d["terminals"], d["timeouts"])
    true_r, true_c = rtg_ref(d["rewards"], off), rtg_ref(d["costs"], off)
    n = len(true_r)
    q_r = np.stack([true_r + rng.normal(k, 1.0, n) for k in range(m)]).astype(np.float32)
    q_c = np.stack([true_c + rng.normal(-k, 1.0, n) for k in range(m)]).astype(np.float32)
    return off, true_r, true_c, q_r, q_c


def test_table_semantics_joint_paper_pf():
    rng = np.random.default_rng(0)
    d = random_dataset(rng, n_traj=40)
    off, true_r, true_c, q_r, q_c = _critics(rng, d)
    out = cqdt.relabel_dataset(d, q_r, q_c, pf_samples=25, seed=5)
    n_raw = len(off) - 1
    assert out.n_traj == 2 * n_raw + 25
    assert out.stats["originals"] == n_raw and out.stats["augmented"] == 25
    # Originals: plain suffix sums.
    for j in np.flatnonzero(out.kind == KIND_ORIGINAL):
        s = out.source[j]
        rt, ct = out.labels(j)
        np.testing.assert_array_equal(rt, true_r[off[s] : off[s + 1]])
        np.testing.assert_array_equal(ct, true_c[off[s] : off[s + 1]])
    # Relabeled copies: Algorithm 2 with the critic row chosen by Algorithm 1 line 8.
    starts = off[:-1]
    kappa = np.argmin(np.abs(q_c[:, starts] - true_c[starts]), axis=0)
    sel_r = q_r[kappa.repeat(np.diff(off)), np.arange(len(true_r))]
    sel_c = q_c[kappa.repeat(np.diff(off)), np.arange(len(true_r))]
    want_r, want_c = relabel_all_ref(d["rewards"], d["costs"], sel_r, sel_c, off)
    rel = np.flatnonzero(out.kind == KIND_RELABELED)
    np.testing.assert_array_equal(out.kappa_index[rel], kappa)
    for j in rel:
        s = out.source[j]
        rt, ct = out.labels(j)
        np.testing.assert_array_equal(rt, want_r[off[s] : off[s + 1]])
        np.testing.assert_array_equal(ct, want_c[off[s] : off[s + 1]])
    assert out.stats["kappa_histogram"] == np.bincount(kappa, minlength=3).tolist()
    # Augmented: shifted copies of the safe Pareto trajectory for the drawn cost.
    union = out.kind != KIND_AUGMENTED
    R_u, C_u = out.initial_returns()[union], out.initial_costs()[union]
    aug = np.flatnonzero(out.kind == KIND_AUGMENTED)
    for j in aug:
        r0, c0 = out.initial_returns()[j], out.initial_costs()[j]
        assert C_u.min() - 1e-4 <= c0 <= C_u.max() + 1e-4
        assert pf_ref(R_u, C_u, c0 + 1e-4) - 1e-3 <= r0 <= R_u.max() + 1e-3
        # A constant shift of its source copy's labels (original or relabeled).
        rt, ct = out.labels(j)
        a = out.label_start[j]
        np.testing.assert_allclose(
            rt - out.rtg_labels[a : a + len(rt)], out.delta_rtg[j], atol=1e-4
        )
        np.testing.assert_allclose(
            ct - out.ctg_labels[a : a + len(ct)], out.delta_ctg[j], atol=1e-4
        )


def test_modes_none_and_no_pf_is_plain_data():
    rng = np.random.default_rng(1)
    d = random_dataset(rng)
    out = cqdt.relabel_dataset(d, mode="none", pf_method="none")
    assert out.n_traj == out.stats["trajectories_in"]
    assert (out.kind == KIND_ORIGINAL).all()
    assert out.rtg_labels.shape == d["rewards"].shape


def test_keep_unchanged_false_skips_identical_copies():
    rng = np.random.default_rng(2)
    d = random_dataset(rng)
    _, true_r, true_c, _, _ = _critics(rng, d, m=1)
    q_r = np.full((1, len(true_r)), -1e6, np.float32)
    out = cqdt.relabel_dataset(d, q_r, true_c[None], pf_method="none", keep_unchanged=False)
    assert out.stats["relabeled_steps"] == 0 and out.stats["relabeled_copies"] == 0


def test_osrl_pf_invariants():
    rng = np.random.default_rng(3)
    n_traj = 300
    d = random_dataset(rng, n_traj=n_traj, max_len=5, min_len=5)
    d["rewards"] = (rng.uniform(0, 100, n_traj).repeat(5) / 5).astype(np.float32)
    d["costs"] = (rng.integers(0, 40, n_traj).repeat(5) / 5).astype(np.float32)
    out = cqdt.relabel_dataset(d, mode="none", pf_method="osrl", seed=1)
    s = out.stats
    assert s["augmented"] == int(0.2 * s["pf_filtered"])
    aug = np.flatnonzero(out.kind == KIND_AUGMENTED)
    src = out.source[aug]
    src_cost = out.ctg_labels[out.label_start[aug]]
    # OSRL's invariant: the paired trajectory never costs more than its target.
    assert (src_cost <= out.initial_costs()[aug] + 1e-4).all()
    # Target costs are a linspace over the filtered set's cost range, ascending.
    tc = out.initial_costs()[aug]
    np.testing.assert_allclose(np.diff(tc), np.diff(tc).mean(), atol=1e-3)
    assert len(src) > 0
    coef = np.array(s["pf_coefficients"])
    assert coef.shape == (5,)


def test_osrl_pf_rejects_degenerate_costs():
    rng = np.random.default_rng(4)
    d = random_dataset(rng)
    d["costs"] = np.zeros_like(d["costs"])
    with pytest.raises(cqdt.InvalidDatasetError, match="same cost"):
        cqdt.relabel_dataset(d, mode="none", pf_method="osrl")


def test_results_do_not_depend_on_thread_count():
    rng = np.random.default_rng(5)
    d = random_dataset(rng, n_traj=60)
    _, _, _, q_r, q_c = _critics(rng, d)
    a = cqdt.relabel_dataset(d, q_r, q_c, seed=3, num_threads=1)
    b = cqdt.relabel_dataset(d, q_r, q_c, seed=3, num_threads=2)
    for key in ("rtg_labels", "ctg_labels", "source", "label_start", "delta_rtg", "delta_ctg"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
    c = cqdt.relabel_dataset(d, q_r, q_c, seed=4)
    assert not np.array_equal(a.delta_rtg, c.delta_rtg)


def test_tail_drop_reports_and_accepts_full_length_critics():
    rng = np.random.default_rng(6)
    d = random_dataset(rng)
    n = len(d["rewards"])
    d["terminals"][-1] = d["timeouts"][-1] = False
    q = np.zeros((1, n), np.float32)
    with pytest.raises(cqdt.InvalidDatasetError, match="missing final flag"):
        cqdt.relabel_dataset(d, q, q)
    out = cqdt.relabel_dataset(d, q, q, tail="drop")
    assert out.stats["dropped_tail_steps"] > 0
    assert out.stats["steps"] + out.stats["dropped_tail_steps"] == n
