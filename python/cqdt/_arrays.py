"""Input normalisation for the Rust core: one dtype cast and one contiguous copy at most,
with errors that name the field. Inputs are never modified."""

from __future__ import annotations

import operator
from typing import Any, cast

import numpy as np
import numpy.typing as npt

from cqdt.errors import InvalidDatasetError


def _cast(name: str, value: Any, dtype: npt.DTypeLike) -> np.ndarray:
    if value is None:
        raise InvalidDatasetError(f"{name}: missing (got None)")
    arr = np.asarray(value)
    if arr.dtype == object or arr.dtype.kind in "USVM":
        raise InvalidDatasetError(f"{name}: dtype {arr.dtype} cannot be cast to {np.dtype(dtype)}")
    if np.dtype(dtype) == np.bool_ and arr.dtype != np.bool_:
        # 0/1 only, as the file loader demands: 0.5 is not a flag, and != 0 would say True
        bad = np.flatnonzero(~((arr == 0) | (arr == 1)).reshape(-1))
        if bad.size:
            value = arr.reshape(-1)[bad[0]].item()
            raise InvalidDatasetError(
                f"{name}: flag {value!r} at index {int(bad[0])} is not 0 or 1"
            )
        return np.ascontiguousarray(arr != 0)
    if np.dtype(dtype).kind in "iu" and arr.dtype.kind in "fc":
        flat = arr.reshape(-1)
        info = np.iinfo(cast(Any, dtype))
        with np.errstate(invalid="ignore"):
            bad = np.flatnonzero(
                ~np.isfinite(flat)
                | (flat != np.round(flat))
                | (flat < info.min)
                | (flat >= info.max)
            )
        if bad.size:
            raise InvalidDatasetError(
                f"{name}: {flat[bad[0]].item()!r} at index {int(bad[0])} is not an integer "
                f"of {np.dtype(dtype)}"
            )
    return np.ascontiguousarray(arr, dtype=dtype)


def integer(name: str, value: Any, minimum: int | None = None) -> int:
    """`value` as an int, refusing floats (2.5 would silently become 2) and bools."""
    if isinstance(value, bool | np.bool_):
        raise InvalidDatasetError(f"{name}: must be an integer, got {value!r}")
    try:
        out = operator.index(value)
    except TypeError:
        raise InvalidDatasetError(f"{name}: must be an integer, got {value!r}") from None
    if minimum is not None and out < minimum:
        raise InvalidDatasetError(f"{name}: must be >= {minimum}, got {out}")
    return out


def _squeeze_column(name: str, arr: np.ndarray) -> np.ndarray:
    """DSRL files may store [N, 1] columns; accept them like DSRL's loader does."""
    if arr.ndim == 2 and arr.shape[1] == 1:
        return arr[:, 0]
    if arr.ndim != 1:
        raise InvalidDatasetError(
            f"{name}: expected a 1-D array of length N, got shape {arr.shape}"
        )
    return arr


def vector(name: str, value: Any, dtype: npt.DTypeLike, n: int | None = None) -> np.ndarray:
    """A C-contiguous 1-D array of `dtype`, optionally of length `n`."""
    arr = _squeeze_column(name, _cast(name, value, dtype))
    if n is not None and arr.shape[0] != n:
        raise InvalidDatasetError(f"{name}: expected length {n}, got {arr.shape[0]}")
    return arr


def matrix(
    name: str, value: Any, dtype: npt.DTypeLike, rows: int | None = None, cols: int | None = None
) -> np.ndarray:
    """A C-contiguous 2-D array of `dtype` with optional row/column counts."""
    arr = _cast(name, value, dtype)
    if arr.ndim == 1 and cols is None and rows is not None and arr.shape[0] == rows:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise InvalidDatasetError(f"{name}: expected a 2-D array, got shape {arr.shape}")
    if rows is not None and arr.shape[0] != rows:
        raise InvalidDatasetError(f"{name}: expected {rows} rows, got shape {arr.shape}")
    if cols is not None and arr.shape[1] != cols:
        raise InvalidDatasetError(f"{name}: expected {cols} columns, got shape {arr.shape}")
    return np.ascontiguousarray(arr)


def check_finite(name: str, arr: np.ndarray, num_threads: int = 0) -> None:
    """Raise naming the first NaN/inf element's row; float32 arrays are scanned in Rust
    (parallel, no temporary), others with NumPy."""
    if arr.dtype == np.float32 and arr.flags.c_contiguous:
        from cqdt import _relabel

        flat = _relabel.find_non_finite(arr.reshape(-1), num_threads)
    else:
        bad = np.flatnonzero(~np.isfinite(arr.reshape(-1)))
        flat = int(bad[0]) if bad.size else None
    if flat is not None:
        row = flat // max(1, arr.shape[1]) if arr.ndim == 2 else flat
        raise InvalidDatasetError(f"{name}: non-finite value (NaN or inf) at row {row}")


def threads(num_threads: int | None) -> int:
    """Resolve the Rust pool size (None → CQDT_NUM_THREADS or all cores)."""
    from cqdt.runtime import default_num_threads

    if num_threads is None:
        return default_num_threads()
    return integer("num_threads", num_threads, minimum=1)
