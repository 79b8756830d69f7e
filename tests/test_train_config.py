"""TrainConfig's parts: flat names route to their part, config.json is written nested, and
every config.json written while TrainConfig was flat still loads to the same config."""

from __future__ import annotations

import dataclasses
import inspect
import json
from pathlib import Path

import pytest

from cqdt.config import from_dict, load_config, save_config, to_dict
from cqdt.errors import ConfigError
from cqdt.models.cdt import CDT
from cqdt.presets import PARTS, TrainConfig, preset

#: A sweep run's config.json from before the parts were nested, verbatim but for its
#: paths; older still than the last flat layout, so it lacks the fields added since
#: (critics, lr_schedule, mlp_*, gamma, pid): those load at their defaults.
OLD_FLAT = """{
  "action_head_layers": 1, "algo": "cqdt", "attention_dropout": 0.0, "batch_size": 64,
  "bf16": "auto", "checkpoint_every": 500, "clip_grad": 1.0, "compile": false,
  "cost_offset": 50.0, "cost_scale": 0.05, "cost_transform": false, "cpq_preset": "toy",
  "critic_units": "horizon", "critics_dir": "/sw/critics/Toy-original-7e40cd2dbf57b78b",
  "dataset": "", "device": "auto", "embedding_dim": 64, "embedding_dropout": 0.0,
  "eval_envs": 1, "eval_episodes": 1, "eval_every": 0, "eval_kappas": [],
  "eval_targets": "kappas", "init_temperature": 0.1, "kappas": [],
  "keep_freed_memory": true, "keep_unchanged": true,
  "labels": ["task=Toy", "dataset=original", "algo=cqdt", "seed=0"],
  "log_every": 50, "loss_cost_weight": 0.02, "lr": 0.001, "num_heads": 4, "num_layers": 1,
  "num_threads": 1, "out": "/sw/runs/Toy-original-cqdt-s0", "pf": true, "pf_method": "auto",
  "preset": "toy", "residual_dropout": 0.0, "reward_scale": 0.05, "sample_weights": "none",
  "seed": 0, "separate": false, "seq_len": 5, "target_return": null, "task": "Toy",
  "update_steps": 1500, "warmup_steps": 50, "weight_decay": 0.0, "window": "osrl"
}"""


def test_an_old_flat_config_json_loads_to_the_same_config(tmp_path: Path) -> None:
    old = json.loads(OLD_FLAT)
    (tmp_path / "config.json").write_text(OLD_FLAT)
    cfg = load_config(TrainConfig, tmp_path / "config.json")
    flat, defaults = cfg.flat(), TrainConfig().flat()
    assert sorted(flat) == sorted(defaults)
    for name, value in old.items():  # each value in its part, lists as tuples
        assert flat[name] == (tuple(value) if isinstance(value, list) else value), name
    assert all(flat[name] == defaults[name] for name in set(flat) - set(old))  # newer fields
    assert cfg.model.seq_len == 5 and cfg.optim.lr == 0.001 and cfg.runtime.num_threads == 1
    assert cfg.relabel.critics_dir.endswith("7e40cd2dbf57b78b") and cfg.eval.labels[0] == "task=Toy"
    save_config(cfg, tmp_path / "again.json")  # written nested from now on ...
    saved = json.loads((tmp_path / "again.json").read_text())
    parts = {"relabel", "model", "optim", "baselines", "eval", "runtime"}
    assert set(saved) == {*PARTS["run"], *parts} and saved["model"]["seq_len"] == 5
    assert load_config(TrainConfig, tmp_path / "again.json") == cfg  # ... and reads back


def test_nested_round_trip_and_the_flat_form() -> None:
    cfg = preset("cpu-small", algo="qdt", lr=3e-4, labels=("a=b",), mlp_hidden=(8, 8))
    nested = json.loads(json.dumps(to_dict(cfg)))
    assert nested["optim"]["lr"] == 3e-4 and nested["baselines"]["mlp_hidden"] == [8, 8]
    assert nested["algo"] == "qdt" and "lr" not in nested
    assert from_dict(TrainConfig, nested) == cfg
    flat = json.loads(json.dumps(cfg.flat()))  # the layout every earlier run wrote
    assert flat["lr"] == 3e-4 and flat["labels"] == ["a=b"] and "optim" not in flat
    assert from_dict(TrainConfig, flat) == cfg == TrainConfig.from_flat(cfg.flat())


def test_a_flat_override_reaches_its_part() -> None:
    cfg = preset("toy")
    new = cfg.replace(lr=3e-4, seq_len=4, eval_kappas=[1, 2], task="budget")
    assert new.optim == dataclasses.replace(cfg.optim, lr=3e-4)
    assert new.model == dataclasses.replace(cfg.model, seq_len=4)
    assert new.eval.eval_kappas == (1, 2) and new.task == "budget"
    assert (new.relabel, new.baselines, new.runtime) == (cfg.relabel, cfg.baselines, cfg.runtime)
    assert preset("toy", lr=3e-4, seq_len=4).flat() == {**cfg.flat(), "lr": 3e-4, "seq_len": 4}
    assert cfg.replace() == cfg


def test_an_unknown_flat_name_is_a_config_error(tmp_path: Path) -> None:
    cfg = preset("toy")
    with pytest.raises(ConfigError, match=r"unknown TrainConfig fields \['lrr', 'nosuch'\]"):
        cfg.replace(lrr=1e-3, nosuch=1)
    with pytest.raises(ConfigError, match=r"unknown TrainConfig fields \['optim'\]"):
        TrainConfig.from_flat({"optim": {"lr": 1.0}})  # a part is not a flat name
    with pytest.raises(ConfigError, match=r"unknown TrainConfig fields \['nosuch'\]"):
        preset("toy", nosuch=1)
    cases = {
        "nosuch": ({"nosuch": 1}, r"unknown config keys \['nosuch'\]"),
        "wrong part": ({"optim": {"seq_len": 3}}, r"unknown config keys \['optim.seq_len'\]"),
        "twice": ({"lr": 1.0, "optim": {"lr": 2.0}}, "'lr' is given twice"),
        "not an object": ({"optim": 3}, "'optim' must be an object of OptimConfig"),
    }
    for name, (values, message) in cases.items():
        (tmp_path / f"{name}.json").write_text(json.dumps(values))
        with pytest.raises(ConfigError, match=message):
            load_config(TrainConfig, tmp_path / f"{name}.json")


def test_the_model_is_built_from_its_part() -> None:
    cfg = preset("toy", algo="qdt")
    params = inspect.signature(CDT).parameters
    assert set(PARTS["model"]) <= set(params)  # every model field is a CDT keyword
    model = CDT(**dataclasses.asdict(cfg.model), state_dim=15, action_dim=2, episode_len=5)
    assert model.seq_len == cfg.model.seq_len == 5 and model.reward_scale == 0.05
    kwargs = cfg.model_kwargs(15, 2, 5)  # what a checkpoint stores: flat, as before
    assert sorted(kwargs) == sorted(
        ["state_dim", "action_dim", "episode_len", *PARTS["model"], "condition_on_cost"]
    )
    assert kwargs["condition_on_cost"] is False  # QDT's DT does not read the CTG
    assert preset("toy").model_kwargs(15, 2, 5)["condition_on_cost"] is True
    assert CDT(**kwargs).condition_on_cost is False


def test_a_run_folder_with_a_flat_config_json_resumes(tmp_path: Path) -> None:
    from cqdt.train import train

    opts = {"task": "toy", "algo": "cdt", "device": "cpu", "num_threads": 1, "log_every": 1}
    cfg = preset("toy", out=str(tmp_path / "run"), update_steps=2, **opts)
    run = train(cfg, quiet=True, final_eval=False)
    (run / "config.json").write_text(json.dumps(cfg.flat(), indent=2, sort_keys=True))
    with pytest.raises(ConfigError, match=r"different config \(fields \['lr'\]\)"):
        train(cfg.replace(lr=0.5), quiet=True, final_eval=False)
    assert train(cfg.replace(keep_freed_memory=False), quiet=True, final_eval=False) == run
    assert "optim" in json.loads((run / "config.json").read_text())  # rewritten nested


def test_cpq_options_reach_the_critic_bank_a_run_trains(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The CLI flag lands in the relabel part; the bank trainer and the step count of a CPQ
    # run read the preset with the options over it, not the bare preset.
    import argparse

    import numpy as np

    import cqdt.critics
    from cqdt import pipeline
    from cqdt.commands import train as train_cmd
    from cqdt.config import from_namespace
    from cqdt.critics import CPQConfig
    from cqdt.data.tasks import get_task
    from cqdt.train import final_step

    parser = argparse.ArgumentParser()
    train_cmd.add_arguments(parser)
    args = parser.parse_args(
        [
            "--task",
            "CarCircle",
            "--preset",
            "cpu",
            "--cpq-options",
            "penalty=paper",  # not the cpu CPQ preset's own value (osrl)
            "update_steps=7",
            "--out",
            str(tmp_path / "run"),
        ]
    )
    cfg = from_namespace(TrainConfig, args, base=preset("cpu"))
    assert cfg.relabel.cpq_options == ("penalty=paper", "update_steps=7")
    want = CPQConfig.preset("cpu").with_options(["penalty=paper", "update_steps=7"])
    assert cfg.relabel.cpq_preset == "cpu" and want.update_steps == 7
    assert want.penalty != CPQConfig.preset("cpu").penalty
    assert final_step(cfg.replace(algo="cpq")) == want.vae_steps + 7
    seen = []
    monkeypatch.setattr(
        cqdt.critics,
        "train_cpq",
        lambda data, kappas, config, out, **kw: seen.append(config) or out,
    )
    pipeline.train_critics(cfg, get_task("CarCircle"), {"x": np.zeros(1)}, tmp_path, seed=0)
    assert seen == [want]
    with pytest.raises(ConfigError, match="'pennalty' is not a CPQ field"):
        pipeline.train_critics(
            cfg.replace(cpq_options=("pennalty=osrl",)), get_task("CarCircle"), {}, tmp_path, seed=0
        )
