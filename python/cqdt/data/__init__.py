"""cqdt.data: tasks, DSRL-format datasets, their generation and variants.

Modules (imported lazily, so `import cqdt.data` needs neither pybullet nor torch):
`tasks` (registry, `make_env`, normalized scores), `dsrl` (HDF5 read/validate/write),
`trajectories` (`Trajectories`, the one trajectory index, and per-trajectory views),
`envs` (capture-safe construction, seeding,
sparse-reward and reward-scale wrappers), `controllers` (scripted Car policies), `ppo_lag`
(behaviour-policy learner), `collect` (`cqdt collect`), `filters` (even spread, cost cap),
`transforms` (sub-optimal and sparse variants), `stats` (info and scatter plot).
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY: dict[str, str] = {
    "TaskSpec": "cqdt.data.tasks",
    "BULLET_TASKS": "cqdt.data.tasks",
    "get_task": "cqdt.data.tasks",
    "make_env": "cqdt.data.tasks",
    "normalized_reward": "cqdt.data.tasks",
    "normalized_cost": "cqdt.data.tasks",
    "normalized_score": "cqdt.data.tasks",
    "load_dsrl": "cqdt.data.dsrl",
    "save_dsrl": "cqdt.data.dsrl",
    "validate_dsrl": "cqdt.data.dsrl",
    "find_dsrl_file": "cqdt.data.dsrl",
    "resolve_dataset": "cqdt.data.dsrl",
    "reward_stitch": "cqdt.data.transforms",
    "cost_stitch": "cqdt.data.transforms",
    "sparse_reward": "cqdt.data.transforms",
    "dataset_stats": "cqdt.data.stats",
    "shipped_dataset": "cqdt.data.dsrl",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'cqdt.data' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value
