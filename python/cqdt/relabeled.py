"""The relabeled trajectory set T' of Algorithm 1 as a table over shared step arrays."""

from __future__ import annotations

import json
import os
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cqdt.errors import InvalidDatasetError

KIND_ORIGINAL, KIND_RELABELED, KIND_AUGMENTED = 0, 1, 2

#: The arrays of the trajectory table, what `save` writes (the step arrays are the dataset's).
TABLE_KEYS = (
    "offsets",
    "rtg_labels",
    "ctg_labels",
    "source",
    "label_start",
    "delta_rtg",
    "delta_ctg",
    "kind",
    "kappa_index",
)


@dataclass(frozen=True)
class RelabeledDataset:
    """The relabeled, augmented trajectory set T' of Algorithm 1, without copies.

    Step arrays are the input's (cast once at most). `rtg_labels`/`ctg_labels` hold label
    sets back to back (set 0: original suffix sums, set 1: relabeled). Output trajectory j
    is raw trajectory `source[j]` with labels `*_labels[label_start[j] + t] + delta_*[j]`.
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    costs: np.ndarray
    offsets: np.ndarray
    rtg_labels: np.ndarray
    ctg_labels: np.ndarray
    source: np.ndarray
    label_start: np.ndarray
    delta_rtg: np.ndarray
    delta_ctg: np.ndarray
    kind: np.ndarray
    kappa_index: np.ndarray
    stats: dict[str, Any] = field(default_factory=dict)

    @property
    def n_traj(self) -> int:
        """Number of output trajectories (originals + relabeled + augmented)."""
        return int(self.source.shape[0])

    @property
    def obs_dim(self) -> int:
        return int(self.observations.shape[1])

    @property
    def act_dim(self) -> int:
        return int(self.actions.shape[1])

    def lengths(self) -> np.ndarray:
        """Length of each output trajectory."""
        raw: np.ndarray = np.diff(self.offsets)
        return np.asarray(raw[self.source])

    def initial_returns(self) -> np.ndarray:
        """RTG at step 0 of each output trajectory (its return label R(τ))."""
        return np.asarray(self.rtg_labels[self.label_start] + self.delta_rtg)

    def initial_costs(self) -> np.ndarray:
        """CTG at step 0 of each output trajectory (its cost label C(τ))."""
        return np.asarray(self.ctg_labels[self.label_start] + self.delta_ctg)

    def true_costs(self) -> np.ndarray:
        """Episode cost of the raw trajectory each output trajectory copies (what its
        actions really cost, whatever its labels say): label set 0's CTG at its first step,
        the core's own suffix sum, so a copy and its original read the same number."""
        return np.asarray(self.ctg_labels[self.offsets[self.source]])

    def true_returns(self) -> np.ndarray:
        """Episode return of the raw trajectory each output trajectory copies: label set 0's
        RTG at its first step (`true_costs`' twin)."""
        return np.asarray(self.rtg_labels[self.offsets[self.source]])

    def labels(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        """The full (RTG, CTG) label sequences of output trajectory `j`."""
        if not 0 <= j < self.n_traj:
            raise IndexError(f"trajectory {j} outside 0..{self.n_traj}")
        length = int(self.lengths()[j])
        a = int(self.label_start[j])
        return (
            self.rtg_labels[a : a + length] + self.delta_rtg[j],
            self.ctg_labels[a : a + length] + self.delta_ctg[j],
        )

    def sampler_arrays(self) -> dict[str, np.ndarray]:
        """The arrays the Rust batch gather borrows."""
        return {
            "observations": self.observations,
            "actions": self.actions,
            "rewards": self.rewards,
            "costs": self.costs,
            "offsets": self.offsets,
            "rtg_labels": self.rtg_labels,
            "ctg_labels": self.ctg_labels,
            "source": self.source,
            "label_start": self.label_start,
            "delta_rtg": self.delta_rtg,
            "delta_ctg": self.delta_ctg,
        }

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the trajectory table and stats (not the step arrays, which are the
        dataset's) to a compressed .npz, atomically."""
        from cqdt.io import atomic_path

        arrays = {key: getattr(self, key) for key in TABLE_KEYS}
        stats = np.frombuffer(json.dumps(self.stats, default=str).encode(), np.uint8)
        with atomic_path(os.fspath(path)) as tmp, open(tmp, "wb") as fh:
            np.savez_compressed(fh, stats_json=stats, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike[str], dataset: Mapping[str, Any]) -> RelabeledDataset:
        """A table written by `save`, over the step arrays of `dataset` (the one it was
        built from); the table is checked against them as the sampler would."""
        try:
            with np.load(path, allow_pickle=False) as z:
                missing = [k for k in TABLE_KEYS if k not in z]
                if missing:
                    raise InvalidDatasetError(f"{path}: not a relabeled table (no {missing})")
                table = {k: z[k] for k in TABLE_KEYS}
                stats = json.loads(bytes(z["stats_json"])) if "stats_json" in z else {}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
            raise InvalidDatasetError(f"{path}: not a readable relabeled table ({err})") from None
        steps = {
            k: np.ascontiguousarray(dataset[k], np.float32)
            for k in ("observations", "actions", "rewards", "costs")
        }
        n = int(table["offsets"][-1]) if table["offsets"].size else 0
        if any(v.shape[0] < n for v in steps.values()):
            raise InvalidDatasetError(f"{path}: its table covers {n} steps, the dataset fewer")
        steps = {k: v[:n] for k, v in steps.items()}  # a dropped tail stays dropped
        out = cls(**steps, **table, stats=stats)
        from cqdt import _relabel

        _relabel.WindowSampler(out.sampler_arrays(), 1, True, 0)  # validates the table
        return out
