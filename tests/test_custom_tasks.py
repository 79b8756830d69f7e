"""Custom tasks: `cqdt.register_task(TaskSpec)` and `--task package.module:attr` train and
evaluate a user's own gymnasium env and DSRL file like a built-in task."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from cli_env import cli_env

import cqdt
from cqdt.data import budget, tasks
from cqdt.errors import ConfigError

MODULE = """
import dataclasses

from cqdt.data import budget

# make=None: the env comes from gymnasium.make(env_id), the generic path
SPEC = dataclasses.replace(budget.budget_task_spec(), name="FromModule", make=None, generate=None)


def spec_factory():
    return dataclasses.replace(SPEC, name="FromFactory")


NOT_A_SPEC = 3
"""


@pytest.fixture
def clean_registry(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(tasks, "_REGISTERED", {})
    monkeypatch.setattr(tasks, "_REFERENCED", {})


@pytest.fixture
def task_module(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    (tmp_path / "my_cqdt_tasks.py").write_text(MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


def _mine(name: str = "MyBudget") -> tasks.TaskSpec:
    return dataclasses.replace(budget.budget_task_spec(), name=name)


@pytest.mark.usefixtures("clean_registry")
def test_register_and_look_up() -> None:
    spec = cqdt.register_task(_mine())
    assert cqdt.get_task("mybudget") is spec and cqdt.get_task(" MyBudget ") is spec
    assert "MyBudget" in tasks.task_names()
    cqdt.register_task(_mine())  # the same values again: fine
    other = dataclasses.replace(_mine(), episode_len=3)
    with pytest.raises(ConfigError, match="already registered"):
        cqdt.register_task(other)
    assert cqdt.register_task(other, replace=True) is cqdt.get_task("MyBudget")
    for builtin in ("CarCircle", "safetycarcircle-v0", "toy", "Budget"):
        with pytest.raises(ConfigError, match="built in"):
            cqdt.register_task(_mine(builtin))


@pytest.mark.usefixtures("clean_registry")
def test_a_bad_spec_names_every_problem() -> None:
    bad = dataclasses.replace(
        _mine("Bad"), episode_len=0, max_reward=1.0, min_reward=1.0, eval_kappas=(np.nan,)
    )
    with pytest.raises(ConfigError) as err:
        cqdt.register_task(bad)
    for problem in ("episode_len", "max_reward must exceed", "eval_kappas"):
        assert problem in str(err.value)
    with pytest.raises(ConfigError, match="env_id or a make"):
        cqdt.register_task(dataclasses.replace(_mine("NoEnv"), env_id="", make=None))
    with pytest.raises(ConfigError, match="must be a cqdt TaskSpec"):
        cqdt.register_task("CarCircle")  # type: ignore[arg-type]


@pytest.mark.usefixtures("clean_registry", "task_module")
def test_reference_resolves_a_spec_or_a_factory() -> None:
    assert cqdt.get_task("my_cqdt_tasks:SPEC").name == "FromModule"
    assert cqdt.get_task("my_cqdt_tasks:spec_factory").name == "FromFactory"
    for ref, message in (
        ("no_such_module_xyz:SPEC", "cannot import"),
        ("my_cqdt_tasks:MISSING", "has no"),
        ("my_cqdt_tasks:NOT_A_SPEC", "must be a cqdt TaskSpec"),
    ):
        with pytest.raises(ConfigError, match=message):
            cqdt.get_task(ref)
    with pytest.raises(ConfigError, match="package.module:attr"):
        cqdt.get_task("NoSuchTask")


@pytest.mark.usefixtures("clean_registry", "task_module")
def test_generic_gymnasium_env_from_env_id() -> None:
    env = cqdt.make_env("my_cqdt_tasks:SPEC", seed=3)
    env.reset(seed=3)
    _, reward, _, truncated, info = env.step(np.array([0.0], np.float32))
    assert isinstance(info["cost"], float) and info["cost"] == pytest.approx(2.5)
    assert reward == pytest.approx(1.0) and not truncated
    spec = dataclasses.replace(_mine("Unknown"), env_id="cqdt/NoSuchEnv-v0", make=None)
    with pytest.raises(ConfigError, match="gymnasium cannot make"):
        cqdt.make_env(spec)


def test_cli_trains_and_evaluates_a_referenced_task(task_module: Path, tmp_path: Path) -> None:
    data = tmp_path / "mine.hdf5"
    cqdt.save_dsrl(data, budget.generate_budget_dataset(n_traj=200))
    out = tmp_path / "run"
    env = {**cli_env(), "PYTHONPATH": f"{task_module}:{cli_env().get('PYTHONPATH', '')}"}
    args = [
        sys.executable, "-m", "cqdt.cli", "train", "--quiet", "--task", "my_cqdt_tasks:SPEC",
        "--dataset", str(data), "--preset", "budget", "--algo", "bc-all", "--update-steps",
        "20", "--eval-episodes", "2", "--device", "cpu", "--out", str(out),
    ]  # fmt: skip
    done = subprocess.run(args, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads((out / "eval.json").read_text())
    assert result["task"] == "FromModule"
    row = result["results"][0]
    assert row["kappa"] == budget.KAPPA and np.isfinite(row["reward"])
