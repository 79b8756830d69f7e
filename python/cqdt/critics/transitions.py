"""Validation of DSRL-layout dicts for the critics and baselines: shapes, dtypes, finiteness,
in the relabel API's dialect (`cqdt._arrays`)."""

from __future__ import annotations

import zlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from cqdt._arrays import check_finite, matrix, vector
from cqdt.data.dsrl import DSRL_KEYS
from cqdt.errors import InvalidDatasetError

TRANSITION_KEYS = DSRL_KEYS
_MATRIX_KEYS = ("observations", "next_observations", "actions")
_FLAG_KEYS = ("terminals", "timeouts")


def check_arrays(dataset: Mapping[str, Any], keys: Sequence[str]) -> dict[str, np.ndarray]:
    """Return the `keys` of `dataset` as C-contiguous float32 (bool for flags) arrays.

    The same dialect as the relabel API (`cqdt._arrays`): [N, 1] columns are squeezed, flags
    must be 0/1, the first NaN/inf is found by the Rust scan. Raises InvalidDatasetError
    naming the field (and the first bad index) when a key is missing, shapes disagree, the
    dataset is empty, or a value is NaN/inf.
    """
    out: dict[str, np.ndarray] = {}
    n: int | None = None
    for key in keys:
        if key not in dataset:
            raise InvalidDatasetError(f"dataset: missing key {key!r}")
        if key in _MATRIX_KEYS:
            arr = matrix(key, dataset[key], np.float32, rows=n)
        else:
            arr = vector(key, dataset[key], np.bool_ if key in _FLAG_KEYS else np.float32, n)
        if n is None:
            n = int(arr.shape[0])
        if arr.dtype == np.float32:
            check_finite(key, arr)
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
