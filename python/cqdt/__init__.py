"""cqdt: Constrained Q-learning Decision Transformer for safe offline RL.

The data path (episode split, joint RTG/CTG relabeling, Pareto-frontier augmentation,
consistent K-windows, batch sampling) runs in the Rust extension `cqdt._relabel`;
critics, the transformer and pybullet evaluation are PyTorch/Python.

Names are resolved lazily so `import cqdt` stays cheap (no torch, no pybullet).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from cqdt.errors import CheckpointError, ConfigError, CQDTError, InvalidDatasetError

__version__ = "0.1.0"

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
    "load_dsrl": "cqdt.data.dsrl",
    "save_dsrl": "cqdt.data.dsrl",
}

__all__ = [
    "CQDTError",
    "CheckpointError",
    "ConfigError",
    "InvalidDatasetError",
    "__version__",
    *_LAZY,
]

if TYPE_CHECKING:  # pragma: no cover - names resolved lazily by __getattr__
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


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'cqdt' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
