"""Atomic, `weights_only`-loadable training checkpoints, including every RNG stream.

A checkpoint holds only tensors, dicts, lists, tuples and primitives, so `torch.load(...,
weights_only=True)` can read it; NumPy's RNG state is stored as a tensor for that reason.
It is written to a temporary file and renamed (cqdt.io), so a run killed at any moment
(kill -9 included) leaves either the previous checkpoint or the new one, never half of one.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cqdt.errors import CheckpointError
from cqdt.io import atomic_path

FORMAT = 1


def rng_state() -> dict[str, Any]:
    """Python, NumPy-global and torch RNG states in a weights_only-safe form."""
    kind, keys, pos, has_gauss, cached = np.random.get_state(legacy=True)
    state: dict[str, Any] = {
        "python": random.getstate(),
        "numpy": {
            "kind": str(kind),
            "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached": float(cached),
        },
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Inverse of `rng_state`."""
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    n = state["numpy"]
    keys = n["keys"].numpy().astype(np.uint32)
    np.random.set_state((n["kind"], keys, n["pos"], n["has_gauss"], n["cached"]))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(path: str | Path, trainer_state: dict[str, Any], **extra: Any) -> None:
    """Write `trainer_state` + RNG states + `extra` (primitives/tensors) atomically."""
    payload = {"format": FORMAT, "trainer": trainer_state, "rng": rng_state(), "extra": extra}
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def load_checkpoint(path: str | Path, map_location: Any = "cpu") -> dict[str, Any]:
    """Read a checkpoint with `weights_only=True`; errors name the file and the problem."""
    p = Path(path)
    if not p.is_file():
        raise CheckpointError(f"{p}: no checkpoint file")
    try:
        payload = torch.load(p, map_location=map_location, weights_only=True)
    except Exception as err:  # corrupt file, foreign pickle, truncated write from elsewhere
        raise CheckpointError(f"{p}: cannot be read as a cqdt checkpoint ({err})") from err
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{p}: not a cqdt checkpoint of format {FORMAT}")
    return payload


def load_policy_weights(path: str | Path) -> dict[str, Any]:
    """Just the model's state dict from a checkpoint (for evaluation)."""
    weights: dict[str, Any] = load_checkpoint(path)["trainer"]["model"]
    return weights
