"""Random K-length training windows with consistent RTG/CTG, gathered in Rust.

One `sample()` call returns a dict of NumPy arrays ready for `torch.from_numpy`; the Rust
gather fills them in parallel with the GIL released. Batch `i` of a sampler is a pure
function of (seed, i), so the same seed gives the same batches at any thread count and a
resumed run continues the exact sequence (`state_dict` / `load_state_dict`).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Literal

import numpy as np

from cqdt import _relabel
from cqdt._arrays import integer, threads, vector
from cqdt.errors import InvalidDatasetError
from cqdt.relabeled import RelabeledDataset

Weights = (
    Literal["cost_linear", "cost_inverse", "cost_balanced", "cost_balanced_capped"]
    | np.ndarray
    | None
)
#: Width, in cost units, of the bins that "cost_balanced" weights equally.
COST_BIN_WIDTH = 10.0
#: OSRL's cost offset: "cost_linear" is max(0, offset − C), "cost_balanced_capped" stops there.
OSRL_COST_OFFSET = 70.0
#: Every array a batch can hold (the loss reads a subset: `train_loop.BATCH_KEYS`); the
#: gather skips the optional ones when `out` lacks them.
BUFFER_KEYS = (
    "states",
    "actions",
    "returns_to_go",
    "costs_to_go",
    "rewards",
    "costs",
    "timesteps",
    "mask",
    "episode_cost",
)
OPTIONAL_BUFFER_KEYS = ("rewards", "episode_cost")


def named_weights(
    initial_costs: np.ndarray, weights: str, *, cost_offset: float = OSRL_COST_OFFSET
) -> np.ndarray:
    """The named weights of trajectories with these initial CTGs (see
    `trajectory_weights`); also what the OSRL side-by-side benchmark gives OSRL's sampler."""
    c = np.asarray(initial_costs, np.float64)
    if not np.isfinite(cost_offset):
        raise InvalidDatasetError(f"cost_offset: must be finite, got {cost_offset}")
    if weights == "cost_linear":
        return np.maximum(0.0, cost_offset - c)
    if weights == "cost_inverse":
        return np.where(c > -10.0, 1.0 / np.maximum(c + 10.0, 1e-12), 0.0)
    if weights in ("cost_balanced", "cost_balanced_capped"):
        _, bin_of, count = np.unique(
            np.floor(c / COST_BIN_WIDTH), return_inverse=True, return_counts=True
        )
        w_bal: np.ndarray = 1.0 / count[bin_of]
        if weights == "cost_balanced_capped":
            w_bal = np.where(c < cost_offset, w_bal, 0.0)
        return w_bal
    raise InvalidDatasetError(
        "weights: expected None, 'cost_linear', 'cost_inverse', 'cost_balanced', "
        f"'cost_balanced_capped' or an array, got {weights!r}"
    )


WeightsBasis = Literal["label", "true"]


def trajectory_weights(
    data: RelabeledDataset,
    weights: Weights,
    *,
    cost_offset: float = OSRL_COST_OFFSET,
    basis: WeightsBasis = "label",
) -> np.ndarray | None:
    """Per-trajectory sampling weights. "cost_linear" is OSRL's default max(0, 70 − C_j),
    "cost_inverse" its 1/(C_j + 10), with C_j the trajectory's (relabeled) initial CTG.
    "cost_balanced" (a deviation) gives every bin of `COST_BIN_WIDTH` cost units the same
    mass, split evenly among its trajectories, so every cost level a target may ask for is
    seen as often as any other, however rare it is in the data; "cost_balanced_capped" does
    the same within the support of OSRL's weights (C_j < `cost_offset`) and never draws a
    dearer trajectory. None means uniform over trajectories.

    `basis` (named weights only): "label" reads C_j as above; "true" (a deviation) reads
    the episode cost of the raw trajectory that j copies, so a relabeled copy whose CTG
    label understates its cost is drawn as often as the trajectory it copies, not as a
    member of a rare cheap bin (docs/RESULTS.md, the DroneRun ablations at the cpu preset)."""
    if basis not in ("label", "true"):
        raise InvalidDatasetError(f"basis: expected 'label' or 'true', got {basis!r}")
    if weights is None:
        return None
    if isinstance(weights, str):
        costs = data.initial_costs() if basis == "label" else data.true_costs()
        return named_weights(costs, weights, cost_offset=cost_offset)
    w = vector("weights", weights, np.float64, data.n_traj)
    with np.errstate(over="ignore"):  # an overflowing sum is what is being checked
        total = w.sum()
    if not (np.isfinite(w).all() and (w >= 0).all() and np.isfinite(total)):
        raise InvalidDatasetError(
            "weights: must be finite, >= 0, and sum to a finite number (scale them down)"
        )
    return w


class SequenceSampler:
    """Draws trajectories (uniformly or by weight, O(log n) per draw), then a window start
    (`window="full"`: the paper's Algorithm 5, full windows only; `"osrl"`: any start,
    right-padded), and returns consistent windows of `context_len` steps.

    Keys of each batch: states [B,K,S], actions [B,K,A], returns_to_go and costs_to_go
    [B,K] (raw units), rewards, costs [B,K], timesteps [B,K] int64 (absolute step), mask
    [B,K] float32 (1 valid, 0 pad), episode_cost [B] (the trajectory's initial CTG).
    `rewards` and `episode_cost` are optional: buffers without them (`buffers(B, keys=...)`)
    are not gathered, which is what the CDT trainer does.
    """

    def __init__(
        self,
        data: RelabeledDataset,
        context_len: int,
        *,
        seed: int,
        weights: Weights = None,
        window: Literal["full", "osrl"] = "full",
        cost_offset: float = OSRL_COST_OFFSET,
        weights_basis: WeightsBasis = "label",
        num_threads: int | None = None,
    ) -> None:
        context_len = integer("context_len (K)", context_len, minimum=1)
        if window not in ("full", "osrl"):
            raise InvalidDatasetError(f"window: expected 'full' or 'osrl', got {window!r}")
        self.data = data
        self.context_len = int(context_len)
        self.seed = integer("seed", seed) & (2**64 - 1)
        self.window = window
        self.num_threads = threads(num_threads)
        w = trajectory_weights(data, weights, cost_offset=cost_offset, basis=weights_basis)
        # Rust owns a copy of the trajectory table and the weights, validated once here: a
        # later write into `data.source` or `data.offsets` cannot send the gather out of
        # bounds, nor change what this sampler draws.
        self._native = _relabel.WindowSampler(
            data.sampler_arrays(),
            self.context_len,
            window == "full",
            self.seed,
            None if w is None else np.ascontiguousarray(w),
        )
        self.batch_index = 0

    def buffers(self, batch_size: int, keys: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        """Preallocated batch arrays for `sample(..., out=...)`: reusing them skips the
        allocation (and page faults) of every batch. Only safe when the previous batch is
        no longer in use (e.g. it was copied to the GPU or the update finished).

        `keys`: the arrays the caller reads (all of them by default); `rewards` and
        `episode_cost` may be left out, and are then not gathered at all.

        Uninitialised (`np.empty`): the Rust gather writes every element, padding included,
        so a fresh batch costs no zero-fill pass either."""
        b, k = integer("batch_size", batch_size, minimum=1), self.context_len
        f32 = np.float32
        wanted = set(BUFFER_KEYS if keys is None else keys)
        unknown = wanted - set(BUFFER_KEYS)
        if unknown:
            raise InvalidDatasetError(f"buffers: unknown keys {sorted(unknown)}")
        missing = set(BUFFER_KEYS) - set(OPTIONAL_BUFFER_KEYS) - wanted
        if missing:
            raise InvalidDatasetError(f"buffers: the gather always fills {sorted(missing)}")
        layout: dict[str, tuple[tuple[int, ...], type[np.generic]]] = {
            "states": ((b, k, self.data.obs_dim), f32),
            "actions": ((b, k, self.data.act_dim), f32),
            "returns_to_go": ((b, k), f32),
            "costs_to_go": ((b, k), f32),
            "rewards": ((b, k), f32),
            "costs": ((b, k), f32),
            "timesteps": ((b, k), np.int64),
            "mask": ((b, k), f32),
            "episode_cost": ((b,), f32),
        }
        return {key: np.empty(*layout[key]) for key in BUFFER_KEYS if key in wanted}

    def sample(
        self, batch_size: int, out: dict[str, np.ndarray] | None = None
    ) -> dict[str, np.ndarray]:
        """The next batch of `batch_size` windows (written into `out` when given)."""
        result = self.sample_at(self.batch_index, batch_size, out=out)
        self.batch_index += 1
        return result

    def sample_at(
        self, batch_index: int, batch_size: int, out: dict[str, np.ndarray] | None = None
    ) -> dict[str, np.ndarray]:
        """Batch number `batch_index` (random access; does not move the position)."""
        batch_size = integer("batch_size", batch_size, minimum=1)
        batch_index = integer("batch_index", batch_index, minimum=0)
        if out is None:
            out = self.buffers(batch_size)
        elif out["mask"].shape[0] != batch_size:
            raise InvalidDatasetError(
                f"out: buffers hold {out['mask'].shape[0]} windows, asked for {batch_size}"
            )
        self._native.sample_into(batch_index, out, self.num_threads)
        return out

    def state_dict(self) -> dict[str, int]:
        """What a checkpoint needs to continue the same batch sequence."""
        return {"seed": self.seed, "batch_index": self.batch_index}

    def load_state_dict(self, state: dict[str, int]) -> None:
        """Continue from a `state_dict()`; the seed must match."""
        if int(state["seed"]) != self.seed:
            raise InvalidDatasetError(
                f"sampler state: seed {state['seed']} does not match this sampler's {self.seed}"
            )
        self.batch_index = int(state["batch_index"])
