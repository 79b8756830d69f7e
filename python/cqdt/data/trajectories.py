"""The trajectory index of a flat DSRL dataset, and per-trajectory views built on it.

A trajectory ends at a row whose `terminals` or `timeouts` flag is set (DSRL). `Trajectories`
is the one place that turns those flags into offsets (through the Rust core's
`episode_offsets`) and into what the layers above need from them: lengths, per-row positions
and steps left, whether each trajectory ends in a true terminal, and what happens to rows
after the last flag. Build it once per dataset and pass it on.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from functools import cached_property
from typing import Literal

import numpy as np
import numpy.typing as npt

from cqdt import _relabel
from cqdt._arrays import vector
from cqdt.errors import InvalidDatasetError

Dataset = dict[str, np.ndarray]
#: What rows after the last flag become: an error, dropped (and counted), or one more
#: trajectory that ends at the last row as if at a timeout (critics scoring a dataset).
Tail = Literal["error", "drop", "open"]


@dataclasses.dataclass(frozen=True, eq=False)
class Trajectories:
    """Offsets [n_traj + 1] (int64), and per trajectory whether it ends in a true terminal."""

    offsets: np.ndarray
    ends_terminal: np.ndarray
    tail: Tail = "error"
    #: rows after the last flag: dropped (tail="drop") or the open last trajectory ("open")
    tail_steps: int = 0

    @classmethod
    def of(cls, data: Mapping[str, npt.ArrayLike], tail: Tail = "error") -> Trajectories:
        """The index of a DSRL dict (only its `terminals` and `timeouts` are read)."""
        for key in ("terminals", "timeouts"):
            if key not in data:
                raise InvalidDatasetError(f"dataset: missing key {key!r}")
        return cls.from_flags(data["terminals"], data["timeouts"], tail)

    @classmethod
    def from_flags(
        cls, terminals: npt.ArrayLike, timeouts: npt.ArrayLike, tail: Tail = "error"
    ) -> Trajectories:
        """The index of DSRL flags. With tail="error", rows after the last flag raise
        `InvalidDatasetError`, naming them."""
        if tail not in ("error", "drop", "open"):
            raise InvalidDatasetError(f"tail: expected 'error', 'drop' or 'open', got {tail!r}")
        term = vector("terminals", terminals, np.bool_)
        tout = vector("timeouts", timeouts, np.bool_, term.shape[0])
        offsets, dropped = _relabel.episode_offsets(term, tout, tail != "error")
        ends_terminal = term[offsets[1:] - 1] if offsets.size > 1 else np.zeros(0, bool)
        if tail == "open" and dropped:
            offsets = np.append(offsets, term.shape[0]).astype(np.int64)
            ends_terminal = np.append(ends_terminal, False)
        return cls(offsets, np.asarray(ends_terminal, bool), tail, int(dropped))

    @property
    def n_traj(self) -> int:
        return int(self.offsets.size - 1)

    @property
    def n_steps(self) -> int:
        """Rows covered by the index (the dataset's rows less a dropped tail)."""
        return int(self.offsets[-1])

    @property
    def starts(self) -> np.ndarray:
        return self.offsets[:-1]

    @cached_property
    def lengths(self) -> np.ndarray:
        return np.diff(self.offsets)

    @cached_property
    def step_ids(self) -> np.ndarray:
        """int64 [n_steps]: the trajectory of each row."""
        return np.repeat(np.arange(self.n_traj, dtype=np.int64), self.lengths)

    def positions(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per row: index t within its trajectory, steps left n = L − t (≥ 1), and whether
        its trajectory ends in a true terminal."""
        ids = self.step_ids
        t = np.arange(self.n_steps, dtype=np.int64) - self.starts[ids]
        return t, (self.lengths[ids] - t).astype(np.int64), self.ends_terminal[ids]

    def sums(self, values: npt.ArrayLike) -> np.ndarray:
        """float64 sum of `values` (one per row) over each trajectory."""
        return trajectory_sums(np.asarray(values)[: self.n_steps], self.offsets)


def offsets_of(data: Mapping[str, np.ndarray]) -> np.ndarray:
    """Offsets of a DSRL dict whose last row is flagged (`Trajectories.of(data).offsets`)."""
    return Trajectories.of(data).offsets


def trajectory_sums(values: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """float64 sum of `values` over each trajectory (empty trajectories cannot occur)."""
    if offsets.size <= 1:
        return np.zeros(0, dtype=np.float64)
    return np.add.reduceat(np.asarray(values, dtype=np.float64), offsets[:-1])


def trajectory_returns(data: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(reward return, cost return) per trajectory, float64."""
    index = Trajectories.of(data)
    return index.sums(data["rewards"]), index.sums(data["costs"])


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
