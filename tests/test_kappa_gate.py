"""`max_kappa_error` (a deviation): trajectories whose selected cost critic misses their C_0
keep their plain labels; everything else is Algorithm 2 as published."""

from __future__ import annotations

import numpy as np
import pytest

import cqdt
from cqdt.errors import ConfigError, InvalidDatasetError
from cqdt.relabel import KIND_RELABELED

from relabel_reference import (
    offsets_ref,
    random_dataset,
    relabel_all_ref,
    rtg_ref,
    select_kappa_ref,
    two_trajectories_kappa_case,
)


def _relabeled_labels(out, j):
    rows = np.flatnonzero((out.kind == KIND_RELABELED) & (out.source == j))
    return out.labels(int(rows[0]))


@pytest.mark.parametrize(
    ("gate", "b_relabeled"), [(0.0, True), (5.0, True), (4.0, True), (3.0, False)]
)
def test_hand_worked_gate(gate, b_relabeled):
    d, q_r, q_c = two_trajectories_kappa_case()
    out = cqdt.relabel_dataset(d, q_r, q_c, pf_method="none", max_kappa_error=gate)
    # A (error 0) is relabeled at any gate: R'[0] = 1 + 3, C'[0] = 1 + 0.5.
    rt, ct = _relabeled_labels(out, 0)
    np.testing.assert_array_equal(rt, [4, 1])
    np.testing.assert_array_equal(ct, [1.5, 1])
    rt, ct = _relabeled_labels(out, 1)
    if b_relabeled:  # R'[0] = 0 + 3, C'[0] = 5 + 0.5
        np.testing.assert_array_equal(rt, [3, 0])
        np.testing.assert_array_equal(ct, [5.5, 5])
    else:  # error 4 > 3: B keeps its plain labels
        np.testing.assert_array_equal(rt, [0, 0])
        np.testing.assert_array_equal(ct, [10, 5])
    assert out.stats["relabeled_trajectories"] == (2 if b_relabeled else 1)
    assert out.stats.get("kappa_gated", 0) == (0 if b_relabeled else 1)
    assert list(out.kappa_index[out.kind == KIND_RELABELED]) == [0, 1]


@pytest.mark.parametrize("seed", range(4))
def test_random_gate_matches_reference(seed):
    rng = np.random.default_rng(seed)
    d = random_dataset(rng, n_traj=60)
    off = offsets_ref(d["terminals"], d["timeouts"])
    true_r, true_c = rtg_ref(d["rewards"], off), rtg_ref(d["costs"], off)
    n, m = len(true_r), 4
    q_r = np.stack([true_r + rng.normal(0.5 * k, 2.0, n) for k in range(m)]).astype(np.float32)
    q_c = np.stack([true_c + rng.normal(-k, 2.0, n) for k in range(m)]).astype(np.float32)
    starts = off[:-1]
    kappa = np.asarray(select_kappa_ref(q_c[:, starts], true_c[starts]))
    error = np.abs(q_c[kappa, starts].astype(np.float64) - true_c[starts])
    gate = float(np.median(error))  # about half the trajectories on each side
    rows = kappa.repeat(np.diff(off))
    ref_r, ref_c = relabel_all_ref(
        d["rewards"], d["costs"], q_r[rows, np.arange(n)], q_c[rows, np.arange(n)], off
    )
    out = cqdt.relabel_dataset(d, q_r, q_c, pf_method="none", max_kappa_error=gate)
    gated = 0
    for j in range(len(starts)):
        a, b = off[j], off[j + 1]
        rt, ct = _relabeled_labels(out, j)
        if error[j] > gate:
            gated += 1
            np.testing.assert_array_equal(rt, true_r[a:b])
            np.testing.assert_array_equal(ct, true_c[a:b])
        else:
            np.testing.assert_array_equal(rt, ref_r[a:b])
            np.testing.assert_array_equal(ct, ref_c[a:b])
    assert 0 < gated < len(starts)
    assert out.stats["kappa_gated"] == gated
    # Off (0) is the published rule bit for bit.
    plain = cqdt.relabel_dataset(d, q_r, q_c, pf_method="none")
    np.testing.assert_array_equal(plain.rtg_labels[n:], np.asarray(ref_r, np.float32))


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf"), "x"])
def test_bad_gate_is_refused(bad):
    d, q_r, q_c = two_trajectories_kappa_case()
    with pytest.raises(InvalidDatasetError, match="max_kappa_error"):
        cqdt.relabel_dataset(d, q_r, q_c, max_kappa_error=bad)


def test_gate_needs_the_joint_relabel():
    d, q_r, q_c = two_trajectories_kappa_case()
    with pytest.raises(InvalidDatasetError, match="max_kappa_error"):
        cqdt.relabel_dataset(d, q_r[:1], q_c[:1], mode="reward_only", max_kappa_error=1.0)


def test_train_config_refuses_gate_outside_cqdt():
    from cqdt.pipeline import check_relabel_rule
    from cqdt.presets import TrainConfig

    check_relabel_rule(TrainConfig(algo="cqdt").replace(max_kappa_error=20.0))
    with pytest.raises(ConfigError, match="max-kappa-error"):
        check_relabel_rule(TrainConfig(algo="cdt").replace(max_kappa_error=20.0))
    with pytest.raises(ConfigError, match="max_kappa_error"):
        check_relabel_rule(TrainConfig(algo="cqdt").replace(max_kappa_error=-1.0))


def test_pipeline_forwards_the_gate():
    from cqdt.pipeline import relabel_for_task

    d, q_r, q_c = two_trajectories_kappa_case()
    out = relabel_for_task(
        None, d, q_r, q_c, mode="joint", method="none", seed=0, max_kappa_error=3.0
    )
    assert out.stats["kappa_gated"] == 1 and out.stats["relabeled_trajectories"] == 1


def test_relabel_command_takes_the_gate(capsys):
    import json

    from cqdt.cli import main

    assert main(["relabel", "--demo", "4000", "--max-kappa-error", "2"]) == 0
    stats = json.loads(capsys.readouterr().out)
    # the demo's noisy oracle critics miss 2 of its 20 trajectories by more than 2
    assert stats["max_kappa_error"] == 2.0 and stats["kappa_gated"] > 0
    assert stats["relabeled_trajectories"] == stats["trajectories_in"] - stats["kappa_gated"]
    # no cost critic to gate by: refused with the reason
    assert (
        main(["relabel", "--demo", "4000", "--mode", "reward_only", "--max-kappa-error", "2"]) == 2
    )
    assert "--max-kappa-error" in capsys.readouterr().err
