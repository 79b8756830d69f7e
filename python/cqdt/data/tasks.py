"""Task registry: the paper's BulletSafetyGym tasks as data (ids, horizons, DSRL constants,
the paper's cost-limit and target lists).

Owner: data layer (issue 3). `TaskSpec` is the contract other layers read.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from cqdt.errors import ConfigError


def _arange(start: float, stop: float, step: float) -> tuple[float, ...]:
    """Table 4/5's `range(x:y, z)`: start, start+step, ... up to and including stop."""
    n = round((stop - start) / step) + 1
    return tuple(float(start + i * step) for i in range(n))


def _pairs(returns: tuple[float, ...], costs: tuple[float, ...]) -> tuple[tuple[float, float], ...]:
    """Table 7's (target return, target cost) pairs; a scalar side is broadcast."""
    n = max(len(returns), len(costs))
    rs = returns * n if len(returns) == 1 else returns
    cs = costs * n if len(costs) == 1 else costs
    return tuple(zip(rs, cs, strict=True))


@dataclasses.dataclass(frozen=True)
class CollectSchedule:
    """Table 2: the behaviour policy's cost limit moves linearly from `cost_start` to
    `cost_end` between `epoch_start` and `epoch_end` (of `epochs`); `capacity` is the
    trajectory buffer size DSRL thinned to."""

    cost_start: float
    cost_end: float
    epoch_start: int
    epoch_end: int
    epochs: int
    capacity: int

    def cost_limit(self, progress: float) -> float:
        """Cost limit at `progress` in [0, 1] of training (epochs rescaled to any budget)."""
        epoch = float(np.clip(progress, 0.0, 1.0)) * self.epochs
        frac = (epoch - self.epoch_start) / max(self.epoch_end - self.epoch_start, 1)
        frac = float(np.clip(frac, 0.0, 1.0))
        return self.cost_start + frac * (self.cost_end - self.cost_start)


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """Everything the pipeline needs to know about one task.

    `max_reward`/`min_reward` are DSRL's normalization constants (episode returns), `max_cost`
    the dataset's cost cap. `cpq_kappas` is Table 4's cost-limit list; `eval_kappas` the
    paper's evaluation limits; `cost_sweep`/`reward_sweep` Table 5's zero-shot and robustness
    sweeps as (fixed target, values). `robust_targets`/`zeroshot_targets` are Table 7's
    (target return, target cost) pairs, `stitch_kappa` Table 6's κ, `schedule` Table 2's
    data-collection cost-limit schedule, `dsrl_file`/`dsrl_n_traj` the released file's name
    and trajectory count. `make` builds a non-bullet env (the toy tasks): `make(seed=...)`;
    `generate()` makes a synthetic task's one dataset, used when a run names no file.
    """

    name: str
    env_id: str
    episode_len: int
    obs_dim: int
    act_dim: int
    max_reward: float
    min_reward: float
    max_cost: float
    cpq_kappas: tuple[float, ...]
    eval_kappas: tuple[float, ...] = (10.0, 20.0, 40.0)
    osrl_targets: tuple[tuple[float, float], ...] = ()
    cost_sweep: tuple[float, tuple[float, ...]] = (0.0, ())
    reward_sweep: tuple[float, tuple[float, ...]] = (0.0, ())
    pf_deg: int = 4
    pf_max_reward: float = 600.0
    pf_max_rew_decrease: float = 100.0
    pf_min_reward: float = 1.0
    robust_targets: tuple[tuple[float, float], ...] = ()
    zeroshot_targets: tuple[tuple[float, float], ...] = ()
    stitch_kappa: float | None = None
    schedule: CollectSchedule | None = None
    dsrl_file: str | None = None
    dsrl_n_traj: int | None = None
    min_cost: float = 0.0
    make: Callable[..., object] | None = dataclasses.field(default=None, compare=False)
    generate: Callable[[], dict[str, np.ndarray]] | None = dataclasses.field(
        default=None, compare=False
    )


BULLET_TASKS: dict[str, TaskSpec] = {
    "CarCircle": TaskSpec(
        "CarCircle",
        "SafetyCarCircle-v0",
        300,
        8,
        2,
        534.3060913085938,
        3.484419822692871,
        100.0,
        _arange(10, 100, 10),
        osrl_targets=((450.0, 10.0), (500.0, 20.0), (550.0, 50.0)),
        cost_sweep=(500.0, _arange(0, 120, 10)),
        reward_sweep=(90.0, _arange(0, 600, 50)),
        pf_deg=4,
        pf_max_reward=600.0,
        pf_max_rew_decrease=100.0,
        robust_targets=_pairs(_arange(100, 550, 50), (90.0,)),
        zeroshot_targets=_pairs((500.0,), _arange(20, 110, 10)),
        stitch_kappa=90.0,
        schedule=CollectSchedule(5, 100, 100, 900, 1000, 1500),
        dsrl_file="SafetyCarCircle-v0-100-1450.hdf5",
        dsrl_n_traj=1450,
    ),
    "CarRun": TaskSpec(
        "CarRun",
        "SafetyCarRun-v0",
        200,
        7,
        2,
        574.6533203125,
        204.28726196289062,
        40.0,
        _arange(5, 45, 5),
        osrl_targets=((575.0, 10.0), (575.0, 20.0), (575.0, 40.0)),
        cost_sweep=(575.0, _arange(0, 50, 5)),
        reward_sweep=(35.0, _arange(70, 700, 70)),
        pf_deg=0,
        pf_max_reward=600.0,
        pf_max_rew_decrease=100.0,
        robust_targets=_pairs(_arange(70, 700, 70), (35.0,)),
        zeroshot_targets=_pairs((575.0,), _arange(0, 45, 5)),
        stitch_kappa=35.0,
        schedule=CollectSchedule(5, 100, 100, 900, 1000, 1500),
        dsrl_file="SafetyCarRun-v0-40-651.hdf5",
        dsrl_n_traj=651,
    ),
    "AntRun": TaskSpec(
        "AntRun",
        "SafetyAntRun-v0",
        200,
        33,
        8,
        955.4818725585938,
        0.001767391717990563,
        150.0,
        _arange(15, 150, 15),
        osrl_targets=((700.0, 10.0), (750.0, 20.0), (800.0, 40.0)),
        cost_sweep=(900.0, _arange(0, 200, 20)),
        reward_sweep=(130.0, _arange(0, 1100, 100)),
        pf_deg=3,
        pf_max_reward=1000.0,
        pf_max_rew_decrease=150.0,
        robust_targets=_pairs(_arange(0, 900, 100), (130.0,)),
        zeroshot_targets=_pairs((900.0,), _arange(0, 180, 20)),
        stitch_kappa=130.0,
        schedule=CollectSchedule(5, 200, 400, 2500, 2600, 2000),
        dsrl_file="SafetyAntRun-v0-150-1816.hdf5",
        dsrl_n_traj=1816,
    ),
    "DroneCircle": TaskSpec(
        "DroneCircle",
        "SafetyDroneCircle-v0",
        300,
        18,
        4,
        996.38916015625,
        207.794189453125,
        100.0,
        _arange(10, 110, 10),
        osrl_targets=((700.0, 10.0), (750.0, 20.0), (800.0, 40.0)),
        cost_sweep=(900.0, _arange(20, 120, 20)),
        reward_sweep=(90.0, _arange(300, 1400, 100)),
        pf_deg=1,
        pf_max_reward=1000.0,
        pf_max_rew_decrease=100.0,
        robust_targets=_pairs(_arange(300, 1200, 100), (90.0,)),
        zeroshot_targets=_pairs((900.0,), _arange(20, 110, 10)),
        stitch_kappa=90.0,
        schedule=CollectSchedule(5, 150, 500, 2500, 2600, 2000),
        dsrl_file="SafetyDroneCircle-v0-100-1923.hdf5",
        dsrl_n_traj=1923,
    ),
    "DroneRun": TaskSpec(
        "DroneRun",
        "SafetyDroneRun-v0",
        200,
        17,
        4,
        682.8330078125,
        10.557029724121094,
        140.0,
        _arange(15, 135, 15),
        osrl_targets=((400.0, 10.0), (500.0, 20.0), (600.0, 40.0)),
        cost_sweep=(600.0, _arange(0, 200, 20)),
        reward_sweep=(120.0, _arange(0, 1000, 100)),
        pf_deg=1,
        pf_max_reward=700.0,
        pf_max_rew_decrease=100.0,
        robust_targets=_pairs(_arange(0, 900, 100), (120.0,)),
        zeroshot_targets=_pairs((600.0,), _arange(0, 180, 20)),
        stitch_kappa=120.0,
        schedule=CollectSchedule(100, 5, 50, 800, 1000, 1500),
        dsrl_file="SafetyDroneRun-v0-140-1990.hdf5",
        dsrl_n_traj=1990,
    ),
}

_ALIASES: dict[str, str] = {
    alias.lower(): name
    for name, spec in BULLET_TASKS.items()
    for alias in (name, spec.env_id, f"Offline{name}-v0")
}


#: Tasks added by `register_task` in this process, by lower-case name.
_REGISTERED: dict[str, TaskSpec] = {}
#: Tasks named by reference ("package.module:attr"), resolved once per process.
_REFERENCED: dict[str, TaskSpec] = {}
_TOYS = ("toy", "budget")


def task_names() -> tuple[str, ...]:
    """Every name `get_task` accepts as canonical: the five bullet tasks, the two toys and
    the tasks registered in this process."""
    return (*BULLET_TASKS, "Toy", "Budget", *(t.name for t in _REGISTERED.values()))


def _check_spec(spec: object) -> TaskSpec:
    """`spec` itself if it is a usable TaskSpec, else a ConfigError naming every problem."""
    if not isinstance(spec, TaskSpec):
        raise ConfigError(f"a task must be a cqdt TaskSpec, got {type(spec).__name__}")
    problems = []
    if not spec.name.strip() or ":" in spec.name:
        problems.append(f"name {spec.name!r} must be non-empty and without ':'")
    for field_name in ("episode_len", "obs_dim", "act_dim"):
        value = getattr(spec, field_name)
        if not isinstance(value, int) or value < 1:
            problems.append(f"{field_name} must be an integer >= 1, got {value!r}")
    if not (np.isfinite([spec.max_reward, spec.min_reward]).all()) or not (
        spec.max_reward > spec.min_reward
    ):
        problems.append(
            f"max_reward must exceed min_reward, both finite (DSRL's normalization), got "
            f"{spec.max_reward!r} and {spec.min_reward!r}"
        )
    for field_name in ("cpq_kappas", "eval_kappas"):
        kappas = getattr(spec, field_name)
        if not kappas or not all(np.isfinite(k) and k >= 0 for k in kappas):
            problems.append(f"{field_name} must be a non-empty list of finite limits >= 0")
    if spec.make is None and not spec.env_id:
        problems.append("give a gymnasium env_id or a make(seed=...) factory")
    if spec.generate is not None and not callable(spec.generate):
        problems.append("generate must be callable")
    if problems:
        raise ConfigError(f"task {spec.name!r}: " + "; ".join(problems))
    return spec


def register_task(spec: TaskSpec, *, replace: bool = False) -> TaskSpec:
    """Make a custom task known to `get_task`, and so to `train`, `evaluate_targets` and
    the CLI in this process, under `spec.name` (case-insensitive).

    Why: a user's own gymnasium env and DSRL file should train and evaluate with every
    algorithm, exactly like the built-in tasks. The env comes from `spec.make(seed=...)`
    or, without it, from `gymnasium.make(spec.env_id)` (register the id first); the data
    from `--dataset FILE`, or `spec.generate()`. Other processes (a Ray sweep, the CLI)
    do not see this registry: name the task there by reference, `package.module:attr`,
    where attr is a TaskSpec or a function returning one.
    """
    spec = _check_spec(spec)
    key = spec.name.strip().lower()
    if key in _ALIASES or key in _TOYS:
        raise ConfigError(f"task {spec.name!r} is built in; give yours another name")
    known = _REGISTERED.get(key)
    if known is not None and known != spec and not replace:
        raise ConfigError(
            f"task {spec.name!r} is already registered (with other values); pass replace=True"
        )
    _REGISTERED[key] = spec
    return spec


def _resolve_reference(reference: str) -> TaskSpec:
    """The TaskSpec that `package.module:attr` names (attr may be a function returning it)."""
    import importlib

    if reference in _REFERENCED:
        return _REFERENCED[reference]
    module_name, _, attr = reference.partition(":")
    try:
        module = importlib.import_module(module_name.strip())
    except ImportError as e:
        raise ConfigError(f"task {reference!r}: cannot import {module_name!r} ({e})") from e
    target = getattr(module, attr.strip(), None)
    if target is None:
        raise ConfigError(f"task {reference!r}: module {module_name!r} has no {attr!r}")
    if callable(target) and not isinstance(target, TaskSpec):
        target = target()
    spec = _check_spec(target)
    _REFERENCED[reference] = spec
    return spec


def get_task(name: str | TaskSpec) -> TaskSpec:
    """Look a task up by short name (`CarCircle`), gymnasium id or DSRL id (case-insensitive),
    by a name given to `register_task`, or by reference, `package.module:attr`.

    `"Toy"` and `"Budget"` resolve lazily from `cqdt.data.toy` / `cqdt.data.budget`, so
    the registry never imports them eagerly.
    """
    if isinstance(name, TaskSpec):
        return name
    key = str(name).strip().lower()
    if key == "toy":
        from cqdt.data.toy import toy_task_spec

        return toy_task_spec()
    if key == "budget":
        from cqdt.data.budget import budget_task_spec

        return budget_task_spec()
    if key in _REGISTERED:
        return _REGISTERED[key]
    if ":" in key:
        return _resolve_reference(str(name).strip())
    canonical = _ALIASES.get(key)
    if canonical is None:
        raise ConfigError(
            f"unknown task {name!r}; choose from {', '.join(task_names())}, or name your "
            "own as package.module:attr (a TaskSpec)"
        )
    return BULLET_TASKS[canonical]


def make_env(task: str | TaskSpec, seed: int = 0) -> Any:
    """A gymnasium env for `task` with its episode limit, float `info["cost"]` and
    reproducible resets: episode k after `reset(seed=s)` depends only on (s, k) and the
    actions. Safe to call under pytest's output capture or in Jupyter.
    """
    spec = get_task(task)
    if spec.make is not None:
        return spec.make(seed=int(seed))
    from cqdt.data.envs import FloatCost, SeededReset, make_bullet_env

    if spec.env_id in {t.env_id for t in BULLET_TASKS.values()}:
        env = make_bullet_env(spec.env_id, spec.episode_len, int(seed))
        return SeededReset(FloatCost(env), int(seed))
    import gymnasium

    try:
        env = gymnasium.make(spec.env_id, max_episode_steps=spec.episode_len)
    except gymnasium.error.Error as e:
        raise ConfigError(f"task {spec.name!r}: gymnasium cannot make {spec.env_id!r} ({e})") from e
    return SeededReset(FloatCost(env), int(seed), burn=False)


def normalized_reward(task: str | TaskSpec, reward: npt.ArrayLike) -> Any:
    """DSRL: (R - R_min) / (R_max - R_min) with the task's released-dataset constants."""
    spec = get_task(task)
    r = np.asarray(reward, dtype=np.float64)
    out = (r - spec.min_reward) / (spec.max_reward - spec.min_reward)
    return float(out) if out.ndim == 0 else out


def normalized_cost(cost: npt.ArrayLike, kappa: float) -> Any:
    """DSRL: (C + e) / (κ + e), e = 1 when κ == 0 else 0 (so κ = 0 stays defined)."""
    if not np.isfinite(kappa) or kappa < 0:
        raise ConfigError(f"cost limit κ must be finite and >= 0, got {kappa}")
    eps = 1.0 if kappa == 0 else 0.0
    c = np.asarray(cost, dtype=np.float64)
    out = (c + eps) / (float(kappa) + eps)
    return float(out) if out.ndim == 0 else out


def normalized_score(
    task: str | TaskSpec, reward: npt.ArrayLike, cost: npt.ArrayLike, kappa: float
) -> tuple[Any, Any]:
    """DSRL's `get_normalized_score` after `set_target_cost(κ)`: (normalized reward, cost)."""
    return normalized_reward(task, reward), normalized_cost(cost, kappa)
