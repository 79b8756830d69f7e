"""Atomic, `weights_only`-loadable training checkpoints, including every RNG stream.

A checkpoint holds only tensors, dicts, lists, tuples and primitives, so `torch.load(...,
weights_only=True)` can read it; NumPy's RNG state is stored as a tensor for that reason.
It is written to a temporary file and renamed (cqdt.io), so a run killed at any moment
(kill -9 included) leaves either the previous checkpoint or the new one, never half of one.
"""

from __future__ import annotations

import hashlib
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


def payload_digest(obj: Any) -> str:
    """BLAKE2b over a checkpoint payload: every tensor's dtype, shape and bytes and every
    primitive, in key order. Stored in the file and checked on load, so a flipped byte
    that still unpickles is caught instead of training on from corrupt weights."""
    digest = hashlib.blake2b(digest_size=16)

    def walk(x: Any) -> None:
        if isinstance(x, torch.Tensor):
            t = x.detach().cpu().contiguous()
            digest.update(f"T{t.dtype}{tuple(t.shape)}".encode())
            digest.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
        elif isinstance(x, dict):
            digest.update(b"D")
            for k in sorted(x, key=str):
                digest.update(repr(k).encode())
                walk(x[k])
        elif isinstance(x, list | tuple):
            digest.update(f"L{len(x)}".encode())
            for v in x:
                walk(v)
        else:
            digest.update(repr(x).encode())

    walk(obj)
    return digest.hexdigest()


def with_digest(payload: dict[str, Any]) -> dict[str, Any]:
    """`payload` plus its `checksum` entry."""
    return {**payload, "checksum": payload_digest(payload)}


def verify_digest(payload: dict[str, Any], path: Path) -> None:
    """CheckpointError if the stored checksum does not match (files without one predate it)."""
    stored = payload.get("checksum")
    if stored is None:
        return
    body = {k: v for k, v in payload.items() if k != "checksum"}
    if payload_digest(body) != stored:
        raise CheckpointError(
            f"{path}: checksum mismatch, the file is corrupt; delete it to restart the run "
            "from scratch, or restore it from a copy"
        )


def save_checkpoint(path: str | Path, trainer_state: dict[str, Any], **extra: Any) -> None:
    """Write `trainer_state` + RNG states + `extra` (primitives/tensors) atomically, with a
    checksum that `load_checkpoint` verifies."""
    payload = {"format": FORMAT, "trainer": trainer_state, "rng": rng_state(), "extra": extra}
    with atomic_path(path) as tmp:
        torch.save(with_digest(payload), tmp)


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
    verify_digest(payload, p)
    return payload


def load_policy_weights(path: str | Path) -> dict[str, Any]:
    """Just the model's state dict from a checkpoint (for evaluation)."""
    weights: dict[str, Any] = load_checkpoint(path)["trainer"]["model"]
    return weights
