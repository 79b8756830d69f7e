"""CriticBank: shapes and units of evaluate(), the policy, and clear errors on bad input."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from test_critics_cmdp import lane_cmdp, single_thread, tiny_config  # noqa: F401

from cqdt.critics import CPQConfig, CriticBank, train_cpq
from cqdt.critics.units import horizon_factor, timed_factor
from cqdt.data.trajectories import Trajectories
from cqdt.errors import CheckpointError, ConfigError, InvalidDatasetError


@pytest.fixture(scope="module")
def run(tmp_path_factory):  # type: ignore[no-untyped-def]
    data = lane_cmdp(16, 6, end="timeout")
    out = tmp_path_factory.mktemp("cpq")
    train_cpq(data, [2.0, 5.0, 9.0], tiny_config(), out, episode_len=6, device="cpu", quiet=True)
    return out, data


def test_evaluate_shapes_units_and_kappas(run) -> None:  # type: ignore[no-untyped-def]
    out, data = run
    bank = CriticBank.load(out)
    assert bank.kappas == (2.0, 5.0, 9.0)
    q_r, q_c = bank.evaluate(data, units="literal", batch_size=7)
    assert q_r.shape == q_c.shape == (3, 96) and q_r.dtype == q_c.dtype == np.float32
    raw_r, raw_c = bank.raw_q(data["observations"], data["actions"])
    np.testing.assert_allclose(q_r, raw_r / bank.config.reward_scale, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(q_c, raw_c / bank.config.cost_scale, rtol=1e-5, atol=1e-6)
    h_r, h_c = bank.evaluate(data, units="horizon")
    _, rem, term = Trajectories.of(data).positions()
    f = horizon_factor(rem, term, bank.config.gamma, bank.config.bootstrap_timeouts)
    np.testing.assert_allclose(h_r, q_r * f, rtol=1e-5)
    np.testing.assert_allclose(h_c, q_c * f, rtol=1e-5)
    # timed: the reward critic as horizon, the cost critic by each trajectory's timing.
    t_r, t_c = bank.evaluate(data, units="timed")
    index = Trajectories.of(data)
    ft = timed_factor(data["costs"], index.offsets, bank.config.gamma, f)
    np.testing.assert_allclose(t_r, h_r, rtol=1e-6)
    np.testing.assert_allclose(t_c, q_c * ft, rtol=1e-5)
    assert (ft != f).any()
    with pytest.raises(InvalidDatasetError, match="costs"):
        bank.evaluate({k: v for k, v in data.items() if k != "costs"}, units="timed")


def test_policy_is_the_deterministic_actor(run) -> None:  # type: ignore[no-untyped-def]
    out, data = run
    bank = CriticBank.load(out)
    obs = data["observations"][:10]
    want = bank.model.actor.deterministic(torch.from_numpy(obs)).numpy()
    for i in range(3):
        act = bank.policy(i)(obs)
        assert act.shape == (10, 1) and act.dtype == np.float32
        np.testing.assert_allclose(act, want[i], rtol=1e-5, atol=1e-6)
    with pytest.raises(IndexError):
        bank.policy(3)
    with pytest.raises(InvalidDatasetError, match=r"obs \[B, 3\]"):
        bank.policy(0)(np.zeros((2, 4), np.float32))


def test_dimension_mismatch_is_named(run) -> None:  # type: ignore[no-untyped-def]
    out, data = run
    bank = CriticBank.load(out)
    bad = dict(data, observations=np.zeros((96, 4), np.float32))
    with pytest.raises(InvalidDatasetError, match="observations have 4 dims.*expects 3"):
        bank.evaluate(bad)
    bad = dict(data, actions=np.zeros((96, 2), np.float32))
    with pytest.raises(InvalidDatasetError, match="actions have 2 dims.*expects 1"):
        bank.evaluate(bad)


def test_other_version_and_other_dataset_are_refused(run, tmp_path) -> None:  # type: ignore[no-untyped-def]
    out, data = run
    meta = json.loads((out / "run.json").read_text())
    copy = tmp_path / "old"
    copy.mkdir()
    (copy / "checkpoint.pt").write_bytes((out / "checkpoint.pt").read_bytes())
    (copy / "run.json").write_text(json.dumps(dict(meta, format_version=99)))
    with pytest.raises(CheckpointError, match="format version 99"):
        CriticBank.load(copy)
    other = dict(data, rewards=data["rewards"] + 1)
    with pytest.raises(CheckpointError, match="dataset_fingerprint"):
        train_cpq(other, [2.0, 5.0, 9.0], tiny_config(), out, episode_len=6, quiet=True)
    middle = data["observations"].copy()  # one observation in the middle: the old
    middle[len(middle) // 2] += 1.0  # checksum (first/last rows only) missed this
    with pytest.raises(CheckpointError, match="dataset_fingerprint"):
        train_cpq(
            dict(data, observations=middle), [2.0, 5.0, 9.0], tiny_config(), out, episode_len=6
        )
    with pytest.raises(CheckpointError, match="not a CPQ run"):
        CriticBank.load(tmp_path / "nothing")


@pytest.mark.parametrize(
    ("kappas", "match"),
    [([], "empty"), ([5.0, -1.0], r"kappas\[1\] = -1.0"), ([float("nan")], "kappas")],
)
def test_bad_kappas(kappas, match, tmp_path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ConfigError, match=match):
        train_cpq(lane_cmdp(4, 3), kappas, tiny_config(), tmp_path, episode_len=3)


def test_nan_and_missing_fields_are_named(tmp_path) -> None:  # type: ignore[no-untyped-def]
    data = lane_cmdp(4, 3)
    data["costs"] = data["costs"].copy()
    data["costs"][7] = np.nan
    with pytest.raises(
        InvalidDatasetError, match=r"costs: non-finite value \(NaN or inf\) at row 7"
    ):
        train_cpq(data, [1.0], tiny_config(), tmp_path, episode_len=3)
    data = lane_cmdp(4, 3)
    del data["timeouts"]
    with pytest.raises(InvalidDatasetError, match="timeouts"):
        train_cpq(data, [1.0], tiny_config(), tmp_path, episode_len=3)


def test_presets_and_config_validation() -> None:
    assert CPQConfig.preset("paper").batch_size == 2048
    assert CPQConfig.preset("cpu-small").batch_size < 2048
    with pytest.raises(ConfigError, match="unknown CPQ preset 'huge'"):
        CPQConfig.preset("huge")
    # every preset of the table resolves; derived ones keep their base's other fields
    from cqdt.critics.config import CPQ_PRESETS

    small = CPQConfig.preset("cpu-small")
    for name in CPQ_PRESETS:
        CPQConfig.preset(name).validate()
    quick = CPQConfig.preset("quickstart")
    assert quick.update_steps == 1500 and quick.actor_hidden == small.actor_hidden
    assert quick.tau == small.tau == 0.01
    # the cpu preset's critics: cpu-small's budget with exactly its four named deviations
    cpu = CPQConfig.preset("cpu")
    changed = {
        f.name: getattr(cpu, f.name)
        for f in dataclasses.fields(CPQConfig)
        if getattr(cpu, f.name) != getattr(small, f.name)
    }
    assert changed == {
        "penalty": "osrl",
        "actor_unsafe": "cost",
        "cost_ensemble": "max",
        "cost_head": "softplus",
    }
    with pytest.raises(ConfigError, match="gamma"):
        tiny_config(gamma=1.0).validate()


def test_options_over_a_preset_parse_as_the_cli_does_and_name_bad_input() -> None:
    import dataclasses

    base = CPQConfig.preset("fast-targets")
    assert base.with_options(()) is base
    got = base.with_options(
        [
            "penalty=osrl",
            "actor-unsafe=cost",
            "tau=0.02",
            "critic_hidden=64 64",
            "bootstrap_timeouts=false",
            "ood_threshold=none",
        ]
    )
    want = dataclasses.replace(
        base,
        penalty="osrl",
        actor_unsafe="cost",
        tau=0.02,
        critic_hidden=(64, 64),
        bootstrap_timeouts=False,
        ood_threshold=None,
    )
    assert got == want and got.update_steps == base.update_steps == 4000
    for bad, match in [
        (["nope=1"], "'nope' is not a CPQ field"),
        (["penalty=nope"], "invalid choice: 'nope'"),
        (["tau=abc"], "invalid float value: 'abc'"),
        (["tau"], "'tau' is not key=value"),
        (["tau="], "'tau=' is not key=value"),
        (["tau=-1"], "tau must be in"),
        (["bootstrap_timeouts=maybe"], "true or false"),
    ]:
        with pytest.raises(ConfigError, match=match):
            base.with_options(bad)


def test_resume_check_reads_missing_config_fields_as_their_defaults() -> None:
    # A run saved before a config field existed ran with its default: resuming with the
    # default is the same run, and only a non-default value is a difference.
    import dataclasses

    from cqdt.critics.checkpoint import meta_differences

    cfg = dataclasses.asdict(CPQConfig.preset("cpu-small"))
    old = {"kappas": [10.0], "config": {k: v for k, v in cfg.items() if k != "actor_bc"}}
    assert meta_differences(old, {"kappas": [10.0], "config": cfg}) == []
    changed = {**cfg, "actor_bc": 2.5}
    assert meta_differences(old, {"kappas": [10.0], "config": changed}) == ["config.actor_bc"]
    assert meta_differences(old, {"kappas": [20.0], "config": cfg}) == ["kappas"]


def test_resume_check_ignores_speed_only_fields() -> None:
    # keep_freed_memory changes how fast updates run, never what they compute.
    import dataclasses

    from cqdt.critics.checkpoint import meta_differences

    cfg = dataclasses.asdict(CPQConfig.preset("cpu-small"))
    faster = {**cfg, "keep_freed_memory": not cfg["keep_freed_memory"]}
    assert meta_differences({"config": cfg}, {"config": faster}) == []
    assert meta_differences({"config": cfg}, {"config": {**faster, "tau": 0.5}}) == ["config.tau"]
