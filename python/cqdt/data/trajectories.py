"""Per-trajectory views of a flat DSRL dataset, vectorized with NumPy.

A trajectory ends at a row whose `terminals` or `timeouts` flag is set (DSRL). These helpers
are the NumPy twins of the Rust core's `episode_offsets`, used by the data layer so it does not
depend on the extension being built.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import numpy.typing as npt

from cqdt.errors import InvalidDatasetError

Dataset = dict[str, np.ndarray]


def episode_offsets(terminals: npt.ArrayLike, timeouts: npt.ArrayLike) -> np.ndarray:
    """int64 offsets [n_traj + 1] of the trajectories; raises if rows follow the last flag."""
    done = np.asarray(terminals, dtype=bool) | np.asarray(timeouts, dtype=bool)
    ends = np.flatnonzero(done) + 1
    n = done.shape[0]
    if n and (ends.size == 0 or ends[-1] != n):
        last = int(ends[-1]) if ends.size else 0
        raise InvalidDatasetError(
            f"terminals/timeouts: rows {last}..{n - 1} ({n - last} steps) follow the last "
            "terminal or timeout flag; the final trajectory is not closed"
        )
    return np.concatenate(([0], ends)).astype(np.int64)


def offsets_of(data: Mapping[str, np.ndarray]) -> np.ndarray:
    """Offsets of a DSRL dict (see `episode_offsets`)."""
    return episode_offsets(data["terminals"], data["timeouts"])


def trajectory_sums(values: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """float64 sum of `values` over each trajectory (empty trajectories cannot occur)."""
    if offsets.size <= 1:
        return np.zeros(0, dtype=np.float64)
    return np.add.reduceat(np.asarray(values, dtype=np.float64), offsets[:-1])


def trajectory_returns(data: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(reward return, cost return) per trajectory, float64."""
    off = offsets_of(data)
    return trajectory_sums(data["rewards"], off), trajectory_sums(data["costs"], off)


def step_trajectory_ids(offsets: np.ndarray) -> np.ndarray:
    """int64 [N]: the trajectory index of each row."""
    lengths = np.diff(offsets)
    return np.repeat(np.arange(lengths.size, dtype=np.int64), lengths)


def select_trajectories(data: Mapping[str, np.ndarray], keep: npt.ArrayLike) -> Dataset:
    """A new dataset with trajectories `keep` (indices, in the given order) concatenated.

    Every per-row array (first dimension N) is gathered; other entries are copied as they are.
    """
    off = offsets_of(data)
    idx = np.asarray(keep, dtype=np.int64).reshape(-1)
    n_traj = off.size - 1
    if idx.size and (idx.min() < 0 or idx.max() >= n_traj):
        raise InvalidDatasetError(f"trajectory index out of range 0..{n_traj - 1}")
    starts, lengths = off[idx], np.diff(off)[idx]
    total = int(lengths.sum())
    # row r of the output comes from starts[j] + (r - out_start[j]) for its block j
    out_start = np.concatenate(([0], np.cumsum(lengths)[:-1])).astype(np.int64)
    rows = np.arange(total, dtype=np.int64) + np.repeat(starts - out_start, lengths)
    n = int(off[-1])
    out: Dataset = {}
    for key, value in data.items():
        arr = np.asarray(value)
        out[key] = arr[rows] if arr.ndim >= 1 and arr.shape[0] == n else arr.copy()
    return out


def drop_trajectories(data: Mapping[str, np.ndarray], drop: npt.ArrayLike) -> Dataset:
    """A new dataset without the trajectories whose indices are in `drop` (order kept)."""
    n_traj = offsets_of(data).size - 1
    mask = np.ones(n_traj, dtype=bool)
    mask[np.asarray(drop, dtype=np.int64)] = False
    return select_trajectories(data, np.flatnonzero(mask))


def concatenate(parts: Sequence[Mapping[str, np.ndarray]]) -> Dataset:
    """Concatenate datasets with the same keys row-wise (trajectories back to back)."""
    if not parts:
        raise InvalidDatasetError("nothing to concatenate: no dataset parts")
    keys = list(parts[0])
    for i, part in enumerate(parts[1:], start=1):
        if set(part) != set(keys):
            raise InvalidDatasetError(f"part {i} has keys {sorted(part)}, expected {sorted(keys)}")
    return {k: np.concatenate([np.asarray(p[k]) for p in parts], axis=0) for k in keys}
