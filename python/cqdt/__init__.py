"""cqdt: Constrained Q-learning Decision Transformer for safe offline RL.

The data path (episode split, joint RTG/CTG relabeling, Pareto-frontier augmentation,
consistent K-windows, batch sampling) runs in Rust (`cqdt._relabel`), and so do the
trainer's fused kernels (`cqdt._kernels`), both submodules of the extension
`cqdt._native`; critics, the transformer and pybullet evaluation are PyTorch/Python.

Names are resolved lazily so `import cqdt` stays cheap (no torch, no pybullet).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

# First: loading the extension registers its submodules `cqdt._relabel` and `cqdt._kernels`
# (imported next, to be attributes of the package too); `__version__` is Cargo's.
from cqdt._native import __version__

from cqdt import _kernels, _relabel  # noqa: F401  # isort: skip
from cqdt.errors import (
    CheckpointError,
    ConfigError,
    CQDTError,
    InvalidDatasetError,
    NonFiniteError,
)

_LAZY: dict[str, str] = {
    "episode_offsets": "cqdt.relabel",
    "returns_to_go": "cqdt.relabel",
    "joint_relabel": "cqdt.relabel",
    "select_kappa": "cqdt.relabel",
    "pareto_frontier": "cqdt.relabel",
    "consistent_windows": "cqdt.relabel",
    "relabel_dataset": "cqdt.relabel",
    "RelabeledDataset": "cqdt.relabel",
    "SequenceSampler": "cqdt.sampler",
    "make_env": "cqdt.data.tasks",
    "get_task": "cqdt.data.tasks",
    "register_task": "cqdt.data.tasks",
    "TaskSpec": "cqdt.data.tasks",
    "load_dsrl": "cqdt.data.dsrl",
    "save_dsrl": "cqdt.data.dsrl",
    # the verbs: train and evaluate, critics, sweeps
    "train": "cqdt.train",
    "load_policy": "cqdt.train",
    "preset": "cqdt.presets",
    "TrainConfig": "cqdt.presets",
    "train_cpq": "cqdt.critics",
    "CriticBank": "cqdt.critics",
    "CPQConfig": "cqdt.critics",
    "evaluate_targets": "cqdt.evaluate",
    "run_sweep": "cqdt.sweep",
}

__all__ = [
    "CQDTError",
    "CheckpointError",
    "ConfigError",
    "InvalidDatasetError",
    "NonFiniteError",
    "__version__",
    *_LAZY,
]

if TYPE_CHECKING:  # pragma: no cover - names resolved lazily by __getattr__
    from cqdt.critics import CPQConfig, CriticBank, train_cpq  # noqa: F401
    from cqdt.data.tasks import TaskSpec, get_task, make_env, register_task  # noqa: F401
    from cqdt.evaluate import evaluate_targets  # noqa: F401
    from cqdt.presets import TrainConfig, preset  # noqa: F401
    from cqdt.relabel import (  # noqa: F401
        RelabeledDataset,
        consistent_windows,
        episode_offsets,
        joint_relabel,
        pareto_frontier,
        relabel_dataset,
        returns_to_go,
        select_kappa,
    )
    from cqdt.sampler import SequenceSampler  # noqa: F401
    from cqdt.sweep import run_sweep  # noqa: F401
    from cqdt.train import load_policy, train  # noqa: F401


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'cqdt' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
