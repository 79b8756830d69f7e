"""Validation of DSRL-layout dicts for the critics: shapes, dtypes, finiteness."""

from __future__ import annotations

import zlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from cqdt.data.dsrl import DSRL_KEYS
from cqdt.errors import InvalidDatasetError

TRANSITION_KEYS = DSRL_KEYS
_MATRIX_KEYS = ("observations", "next_observations", "actions")
_FLAG_KEYS = ("terminals", "timeouts")


def check_arrays(dataset: Mapping[str, Any], keys: Sequence[str]) -> dict[str, np.ndarray]:
    """Return the `keys` of `dataset` as C-contiguous float32 (bool for flags) arrays.

    Raises InvalidDatasetError naming the field (and the first bad index) when a key is
    missing, shapes disagree, the dataset is empty, or a value is NaN/inf.
    """
    out: dict[str, np.ndarray] = {}
    n: int | None = None
    for key in keys:
        if key not in dataset:
            raise InvalidDatasetError(f"dataset is missing the field {key!r}")
        arr = np.asarray(dataset[key])
        if key in _MATRIX_KEYS:
            if arr.ndim != 2:
                raise InvalidDatasetError(f"dataset[{key!r}] must be 2-D [N, dim], got {arr.shape}")
        elif arr.ndim == 2 and arr.shape[1] == 1:
            arr = arr[:, 0]
        elif arr.ndim != 1:
            raise InvalidDatasetError(f"dataset[{key!r}] must be 1-D [N], got shape {arr.shape}")
        if n is None:
            n = arr.shape[0]
        elif arr.shape[0] != n:
            raise InvalidDatasetError(
                f"dataset[{key!r}] has {arr.shape[0]} rows, {keys[0]!r} has {n}"
            )
        if key in _FLAG_KEYS:
            out[key] = np.ascontiguousarray(arr.astype(bool, copy=False))
            continue
        arr = np.ascontiguousarray(arr, dtype=np.float32)
        finite = np.isfinite(arr)
        if not finite.all():
            bad = np.argwhere(~finite)[0]
            raise InvalidDatasetError(
                f"dataset[{key!r}] has a non-finite value {arr[tuple(bad)]} at index "
                f"{tuple(int(i) for i in bad)}"
            )
        out[key] = arr
    if n == 0:
        raise InvalidDatasetError("dataset is empty (0 transitions)")
    if "observations" in out and "next_observations" in out:
        if out["observations"].shape[1] != out["next_observations"].shape[1]:
            raise InvalidDatasetError(
                f"observations have {out['observations'].shape[1]} dims but next_observations "
                f"{out['next_observations'].shape[1]}"
            )
    return out


def check_dims(arrays: Mapping[str, np.ndarray], obs_dim: int, act_dim: int, what: str) -> None:
    """Raise InvalidDatasetError when the data's obs/action dims differ from `what`'s."""
    got_s, got_a = arrays["observations"].shape[1], arrays["actions"].shape[1]
    if got_s != obs_dim:
        raise InvalidDatasetError(
            f"dataset observations have {got_s} dims, {what} expects {obs_dim}"
        )
    if got_a != act_dim:
        raise InvalidDatasetError(f"dataset actions have {got_a} dims, {what} expects {act_dim}")


def fingerprint(arrays: Mapping[str, np.ndarray]) -> str:
    """The content hash of every transition array (all rows), so a resumed run refuses a
    dataset that changed anywhere (`cqdt.data.fingerprint`)."""
    from cqdt.data.fingerprint import content_hash

    return content_hash(arrays)


def legacy_fingerprint(arrays: Mapping[str, np.ndarray]) -> str:
    """The checksum of runs made before `fingerprint` hashed everything (CRC32 of rewards,
    costs, flags and the first/last rows); kept so that those runs still resume."""
    crc = 0
    for key in ("rewards", "costs", "terminals", "timeouts"):
        crc = zlib.crc32(arrays[key].tobytes(), crc)
    for key in ("observations", "actions"):
        crc = zlib.crc32(arrays[key][[0, -1]].tobytes(), crc)
    return f"{crc:08x}"
