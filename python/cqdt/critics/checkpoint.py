"""Run directory layout of a CPQ run and its (atomic, weights-only) checkpoint files.

run_dir/run.json        format version, κ list, dims, seed, dataset checksum, config
run_dir/checkpoint.pt   model + optimizers + RNG + step (rewritten atomically)
run_dir/metrics.csv     MetricsLogger rows (and tb/ for TensorBoard)
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import torch

from cqdt.checkpoint import verify_digest, with_digest
from cqdt.config import result_fields
from cqdt.critics.config import CPQConfig
from cqdt.errors import CheckpointError
from cqdt.io import atomic_path, atomic_write_text

FORMAT_VERSION = 1
RUN_META = "run.json"
CHECKPOINT = "checkpoint.pt"


def write_run_meta(run_dir: Path, meta: dict[str, Any]) -> None:
    atomic_write_text(run_dir / RUN_META, json.dumps(meta, indent=2, sort_keys=True) + "\n")


def read_run_meta(run_dir: str | Path) -> dict[str, Any]:
    """Read run.json; a missing file, bad JSON or another format version is a CheckpointError."""
    path = Path(run_dir) / RUN_META
    if not path.is_file():
        raise CheckpointError(f"{path} not found: {run_dir} is not a CPQ run directory")
    try:
        meta: dict[str, Any] = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise CheckpointError(f"{path} is not valid JSON: {err}") from err
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise CheckpointError(
            f"{path} has format version {version!r}; this cqdt reads version {FORMAT_VERSION}"
        )
    return meta


def meta_differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """Top-level (and config) keys whose values differ, for resume refusal messages.
    Both sides go through JSON first, so a tuple in memory equals its list on disk. A
    config field missing on one side is its default there: a run saved before the field
    existed ran with the default behaviour."""
    old, new = json.loads(json.dumps(old)), json.loads(json.dumps(new))
    defaults = json.loads(json.dumps(dataclasses.asdict(CPQConfig())))
    diffs = []
    for key in sorted(set(old) | set(new)):
        if key == "config":
            a = result_fields(CPQConfig, {**defaults, **old.get(key, {})})
            b = result_fields(CPQConfig, {**defaults, **new.get(key, {})})
            diffs += [f"config.{k}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
        elif old.get(key) != new.get(key):
            diffs.append(key)
    return diffs


def save_checkpoint(run_dir: Path, state: dict[str, Any]) -> None:
    """Write the run's state atomically, with a checksum `load_checkpoint` verifies."""
    with atomic_path(run_dir / CHECKPOINT) as tmp:
        torch.save(with_digest({"format_version": FORMAT_VERSION, **state}), tmp)


def load_checkpoint(run_dir: str | Path) -> dict[str, Any]:
    """Load checkpoint.pt on the CPU with weights_only=True; errors name the file."""
    path = Path(run_dir) / CHECKPOINT
    if not path.is_file():
        raise CheckpointError(f"{path} not found")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # corrupt or foreign pickle: say which file
        raise CheckpointError(f"cannot read {path}: {err}") from err
    if not isinstance(state, dict) or state.get("format_version") != FORMAT_VERSION:
        got = state.get("format_version") if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(
            f"{path} has format version {got!r}; this cqdt reads version {FORMAT_VERSION}"
        )
    verify_digest(state, path)
    return state
