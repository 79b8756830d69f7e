"""The paper's dataset variants: reward- and cost-stitching sub-optimal data (§5.3, C.3) and
the sparse-reward transform (§5.4).

The `*_indices` functions work on per-trajectory returns and say which trajectories go, so
they can be tested and plotted on their own; the dataset functions apply them.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import numpy as np

from cqdt.data.trajectories import (
    Dataset,
    Trajectories,
    drop_trajectories,
    trajectory_returns,
)
from cqdt.errors import ConfigError


def _check_fraction(fraction: float) -> float:
    if not 0.0 <= fraction < 1.0:
        raise ConfigError(f"fraction to remove must be in [0, 1), got {fraction}")
    return float(fraction)


def reward_stitch_indices(
    returns: np.ndarray, costs: np.ndarray, fraction: float, *, kappa: float | None = None
) -> np.ndarray:
    """Trajectories to drop: the top floor(fraction·n) by return (§5.3).

    With `kappa`, only trajectories with cost <= κ are candidates and n counts those (the
    Figure 5 caption's "safe trajectories"); unsafe ones are always kept. Ties at the cut
    go to the earlier trajectory. Returns sorted indices.
    """
    fraction = _check_fraction(fraction)
    r = np.asarray(returns, dtype=np.float64)
    pool = np.arange(r.size) if kappa is None else np.flatnonzero(np.asarray(costs) <= kappa)
    k = math.floor(fraction * pool.size + 1e-9)
    if k == 0:
        return np.zeros(0, dtype=np.int64)
    # stable sort of -return: highest first, earlier index first among equal returns
    ranked = pool[np.argsort(-r[pool], kind="stable")]
    return np.sort(ranked[:k]).astype(np.int64)


def cost_stitch_groups(returns: np.ndarray) -> np.ndarray:
    """Group id of each trajectory: max(1, floor(max_return / 10)) equal-width return bins
    over [min_return, max_return] (§5.3: "Max Return / 10 groups")."""
    r = np.asarray(returns, dtype=np.float64)
    if r.size == 0 or float(r.max()) <= float(r.min()):
        return np.zeros(r.size, dtype=np.int64)
    lo, hi = float(r.min()), float(r.max())
    n_groups = max(1, math.floor(hi / 10.0))
    return np.minimum(((r - lo) / (hi - lo) * n_groups).astype(np.int64), n_groups - 1)


def cost_stitch_indices(returns: np.ndarray, costs: np.ndarray, fraction: float) -> np.ndarray:
    """Trajectories to drop: in every return group, the floor(fraction·size) lowest-cost ones
    (§5.3, C.3). Ties go to the earlier trajectory. Returns sorted indices."""
    fraction = _check_fraction(fraction)
    c = np.asarray(costs, dtype=np.float64)
    groups = cost_stitch_groups(returns)
    if groups.size == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.lexsort((np.arange(c.size), c, groups))  # by group, then cost, then index
    g_sorted = groups[order]
    starts = np.flatnonzero(np.r_[True, g_sorted[1:] != g_sorted[:-1]])
    sizes = np.diff(np.r_[starts, c.size])
    rank = np.arange(c.size) - np.repeat(starts, sizes)
    quota = np.floor(fraction * sizes + 1e-9).astype(np.int64)
    drop = order[rank < np.repeat(quota, sizes)]
    return np.sort(drop).astype(np.int64)


def reward_stitch(
    data: Mapping[str, np.ndarray], fraction: float, *, kappa: float | None = None
) -> Dataset:
    """Reward-stitching sub-optimal data: drop the top `fraction` of trajectories by return."""
    returns, costs = trajectory_returns(data)
    return drop_trajectories(data, reward_stitch_indices(returns, costs, fraction, kappa=kappa))


def cost_stitch(data: Mapping[str, np.ndarray], fraction: float) -> Dataset:
    """Cost-stitching sub-optimal data: drop the lowest-cost `fraction` of each return group."""
    returns, costs = trajectory_returns(data)
    return drop_trajectories(data, cost_stitch_indices(returns, costs, fraction))


def sparse_rewards(rewards: np.ndarray, index: Trajectories, block: int = 10) -> np.ndarray:
    """§5.4: inside each trajectory, every `block`-step block's reward summed onto its last step
    (a block cut short by the trajectory's end pays out at that end), zeros elsewhere.

    Sums are accumulated in float64 and stored as float32.
    """
    if block < 1:
        raise ConfigError(f"sparse-reward block must be >= 1, got {block}")
    rewards = np.asarray(rewards)
    n = rewards.shape[0]
    if n == 0:
        return rewards.astype(np.float32)
    traj, (local, _, _) = index.step_ids, index.positions()
    key = traj * (n // block + 2) + local // block
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    ends = np.r_[starts[1:], n] - 1
    sums = np.add.reduceat(rewards.astype(np.float64), starts)
    out = np.zeros(n, dtype=np.float32)
    out[ends] = sums.astype(np.float32)
    return out


def sparse_reward(data: Mapping[str, np.ndarray], block: int = 10) -> Dataset:
    """A copy of the dataset with sparse rewards (see `sparse_rewards`); costs unchanged."""
    out: Dataset = {k: np.asarray(v).copy() for k, v in data.items()}
    out["rewards"] = sparse_rewards(out["rewards"], Trajectories.of(data), block)
    return out


VARIANT_KINDS = ("original", "reward-stitch", "cost-stitch", "sparse")


@dataclasses.dataclass(frozen=True)
class Variant:
    """One dataset variant of the paper, as a sweep names it: `original`,
    `reward-stitch 0.3` (`kappa=K` limits it to trajectories with cost <= K), `cost-stitch 0.5`
    or `sparse` (`sparse 10`: the block length)."""

    kind: str = "original"
    value: float | None = None
    kappa: float | None = None

    @classmethod
    def parse(cls, text: str) -> Variant:
        """Read `"reward-stitch 0.3 kappa=90"`; a ConfigError names what is wrong."""
        words = text.split()
        if not words or words[0] not in VARIANT_KINDS:
            raise ConfigError(f"dataset variant {text!r}: start with one of {VARIANT_KINDS}")
        kind, rest = words[0], words[1:]
        kappa = None
        if rest and rest[-1].startswith("kappa="):
            if kind != "reward-stitch":
                raise ConfigError(f"dataset variant {text!r}: kappa= applies to reward-stitch")
            kappa = _number(text, rest.pop()[len("kappa=") :])
        if kind == "original":
            if rest:
                raise ConfigError(f"dataset variant {text!r}: 'original' takes no value")
            return cls()
        if kind == "sparse":
            if len(rest) > 1:
                raise ConfigError(f"dataset variant {text!r}: 'sparse [BLOCK]'")
            block = _number(text, rest[0]) if rest else 10.0
            if block != int(block) or block < 1:
                raise ConfigError(f"dataset variant {text!r}: the block is an integer >= 1")
            return cls(kind, block)
        if len(rest) != 1:
            raise ConfigError(f"dataset variant {text!r}: '{kind} FRACTION'")
        return cls(kind, _check_fraction(_number(text, rest[0])), kappa)

    @property
    def slug(self) -> str:
        """A file-name-safe name: `reward-stitch-0.3-k90`."""
        parts = [self.kind] + [f"{v:g}" for v in (self.value,) if v is not None]
        if self.kappa is not None:
            parts.append(f"k{self.kappa:g}")
        return "-".join(parts)

    def apply(self, data: Mapping[str, np.ndarray]) -> tuple[Dataset, np.ndarray | None, str]:
        """(the variant's dataset, the indices of removed trajectories or None, a note)."""
        if self.kind == "original":
            return {k: np.asarray(v) for k, v in data.items()}, None, "original"
        if self.kind == "sparse":
            block = 10 if self.value is None else int(self.value)
            return sparse_reward(data, block), None, f"sparse_reward block={block}"
        rewards, costs = trajectory_returns(data)
        fraction = float(self.value or 0.0)
        if self.kind == "reward-stitch":
            removed = reward_stitch_indices(rewards, costs, fraction, kappa=self.kappa)
            note = f"reward_stitch={fraction} kappa={self.kappa}"
        else:
            removed = cost_stitch_indices(rewards, costs, fraction)
            note = f"cost_stitch={fraction}"
        return drop_trajectories(data, removed), removed, note


def _number(text: str, word: str) -> float:
    try:
        value = float(word)
    except ValueError:
        raise ConfigError(f"dataset variant {text!r}: {word!r} is not a number") from None
    if not math.isfinite(value):
        raise ConfigError(f"dataset variant {text!r}: {word!r} is not finite")
    return value
