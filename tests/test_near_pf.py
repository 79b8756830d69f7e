"""`pf_method="near"`: Algorithm 4 with its source drawn from the δ-band under the frontier."""

from __future__ import annotations

import numpy as np
import pytest

import cqdt
from cqdt import _relabel
from cqdt.errors import ConfigError, InvalidDatasetError
from cqdt.relabel import KIND_AUGMENTED

from relabel_reference import near_pick_ref, pf_ref, random_dataset


def test_near_pick_hand_worked():
    r = np.array([5, 3, 8, 7, 1], np.float32)
    c = np.array([2, 1, 5, 5, 0.5], np.float32)
    k = np.array([0.1, 1.0, 2.5, 2.5, 6.0, 6.0])
    u = np.array([0.0, 0.9, 0.0, 0.99, 0.0, 0.6])
    # κ = 1: band R ≥ 1 holds {1, 4}; κ = 2.5: R ≥ 3 holds {0, 1}; κ = 6: R ≥ 6 holds {2, 3}.
    got = _relabel.near_frontier_pick(r, c, k, u, 2.0)
    assert got.tolist() == [-1, 4, 0, 1, 2, 3]


@pytest.mark.parametrize("seed", range(4))
def test_near_pick_matches_reference(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 60))
    r = rng.integers(0, 15, n).astype(np.float32)  # integer values: many ties
    c = rng.integers(0, 8, n).astype(np.float32)
    k = rng.uniform(-1, 9, 200)
    u = rng.uniform(0, 1, 200)
    delta = float(rng.choice([0.0, 1.0, 3.5, 20.0]))
    got = _relabel.near_frontier_pick(r, c, k, u, delta)
    want = [near_pick_ref(r, c, kk, uu, delta) for kk, uu in zip(k, u, strict=True)]
    assert got.tolist() == want


def _data(seed=0, n_traj=120):
    return random_dataset(np.random.default_rng(seed), n_traj=n_traj, max_len=20)


def test_zero_band_is_the_listing_and_a_band_spreads_the_copies():
    d = _data()
    paper = cqdt.relabel_dataset(d, mode="none", pf_method="paper", pf_samples=400, seed=3)
    zero = cqdt.relabel_dataset(
        d, mode="none", pf_method="near", pf_samples=400, pf_options={"delta": 0.0}, seed=3
    )
    for name in ("source", "label_start", "delta_rtg", "delta_ctg", "kind"):
        np.testing.assert_array_equal(getattr(zero, name), getattr(paper, name))
    assert cqdt.relabel_dataset(d, mode="none", pf_method="near").stats["pf_near_delta"] == 0.1
    near = cqdt.relabel_dataset(
        d, mode="none", pf_method="near", pf_samples=400, pf_options={"delta": 0.5}, seed=3
    )
    s = near.stats
    assert s["pf_method"] == "near"
    assert s["pf_sources"] > paper.stats["pf_sources"]
    assert s["pf_top_share"] < paper.stats["pf_top_share"]
    # The same (κ_i, ρ_i) draws as the listing: only the sources differ (the start labels
    # are float32 sums of a source label and its shift, so they agree to rounding).
    aug = near.kind == KIND_AUGMENTED
    for start in ("initial_costs", "initial_returns"):
        got, want = getattr(near, start)()[aug], getattr(paper, start)()[aug]
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-5)


def test_every_source_lies_in_the_band_of_its_draw():
    rng = np.random.default_rng(4)
    d = _data(4)
    n = d["rewards"].shape[0]
    q = rng.normal(0, 3, (2, n)).astype(np.float32)
    out = cqdt.relabel_dataset(d, q + 5, q, pf_method="near", pf_options={"delta": 0.2}, seed=1)
    union = out.kind != KIND_AUGMENTED
    R_u, C_u = out.initial_returns()[union], out.initial_costs()[union]
    start_u = out.label_start[union]
    band = out.stats["pf_near_band"]
    assert band == pytest.approx(0.2 * float(np.ptp(R_u)), rel=1e-6)
    for j in np.flatnonzero(~union):
        kappa = float(out.initial_costs()[j])
        pf = pf_ref(R_u, C_u, kappa + 1e-4)
        # Some union row with this row's labels is in the band of this draw.
        rows = np.flatnonzero(start_u == out.label_start[j])
        assert any(C_u[i] <= kappa + 1e-4 and R_u[i] >= pf - band - 1e-3 for i in rows)


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"delta": -0.1}, r"pf_options\['delta'\]"),
        ({"delta": float("nan")}, r"pf_options\['delta'\]"),
        ({"delta": 1.5}, r"pf_options\['delta'\]"),
        ({"width": 0.1}, "unknown keys"),
    ],
)
def test_bad_band_options_are_named(options, match):
    with pytest.raises(InvalidDatasetError, match=match):
        cqdt.relabel_dataset(_data(), mode="none", pf_method="near", pf_options=options)


def test_the_listing_takes_no_options_and_the_train_config_checks_the_band(tmp_path):
    with pytest.raises(InvalidDatasetError, match="not used with pf_method='paper'"):
        cqdt.relabel_dataset(_data(), mode="none", pf_options={"delta": 0.1})
    from cqdt.presets import preset
    from cqdt.train import train

    cfg = preset("toy", task="toy", algo="cqdt", pf_method="near", near_delta=2.0)
    with pytest.raises(ConfigError, match="near_delta"):
        train(cfg.replace(out=str(tmp_path / "run")))


def test_cli_relabel_near(capsys):
    import json

    from cqdt.cli import main

    assert main(["relabel", "--demo", "4000", "--pf", "near", "--near-delta", "0.3"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["pf_method"] == "near" and stats["pf_near_delta"] == 0.3
    assert main(["relabel", "--demo", "4000", "--near-delta", "0.3"]) == 2
