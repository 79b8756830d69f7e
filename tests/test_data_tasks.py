"""Task registry, DSRL normalized scores, toy-task resolution."""

from __future__ import annotations

import sys
import types

import numpy as np
import pytest

from cqdt.data import tasks
from cqdt.data.tasks import (
    BULLET_TASKS,
    TaskSpec,
    get_task,
    make_env,
    normalized_cost,
    normalized_reward,
    normalized_score,
)
from cqdt.errors import ConfigError


def test_registry_matches_paper_tables() -> None:
    assert set(BULLET_TASKS) == {"CarCircle", "CarRun", "AntRun", "DroneCircle", "DroneRun"}
    dims = {n: (s.episode_len, s.obs_dim, s.act_dim) for n, s in BULLET_TASKS.items()}
    assert dims == {
        "CarCircle": (300, 8, 2),
        "CarRun": (200, 7, 2),
        "AntRun": (200, 33, 8),
        "DroneCircle": (300, 18, 4),
        "DroneRun": (200, 17, 4),
    }
    car = get_task("CarCircle")
    assert car.cpq_kappas == tuple(float(k) for k in range(10, 101, 10))  # Table 4 (10:100, 10)
    assert get_task("DroneRun").cpq_kappas == tuple(float(k) for k in range(15, 136, 15))
    assert car.cost_sweep == (500.0, tuple(float(c) for c in range(0, 121, 10)))  # Table 5
    assert car.robust_targets[0] == (100.0, 90.0) and car.robust_targets[-1] == (550.0, 90.0)
    assert get_task("AntRun").zeroshot_targets[-1] == (900.0, 180.0)  # Table 7 c180r900
    for spec in BULLET_TASKS.values():
        assert len(spec.robust_targets) == len(spec.zeroshot_targets) == 10
        assert spec.dsrl_file.startswith(spec.env_id)
        assert spec.max_cost == float(spec.dsrl_file.split("-")[2])  # file name holds the cap


def test_collect_schedule_is_table2() -> None:
    s = get_task("AntRun").schedule
    assert (s.cost_start, s.cost_end, s.epoch_start, s.epoch_end, s.epochs) == (
        5,
        200,
        400,
        2500,
        2600,
    )
    assert s.cost_limit(0.0) == 5 and s.cost_limit(400 / 2600) == 5
    assert s.cost_limit(1450 / 2600) == pytest.approx(5 + 195 * 0.5)
    assert s.cost_limit(1.0) == 200
    d = get_task("DroneRun").schedule
    assert d.cost_limit(0.0) == 100 and d.cost_limit(1.0) == 5  # the falling schedule


def test_aliases_and_unknown() -> None:
    assert get_task("SafetyCarRun-v0") is BULLET_TASKS["CarRun"]
    assert get_task("offlinedronecircle-v0") is BULLET_TASKS["DroneCircle"]
    spec = BULLET_TASKS["AntRun"]
    assert get_task(spec) is spec
    with pytest.raises(ConfigError, match="unknown task 'CarFly'.*CarCircle"):
        get_task("CarFly")
    with pytest.raises(ConfigError, match="unknown task"):
        make_env("CarFly", 0)


def test_normalized_scores_by_hand() -> None:
    # CarCircle: R_max 534.3060913085938, R_min 3.484419822692871
    r = normalized_reward("CarCircle", 400.0)
    assert r == pytest.approx((400.0 - 3.484419822692871) / (534.3060913085938 - 3.484419822692871))
    assert r == pytest.approx(0.746984536, abs=1e-9)  # dsrl 0.1.0 gives 0.747 (envs.md §4)
    assert normalized_cost(15.0, 20.0) == 0.75
    assert normalized_cost(0.0, 0.0) == 1.0  # e = 1 when κ = 0
    assert normalized_cost(3.0, 0.0) == 4.0
    assert normalized_reward("AntRun", 955.4818725585938) == pytest.approx(1.0)
    assert normalized_reward("AntRun", 0.001767391717990563) == 0.0
    nr, nc = normalized_score(
        "DroneRun", np.array([10.557029724121094, 682.8330078125]), np.array([0.0, 20.0]), 10.0
    )
    np.testing.assert_allclose(nr, [0.0, 1.0])
    np.testing.assert_allclose(nc, [0.0, 2.0])
    with pytest.raises(ConfigError, match="κ"):
        normalized_cost(1.0, -1.0)


def test_toy_task_resolves_lazily(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = []

    def fake_make(*, seed: int) -> str:
        calls.append(seed)
        return f"toy-env-{seed}"

    spec = TaskSpec("Toy", "Toy-v0", 5, 2, 1, 10.0, 0.0, 10.0, (1.0,), make=fake_make)
    module = types.ModuleType("cqdt.data.toy")
    module.toy_task_spec = lambda: spec  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "cqdt.data.toy", module)
    assert get_task("Toy") is spec and get_task("toy") is spec
    assert make_env("Toy", 7) == "toy-env-7" and calls == [7]
    assert "Toy" in tasks.task_names()
