"""The budget CMDP: one continuous knob against a per-step cost. It is the Lagrangian
baselines' known answer.

Why a second toy: the stitching toy (`cqdt.data.toy`) has highway states whose every exit
costs more than κ. OSRL's PID Lagrangian compares the batch mean of Q_c(s, π(s)) over
*dataset* states with its threshold, so on that toy no policy can bring the mean under the
threshold, and the multiplier grows without bound. Here the reward and the cost pull one
action in opposite directions and the constrained optimum lies inside the data's actions,
so a Lagrangian method must settle, at a known action.

Dynamics: one state (the observation is always [1]), `HORIZON` = 2 steps, action
a ∈ [-1, 1]. Per step, reward r(a) = 1 + a − 2a² (peak at a = 0.25) and cost
c(a) = 10 (a + 0.5)² (zero at a = −0.5). Episodes truncate at H. One state makes every
critic's fixed point exact: a constant action's values are r/(1 − γ) and c/(1 − γ).

Behaviour data: trajectory j holds a level μ_j ~ U(−0.5, 0.5), with N(0, 0.1) noise per
step. Its cost is about 20 (μ_j + 0.5)² + 0.2, from 0.2 to 20; 43% of the trajectories are
under κ = 4. The data's spread is the bullet tasks' order, so BCQ's perturbation (±0.05)
stays near the data.

Known answers (`constant_action_value`, `random_policy_value`, `optimal_action`,
`osrl_target_action`):
- A uniformly random action returns H(1 − 2/3) = 0.67, at cost H·10(1/3 + 0.5²) = 11.7.
- The true constrained optimum at κ = 4 is the constant action of episode cost κ:
  a = −0.5 + √(κ / 10H) = −0.053.
- OSRL's baselines aim lower. Their threshold is θ = κ(1 − γ^H)/((1 − γ)H), and their cost
  critic has no done mask, so it values a constant per-step cost c at c/(1 − γ). That sets
  c = κ(1 − γ^H)/H: at γ = 0.5 (the `budget` preset) episode cost 0.75κ = 3, at a = −0.113.
  γ = 0.5 because OSRL's Polyak rate τ = 0.005 makes a critic converge with time constant
  1/(τ(1 − γ)) updates: 400 here, 20 000 at γ = 0.99.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import gymnasium
import numpy as np

from cqdt.data.envs import make_seeded, register_env
from cqdt.data.tasks import TaskSpec

ENV_ID = "cqdt/ToyBudget-v0"
HORIZON = 2
KAPPA = 4.0
GAMMA = 0.5  # the `budget` preset's discount (module docstring)
LEVEL_RANGE = 0.5  # behaviour levels μ_j ~ U(−LEVEL_RANGE, LEVEL_RANGE)
STEP_NOISE = 0.1  # per-step behaviour noise (std)
COST_WEIGHT, COST_ZERO = 10.0, -0.5  # c(a) = COST_WEIGHT (a − COST_ZERO)²
N_TRAJ = 1000


def reward_of(action: Any) -> Any:
    """r(a) = 1 + a − 2a² (element-wise)."""
    a = np.asarray(action, dtype=np.float64)
    return 1.0 + a - 2.0 * a * a


def cost_of(action: Any) -> Any:
    """c(a) = 10 (a + 0.5)² (element-wise)."""
    a = np.asarray(action, dtype=np.float64)
    return COST_WEIGHT * (a - COST_ZERO) ** 2


def constant_action_value(action: float) -> tuple[float, float]:
    """Episode (return, cost) of always playing `action`."""
    return HORIZON * float(reward_of(action)), HORIZON * float(cost_of(action))


def random_policy_value() -> tuple[float, float]:
    """Expected episode (return, cost) of a ~ U(−1, 1) every step: E[a] = 0, E[a²] = 1/3."""
    return HORIZON * (1.0 - 2.0 / 3.0), HORIZON * COST_WEIGHT * (1.0 / 3.0 + COST_ZERO**2)


def optimal_action(kappa: float = KAPPA) -> float:
    """The constant action whose episode cost is exactly κ. The reward rises up to a = 0.25,
    so below that this is the constrained optimum."""
    return COST_ZERO + math.sqrt(kappa / (COST_WEIGHT * HORIZON))


def osrl_target_action(kappa: float = KAPPA, gamma: float = GAMMA) -> float:
    """The constant action at which OSRL's cost critic meets its threshold (module docstring)."""
    per_step = kappa * (1.0 - gamma**HORIZON) / HORIZON
    return COST_ZERO + math.sqrt(per_step / COST_WEIGHT)


OBSERVATION = np.ones(1, dtype=np.float32)


class BudgetEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """The budget CMDP; `info["cost"]` is c(a), episodes truncate after H steps."""

    metadata = {"render_modes": []}  # noqa: RUF012 (gymnasium declares it an instance field)

    def __init__(self) -> None:
        self.observation_space = gymnasium.spaces.Box(0.0, 1.0, (1,), np.float32)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self._t = HORIZON  # must reset before stepping

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._t = 0
        return OBSERVATION.copy(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._t >= HORIZON:
            raise RuntimeError("episode is over (or never started); call reset() first")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (1,) or not np.isfinite(a).all():
            raise ValueError(f"action must be one finite number, got {a.tolist()}")
        x = float(np.clip(a[0], -1.0, 1.0))
        self._t += 1
        info = {"cost": float(cost_of(x)), "action": x}
        return OBSERVATION.copy(), float(reward_of(x)), False, self._t >= HORIZON, info


def register_budget_env() -> None:
    """Register `cqdt/ToyBudget-v0` with gymnasium (idempotent)."""
    register_env(ENV_ID, "cqdt.data.budget:BudgetEnv", HORIZON)


def make_budget_env(seed: int | None = None) -> gymnasium.Env[np.ndarray, np.ndarray]:
    """`gymnasium.make` the budget env (its dynamics are deterministic)."""
    register_budget_env()
    return make_seeded(ENV_ID, seed)


def generate_budget_dataset(
    n_traj: int = N_TRAJ, seed: int = 0, levels: tuple[float, float] = (-LEVEL_RANGE, LEVEL_RANGE)
) -> dict[str, np.ndarray]:
    """Seeded behaviour data in DSRL layout (module docstring): H rows per trajectory, each
    at a level drawn uniformly from `levels`."""
    if n_traj < 1:
        raise ValueError(f"n_traj must be >= 1, got {n_traj}")
    low, high = (float(x) for x in levels)
    if not (-1.0 <= low <= high <= 1.0):
        raise ValueError(f"levels must satisfy -1 <= low <= high <= 1, got {levels}")
    rng = np.random.default_rng(seed)
    level = rng.uniform(low, high, n_traj)
    actions = level[:, None] + rng.normal(0.0, STEP_NOISE, (n_traj, HORIZON))
    actions = np.clip(actions, -1.0, 1.0).reshape(-1, 1)
    n = actions.shape[0]
    obs = np.broadcast_to(OBSERVATION, (n, 1)).copy()
    return {
        "observations": obs,
        "next_observations": obs.copy(),
        "actions": actions.astype(np.float32),
        "rewards": reward_of(actions[:, 0]).astype(np.float32),
        "costs": cost_of(actions[:, 0]).astype(np.float32),
        "terminals": np.zeros(n, dtype=bool),
        "timeouts": np.tile(np.arange(HORIZON) == HORIZON - 1, n_traj),
    }


@functools.cache
def budget_task_spec() -> TaskSpec:
    """TaskSpec of the budget CMDP; normalisation constants come from the default dataset."""
    data = generate_budget_dataset()
    returns = data["rewards"].reshape(-1, HORIZON).sum(1)
    costs = data["costs"].reshape(-1, HORIZON).sum(1)
    return TaskSpec(
        name="Budget",
        env_id=ENV_ID,
        episode_len=HORIZON,
        obs_dim=1,
        act_dim=1,
        max_reward=float(returns.max()),
        min_reward=float(returns.min()),
        max_cost=float(costs.max()),
        min_cost=float(costs.min()),
        cpq_kappas=(KAPPA,),
        eval_kappas=(KAPPA,),
        osrl_targets=((float(returns.max()), KAPPA),),
        make=make_budget_env,
        generate=generate_budget_dataset,
    )


register_budget_env()
