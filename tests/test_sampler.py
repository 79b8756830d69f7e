"""SequenceSampler: consistent windows, determinism, weights, resumable position."""

from __future__ import annotations

import numpy as np
import pytest

import cqdt
from cqdt.sampler import trajectory_weights

from relabel_reference import random_dataset


def _data(seed=0, **kw):
    rng = np.random.default_rng(seed)
    d = random_dataset(rng, **kw)
    return d, cqdt.relabel_dataset(d, mode="none", pf_method="paper", pf_samples=10, seed=seed)


def test_batch_shapes_dtypes_and_contents():
    d, data = _data(n_traj=30, max_len=15)
    s = cqdt.SequenceSampler(data, 8, seed=1, window="osrl")
    b = s.sample(256)
    assert b["states"].shape == (256, 8, 3) and b["states"].dtype == np.float32
    assert b["actions"].shape == (256, 8, 2)
    assert b["timesteps"].dtype == np.int64 and b["mask"].dtype == np.float32
    assert b["episode_cost"].shape == (256,)
    lengths = data.lengths()
    starts = data.offsets[:-1]
    for i in range(256):
        n = int(b["mask"][i].sum())
        assert (b["mask"][i, :n] == 1).all() and (b["mask"][i, n:] == 0).all()
        # Window rows are real consecutive steps of one trajectory.
        t0 = int(b["timesteps"][i, 0])
        hits = [
            j
            for j in range(data.n_traj)
            if t0 + n <= lengths[j]
            and np.array_equal(
                b["states"][i, :n],
                d["observations"][starts[data.source[j]] + t0 : starts[data.source[j]] + t0 + n],
            )
        ]
        assert hits, f"window {i} is not a slice of any trajectory"
        np.testing.assert_array_equal(b["timesteps"][i], np.arange(t0, t0 + 8))
        # Algorithm 5 consistency.
        rt, ct = b["returns_to_go"][i], b["costs_to_go"][i]
        np.testing.assert_allclose(rt[: n - 1] - rt[1:n], b["rewards"][i, : n - 1], atol=1e-4)
        np.testing.assert_allclose(ct[: n - 1] - ct[1:n], b["costs"][i, : n - 1], atol=1e-4)
        assert (b["states"][i, n:] == 0).all()


def test_full_windows_only_when_long_enough():
    _, data = _data(n_traj=30, min_len=10, max_len=20)
    b = cqdt.SequenceSampler(data, 10, seed=2, window="full").sample(512)
    assert (b["mask"] == 1).all()


def test_short_trajectories_are_left_aligned_and_padded():
    _, data = _data(n_traj=10, min_len=1, max_len=3)
    b = cqdt.SequenceSampler(data, 5, seed=3, window="full").sample(64)
    assert (b["timesteps"][:, 0] == 0).all()
    assert (b["mask"][:, 3:] == 0).all() and (b["mask"][:, 0] == 1).all()


def test_same_seed_same_batches_any_thread_count_and_resume():
    _, data = _data(n_traj=50)
    a = cqdt.SequenceSampler(data, 6, seed=7, weights="cost_linear", num_threads=1)
    b = cqdt.SequenceSampler(data, 6, seed=7, weights="cost_linear", num_threads=2)
    batches_a = [a.sample(128) for _ in range(3)]
    batches_b = [b.sample(128) for _ in range(3)]
    for x, y in zip(batches_a, batches_b, strict=True):
        for k in x:
            np.testing.assert_array_equal(x[k], y[k])
    c = cqdt.SequenceSampler(data, 6, seed=7, weights="cost_linear")
    c.load_state_dict({"seed": 7, "batch_index": 2})
    np.testing.assert_array_equal(c.sample(128)["states"], batches_a[2]["states"])
    other = cqdt.SequenceSampler(data, 6, seed=8).sample(128)
    assert not np.array_equal(other["states"], batches_a[0]["states"])
    with pytest.raises(cqdt.InvalidDatasetError, match="seed"):
        c.load_state_dict({"seed": 1, "batch_index": 0})


def test_cost_linear_weights_never_draw_expensive_trajectories():
    rng = np.random.default_rng(4)
    d = random_dataset(rng, n_traj=40, min_len=4, max_len=4)
    d["costs"][:80] = 30.0  # the first 20 trajectories cost 120 >= 70
    data = cqdt.relabel_dataset(d, mode="none", pf_method="none")
    b = cqdt.SequenceSampler(data, 4, seed=0, weights="cost_linear").sample(2000)
    assert (b["episode_cost"] < 70).all()
    w = cqdt.sampler.trajectory_weights(data, "cost_linear")
    np.testing.assert_allclose(w, np.maximum(0, 70 - data.initial_costs()))
    # Empirical draw frequencies follow the weights.
    u = cqdt.SequenceSampler(data, 4, seed=0, weights=np.r_[np.zeros(39), 1.0]).sample(50)
    assert (u["episode_cost"] == data.initial_costs()[39]).all()


def test_cost_balanced_weights_give_every_cost_bin_equal_mass():
    rng = np.random.default_rng(5)
    d = random_dataset(rng, n_traj=60, min_len=3, max_len=3)
    # Episode costs 0..177 in steps of 3: bins of 10 hold 3 or 4 trajectories; make one bin
    # crowded so the weights must differ.
    per_traj = np.arange(60) * 3.0
    per_traj[:20] = 5.0  # 20 trajectories in bin [0, 10)
    d["costs"] = np.repeat(per_traj / 3.0, 3)
    data = cqdt.relabel_dataset(d, mode="none", pf_method="none")
    w = trajectory_weights(data, "cost_balanced")
    c = data.initial_costs()
    # Slow reference: one over the number of trajectories sharing the bin.
    ref = np.array([1.0 / sum(int(x // 10) == int(y // 10) for y in c) for x in c])
    np.testing.assert_allclose(w, ref)
    bins = np.floor(c / 10)
    mass = [w[bins == b].sum() for b in np.unique(bins)]
    np.testing.assert_allclose(mass, 1.0)
    # Drawn episodes follow: the crowded bin holds 1/n_bins of the draws, not 1/3.
    b = cqdt.SequenceSampler(data, 3, seed=0, weights="cost_balanced").sample(20000)
    share = (b["episode_cost"] < 10).mean()
    assert abs(share - 1 / len(mass)) < 0.02, share
    # Capped: the same weights below OSRL's 70, none above, and nothing dearer is drawn.
    capped = trajectory_weights(data, "cost_balanced_capped")
    np.testing.assert_allclose(capped, np.where(c < 70, ref, 0.0))
    b = cqdt.SequenceSampler(data, 3, seed=0, weights="cost_balanced_capped").sample(5000)
    assert (b["episode_cost"] < 70).all()
    n_cheap_bins = len(np.unique(bins[c < 70]))  # [0, 10) and [60, 70) here
    assert n_cheap_bins == 2
    assert abs((b["episode_cost"] < 10).mean() - 1 / n_cheap_bins) < 0.03


def test_true_costs_are_the_copied_trajectories_episode_costs():
    # Slow reference: each output trajectory's raw steps, summed in a Python loop.
    for seed in range(4):
        _, data = _data(seed, n_traj=25, max_len=9)
        got = data.true_costs()
        ref = [float(data.costs[data.offsets[j] : data.offsets[j + 1]].sum()) for j in data.source]
        np.testing.assert_allclose(got, ref, rtol=1e-6)
        assert got.shape == (data.n_traj,)
        original = data.kind == 0  # an original's label is its true cost, to the bit
        np.testing.assert_array_equal(got[original], data.initial_costs()[original])


def test_weights_on_true_costs_draw_an_understated_copy_as_its_original():
    # Joint relabeling with critics whose Q_c is negative writes CTG labels below 0 on copies
    # of trajectories that really cost 20: label-based balanced weights open a bin for them
    # (the DroneRun ablations at the cpu preset), true-cost weights do not.
    rng = np.random.default_rng(6)
    d = random_dataset(rng, n_traj=20, min_len=4, max_len=4)
    d["costs"] = np.full(80, 5.0, np.float32)  # every episode costs 20
    d["rewards"] = np.ones(80, np.float32)
    q_r = np.full((1, 80), 100.0, np.float32)  # raises every RTG
    q_c = np.full((1, 80), -30.0, np.float32)
    data = cqdt.relabel_dataset(d, q_r, q_c, mode="joint", pf_method="none")
    labels = data.initial_costs()
    assert data.n_traj == 40 and (labels[data.kind != 0] < 0).all()
    np.testing.assert_allclose(data.true_costs(), 20.0)
    by_label = trajectory_weights(data, "cost_balanced")
    by_true = trajectory_weights(data, "cost_balanced", basis="true")
    # By label: two bins ([-30, -20) and [20, 30)) of 20 each, 1/20 a trajectory; by true
    # cost: one bin of 40, so a copy is drawn exactly as often as an original.
    np.testing.assert_allclose(by_label, 1 / 20)
    np.testing.assert_allclose(by_true, 1 / 40)
    capped = trajectory_weights(data, "cost_balanced_capped", basis="true")
    np.testing.assert_allclose(capped, 1 / 40)
    b = cqdt.SequenceSampler(data, 2, seed=0, weights="cost_linear", weights_basis="true")
    np.testing.assert_allclose(b.sample(8)["mask"], 1.0)
    with pytest.raises(cqdt.InvalidDatasetError, match="basis"):
        trajectory_weights(data, "cost_balanced", basis="labels")  # type: ignore[arg-type]


def test_sampler_bad_options():
    _, data = _data()
    with pytest.raises(cqdt.InvalidDatasetError, match="K"):
        cqdt.SequenceSampler(data, 0, seed=0)
    with pytest.raises(cqdt.InvalidDatasetError, match="weights"):
        cqdt.SequenceSampler(data, 3, seed=0, weights=np.zeros(data.n_traj))
    with pytest.raises(cqdt.InvalidDatasetError, match="weights"):
        cqdt.SequenceSampler(data, 3, seed=0, weights=np.ones(3))
    with pytest.raises(cqdt.InvalidDatasetError, match="weights"):
        cqdt.SequenceSampler(data, 3, seed=0, weights="nope")  # type: ignore[arg-type]
    with pytest.raises(cqdt.InvalidDatasetError, match="batch_size"):
        cqdt.SequenceSampler(data, 3, seed=0).sample(0)


def test_preallocated_buffers_give_the_same_batches():
    _, data = _data(n_traj=40)
    a = cqdt.SequenceSampler(data, 5, seed=11, window="osrl")
    b = cqdt.SequenceSampler(data, 5, seed=11, window="osrl")
    buf = b.buffers(64)
    for arr in buf.values():  # buffers are uninitialised: every element must be written
        arr.fill(-7 if arr.dtype == np.int64 else np.nan)
    for _ in range(3):
        want = a.sample(64)
        got = b.sample(64, out=buf)
        assert got is buf
        for key in want:
            np.testing.assert_array_equal(got[key], want[key])
    with pytest.raises(cqdt.InvalidDatasetError, match="buffers hold"):
        b.sample(32, out=buf)
    bad = b.buffers(64)
    bad["states"] = bad["states"][:, :, :2].copy()
    with pytest.raises(ValueError, match="states"):
        b.sample(64, out=bad)


def test_buffers_may_leave_out_what_the_loss_does_not_read():
    _, data = _data(n_traj=40)
    a = cqdt.SequenceSampler(data, 5, seed=3)
    b = cqdt.SequenceSampler(data, 5, seed=3)
    keys = ("states", "actions", "returns_to_go", "costs_to_go", "costs", "timesteps", "mask")
    lean = b.buffers(40, keys=keys)
    assert set(lean) == set(keys)
    want, got = a.sample(40), b.sample(40, out=lean)
    for key in keys:
        np.testing.assert_array_equal(got[key], want[key])
    with pytest.raises(cqdt.InvalidDatasetError, match="always fills"):
        b.buffers(40, keys=("states",))
    with pytest.raises(cqdt.InvalidDatasetError, match="unknown keys"):
        b.buffers(40, keys=(*keys, "next_states"))


def test_read_only_and_shared_buffers_are_errors_not_panics():
    # numpy's own borrow check panicked (PanicException) before the sampler's checks ran.
    _, data = _data(n_traj=10)
    s = cqdt.SequenceSampler(data, 5, seed=0)
    read_only = s.buffers(8)
    read_only["states"].setflags(write=False)
    with pytest.raises(ValueError, match=r'out\["states"\]: not writable'):
        s.sample(8, out=read_only)
    shared = s.buffers(8)
    shared["costs"] = shared["rewards"]  # one array under two keys
    with pytest.raises(ValueError, match=r'out\["costs"\]: .*shared'):
        s.sample(8, out=shared)
