"""Each bad-input class raises cqdt.InvalidDatasetError naming the problem; no panics."""

from __future__ import annotations

import numpy as np
import pytest

import cqdt

from relabel_reference import random_dataset

E = cqdt.InvalidDatasetError


def _d(seed=0):
    return random_dataset(np.random.default_rng(seed), n_traj=8, max_len=6)


def test_error_hierarchy():
    assert issubclass(E, cqdt.CQDTError) and issubclass(E, ValueError)


def test_length_mismatch():
    with pytest.raises(E, match="timeouts"):
        cqdt.episode_offsets([True, False], [True])
    d = _d()
    d["costs"] = d["costs"][:-1]
    with pytest.raises(E, match="costs"):
        cqdt.relabel_dataset(d, mode="none")
    with pytest.raises(E, match="costs"):
        cqdt.joint_relabel([1, 2], [1], [0, 0], [0, 0], [0, 2])


@pytest.mark.parametrize("key", ["rewards", "costs", "observations", "actions"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_nan_and_inf_in_values(key, bad):
    d = _d()
    d[key] = d[key].copy()
    d[key].reshape(-1)[5] = bad
    with pytest.raises(E, match=rf"{key}.*non-finite"):
        cqdt.relabel_dataset(d, mode="none")


def test_nan_in_critics_and_labels():
    d = _d()
    n = len(d["rewards"])
    q = np.zeros((2, n), np.float32)
    q[1, 3] = np.nan
    with pytest.raises(E, match="q_c.*non-finite"):
        cqdt.relabel_dataset(d, np.zeros((2, n), np.float32), q)
    with pytest.raises(E, match="values.*index 1"):
        cqdt.returns_to_go([1.0, np.nan], [0, 2])


def test_missing_terminal_and_empty():
    with pytest.raises(E, match="missing final flag"):
        cqdt.episode_offsets([False, True, False], [False, False, False])
    off, dropped = cqdt.episode_offsets([False, True, False], [False] * 3, tail="drop")
    assert off.tolist() == [0, 2] and dropped == 1
    with pytest.raises(E, match="empty"):
        cqdt.episode_offsets([], [])
    with pytest.raises(E, match="tail"):
        cqdt.episode_offsets([True], [True], tail="keep")  # type: ignore[arg-type]
    d = {k: v[:0] for k, v in _d().items()}
    with pytest.raises(E, match="empty"):
        cqdt.relabel_dataset(d, mode="none")


def test_k_below_one():
    with pytest.raises(E, match="K"):
        cqdt.consistent_windows([1.0], [0.0], [1.0], [0.0], [0, 1], [0], 0)


def test_oversized_requests_are_errors_not_aborts():
    # These used to panic with "capacity overflow" or abort the process on allocation.
    with pytest.raises(E, match=r"K \(context_len\): 4611686018427387904 is more than"):
        cqdt.consistent_windows([1.0], [0.0], [1.0], [0.0], [0, 1], [0], 2**62)
    starts = np.zeros(2**11, np.int64)
    with pytest.raises(E, match="batch size x K"):
        cqdt.consistent_windows([1.0], [0.0], [1.0], [0.0], [0, 1], starts, 2**20)
    for n in (10**9, 2**63):
        with pytest.raises(E, match=f"pf_samples: {n} is more than"):
            cqdt.relabel_dataset(_d(), mode="none", pf_method="paper", pf_samples=n)


def test_critic_shapes():
    d = _d()
    n = len(d["rewards"])
    with pytest.raises(E, match=r"q_r.*\[m, N\]"):
        cqdt.relabel_dataset(d, np.zeros((2, n + 3), np.float32), np.zeros((2, n), np.float32))
    with pytest.raises(E, match="q_c.*rows"):
        cqdt.relabel_dataset(d, np.zeros((2, n), np.float32), np.zeros((3, n), np.float32))
    with pytest.raises(E, match="q_r.*required"):
        cqdt.relabel_dataset(d)
    with pytest.raises(E, match="q_c_first"):
        cqdt.select_kappa(np.zeros((2, 3)), np.zeros(4))


def test_uncastable_dtypes_and_noncontiguous_inputs():
    with pytest.raises(E, match="values.*dtype"):
        cqdt.returns_to_go(np.array(["a", "b"]), [0, 2])
    with pytest.raises(E, match="values.*dtype"):
        cqdt.returns_to_go(np.array([object(), 1]), [0, 2])
    # Non-contiguous and float64 input: accepted by copying once, same answer.
    v = np.arange(20, dtype=np.float64)[::2]
    np.testing.assert_array_equal(
        cqdt.returns_to_go(v, [0, 4, 10]), cqdt.returns_to_go(np.ascontiguousarray(v), [0, 4, 10])
    )
    # uint8 / float flags are cast like DSRL's loader expects.
    np.testing.assert_array_equal(
        cqdt.episode_offsets(np.array([0, 1], np.uint8), [0.0, 0.0]), [0, 2]
    )


@pytest.mark.parametrize(
    "offsets, match",
    [
        ([1, 4], "must be 0"),
        ([0, 2, 2, 4], "strictly increasing"),
        ([0, 3], "last offset"),
        ([0, -1, 4], "strictly increasing"),
        ([0], "at least 2"),
    ],
)
def test_bad_offsets(offsets, match):
    with pytest.raises(E, match=match):
        cqdt.returns_to_go(np.ones(4, np.float32), offsets)


def test_bad_options():
    d = _d()
    with pytest.raises(E, match="mode"):
        cqdt.relabel_dataset(d, mode="both")  # type: ignore[arg-type]
    with pytest.raises(E, match="pf_method"):
        cqdt.relabel_dataset(d, mode="none", pf_method="x")  # type: ignore[arg-type]
    with pytest.raises(E, match="ctg_floor: expected one of"):
        cqdt.relabel_dataset(d, mode="none", ctg_floor="below")  # type: ignore[arg-type]
    with pytest.raises(E, match="ctg_floor='own' .* needs mode 'joint' or 'separate'"):
        cqdt.relabel_dataset(d, mode="none", ctg_floor="own")
    with pytest.raises(E, match="ctg_floor: expected one of"):
        cqdt.joint_relabel([1.0], [0.0], [0.0], [0.0], [0, 1], ctg_floor="x")  # type: ignore[arg-type]
    with pytest.raises(E, match="pf_samples"):
        cqdt.relabel_dataset(d, mode="none", pf_samples=-1)
    with pytest.raises(E, match="pf_options"):
        cqdt.relabel_dataset(d, mode="none", pf_method="osrl", pf_options={"degree": 2})
    with pytest.raises(E, match="missing key 'timeouts'"):
        cqdt.relabel_dataset({k: v for k, v in d.items() if k != "timeouts"}, mode="none")
    with pytest.raises(E, match="num_threads"):
        cqdt.returns_to_go([1.0], [0, 1], num_threads=0)


def test_an_osrl_share_too_large_to_allocate_is_an_error_not_an_abort():
    # Before the core bounded it, inf panicked and 1e12 aborted the interpreter on allocation.
    from cqdt.data.dsrl import load_dsrl, shipped_dataset
    from cqdt.data.tasks import get_task
    from cqdt.pipeline import pf_options

    data = load_dsrl(shipped_dataset())
    for share in (float("inf"), 1e12, float("nan")):
        opts = pf_options(get_task("DroneRun"), "osrl", share)
        with pytest.raises(E, match="augment_percent"):
            cqdt.relabel_dataset(data, mode="none", pf_method="osrl", pf_options=opts)


def test_joint_relabel_names_the_non_finite_array():
    ok = np.ones(4, np.float32)
    for name in ("rewards", "costs", "q_r", "q_c"):
        args = {"rewards": ok, "costs": ok, "q_r": ok, "q_c": ok}
        bad = ok.copy()
        bad[2] = np.nan
        args[name] = bad
        with pytest.raises(E, match=rf"{name}: non-finite.*index 2"):
            cqdt.joint_relabel(args["rewards"], args["costs"], args["q_r"], args["q_c"], [0, 4])


# One value away from off per option of cqdt.relabel.COST_CRITIC_OPTIONS: a new option
# that reads the cost critic must be added here, and is then refused at every layer.
COST_CRITIC_SETTINGS = {"ctg_floor": "own", "max_kappa_error": 5.0}


def test_every_cost_critic_option_has_a_setting_here():
    from cqdt.relabel import COST_CRITIC_OPTIONS

    assert set(COST_CRITIC_SETTINGS) == set(COST_CRITIC_OPTIONS)


@pytest.mark.parametrize("name", sorted(COST_CRITIC_SETTINGS))
def test_cost_critic_options_need_a_cost_critic(name, capsys):
    """Refused without a joint or separate relabel by relabel_dataset, by TrainConfig
    outside CQDT and by `cqdt relabel` without critics; allowed with one."""
    from cqdt.cli import main
    from cqdt.errors import ConfigError
    from cqdt.pipeline import check_relabel_rule
    from cqdt.presets import TrainConfig

    value = COST_CRITIC_SETTINGS[name]
    d = _d()
    n = d["rewards"].shape[0]
    q = np.zeros((1, n), np.float32)
    for mode in ("reward_only", "none"):
        with pytest.raises(E, match=f"{name}=.* needs mode 'joint' or 'separate', not '{mode}'"):
            cqdt.relabel_dataset(d, q, q, mode=mode, **{name: value})
    cqdt.relabel_dataset(d, q, q, mode="joint", **{name: value})
    check_relabel_rule(TrainConfig(algo="cqdt").replace(**{name: value}))
    for algo in ("cdt", "qdt"):
        with pytest.raises(ConfigError, match=f"--{name.replace('_', '-')} .* --algo cqdt only"):
            check_relabel_rule(TrainConfig(algo=algo).replace(**{name: value}))
    flag = f"--{name.replace('_', '-')}"
    assert main(["relabel", "--demo", "2000", "--mode", "reward_only", flag, str(value)]) == 2
    assert f"{flag} " in capsys.readouterr().err
