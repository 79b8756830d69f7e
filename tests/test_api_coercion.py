"""The Python API applies the file loader's checks: no silent truncation of floats to ints,
no flag that is neither 0 nor 1, no label that overflows float32, no weights that do."""

from __future__ import annotations

import numpy as np
import pytest

import cqdt
from cqdt.errors import InvalidDatasetError
from cqdt.relabel import consistent_windows

from relabel_reference import random_dataset


def _data() -> dict[str, np.ndarray]:
    return random_dataset(np.random.default_rng(0), n_traj=6, max_len=12, min_len=3)


def test_float_flags_other_than_0_and_1_are_refused() -> None:
    data = _data()
    data["terminals"] = data["terminals"].astype(np.float64)
    data["terminals"][2] = 0.5
    with pytest.raises(InvalidDatasetError, match=r"terminals: flag 0\.5 at index 2 is not 0 or 1"):
        cqdt.relabel_dataset(data, mode="none", pf_method="none")
    data["terminals"][2] = 0.0  # an exact 0/1 float array is still a valid flag column
    cqdt.relabel_dataset(data, mode="none", pf_method="none")


@pytest.mark.parametrize("bad", [2.5, True, "3", None])
def test_float_or_odd_counts_are_refused(bad: object) -> None:
    rel = cqdt.relabel_dataset(_data(), mode="none", pf_method="none")
    with pytest.raises(InvalidDatasetError, match="context_len"):
        cqdt.SequenceSampler(rel, bad, seed=0)  # type: ignore[arg-type]
    sampler = cqdt.SequenceSampler(rel, 4, seed=0)
    with pytest.raises(InvalidDatasetError, match="batch_size"):
        sampler.sample(bad)  # type: ignore[arg-type]
    assert sampler.sample(np.int64(3))["mask"].shape == (3, 4)  # numpy ints are ints


def test_float_offsets_and_k_are_refused() -> None:
    r = np.ones(6, np.float32)
    with pytest.raises(InvalidDatasetError, match=r"offsets: 2\.5 at index 1 is not an integer"):
        consistent_windows(r, r, r, r, np.array([0.0, 2.5, 6.0]), [0], 2)
    with pytest.raises(InvalidDatasetError, match="K"):
        consistent_windows(r, r, r, r, np.array([0, 3, 6]), [0], 2.0)
    out = consistent_windows(r, r, r, r, np.array([0.0, 3.0, 6.0]), [0], 2)  # integral floats
    assert out[2].shape == (1, 2)


def test_rewards_whose_sums_overflow_are_refused() -> None:
    data = _data()
    data["rewards"] = np.full_like(data["rewards"], 3e38)  # each finite, the sums are not
    with pytest.raises(InvalidDatasetError, match="suffix sum overflows float32"):
        cqdt.relabel_dataset(data, mode="none", pf_method="none")


def test_weights_that_overflow_are_refused() -> None:
    rel = cqdt.relabel_dataset(_data(), mode="none", pf_method="none")
    with pytest.raises(InvalidDatasetError, match="weights"):
        cqdt.SequenceSampler(rel, 4, seed=0, weights=np.full(rel.n_traj, 1e308))


def test_a_non_finite_cost_offset_is_named() -> None:
    # NaN used to give NaN cost_linear weights and "all sampling weights are zero" for the
    # capped form, neither naming the argument; it is refused whatever the weights.
    rel = cqdt.relabel_dataset(_data(), mode="none", pf_method="none")
    for weights in ("cost_linear", "cost_balanced", "cost_balanced_capped"):
        with pytest.raises(InvalidDatasetError, match="cost_offset"):
            cqdt.SequenceSampler(rel, 4, seed=0, weights=weights, cost_offset=float("nan"))


def test_writes_into_the_table_after_a_sampler_is_built_cannot_reach_it() -> None:
    rel = cqdt.relabel_dataset(_data(), mode="none", pf_method="none")
    sampler = cqdt.SequenceSampler(rel, 4, seed=0)
    before = sampler.sample_at(0, 16)
    rel.source[:] = 10**9  # would be out of bounds
    rel.label_start[:] = -5
    rel.offsets[1:] = 0  # would be garbage windows
    after = sampler.sample_at(0, 16)
    for key in before:
        np.testing.assert_array_equal(before[key], after[key])
