"""Scripted Car controllers do what their parameters say (measured behaviour, not finiteness)."""

from __future__ import annotations

import numpy as np
import pytest

from cqdt.data.controllers import CarParams, make_controller, sample_car_params
from cqdt.data.tasks import make_env
from cqdt.errors import ConfigError

pytestmark = pytest.mark.bullet


def episode(task: str, params: CarParams) -> tuple[float, float]:
    env = make_env(task, seed=0)
    controller = make_controller(task, params, np.random.default_rng(0), 300)
    obs, _ = env.reset(seed=1)
    total_r = total_c = 0.0
    for t in range(300):
        obs, r, terminated, truncated, info = env.step(controller.act(obs, t))
        total_r += r
        total_c += info["cost"]
        if terminated or truncated:
            break
    return total_r, total_c


def test_circle_controller_trades_reward_for_cost() -> None:
    inside = episode("CarCircle", CarParams(speed=3.2, radius=7.0, x_max=5.0))
    outside = episode("CarCircle", CarParams(speed=3.2, radius=7.0, x_max=7.5))
    slow = episode("CarCircle", CarParams(speed=0.8, radius=7.0, x_max=5.0))
    assert inside[0] > 250 and inside[1] < 25  # fast, kept inside |x| <= 6 most of the time
    assert outside[0] > inside[0] + 50 and outside[1] > 80  # crossing the lines pays and costs
    assert slow[0] < inside[0] / 2


def test_run_controller_speed_limit_cliff() -> None:
    safe = episode("CarRun", CarParams(speed=1.2))
    fast = episode("CarRun", CarParams(speed=1.8))
    drift = episode("CarRun", CarParams(speed=1.2, lateral=3.0))
    assert safe[0] > 400 and safe[1] == 0.0
    assert fast[0] > safe[0] and fast[1] > 150  # above 1.5 m/s every step costs
    assert drift[1] > 50  # |y| > 2 costs


def test_parameters_are_seeded_and_tasks_checked() -> None:
    a = sample_car_params("CarCircle", np.random.default_rng([3, 1]), 300)
    b = sample_car_params("CarCircle", np.random.default_rng([3, 1]), 300)
    assert a == b
    with pytest.raises(ConfigError, match="no scripted controller"):
        sample_car_params("AntRun", np.random.default_rng(0), 200)
