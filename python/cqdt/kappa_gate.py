"""A gate on Algorithm 1's κ selection (`relabel_dataset(max_kappa_error=...)`, a deviation).

Line 8 picks the cost critic closest to a trajectory's C_0 even when none is close; the
gate leaves the trajectories whose selected critic misses by more than a margin as they
were (docs/relabel.md). `selection_error` is the one definition of that miss, shared with
`benchmarks/kappa_error.py`.
"""

from __future__ import annotations

import math

import numpy as np

from cqdt.errors import InvalidDatasetError


def selection_error(
    q_c: np.ndarray, kappa: np.ndarray, starts: np.ndarray, c0: np.ndarray
) -> np.ndarray:
    """|Q_c[κ*](s_0, a_0) − C_0| per trajectory, float64: `q_c` [m, N] in CTG units,
    `kappa` the selected row, `starts` the first steps, `c0` the trajectories' costs."""
    out: np.ndarray = np.abs(q_c[kappa, starts].astype(np.float64) - c0)
    return out


def check_kappa_error(max_kappa_error: object) -> float:
    """`max_kappa_error` as a float: a finite number >= 0 (where it may be set is
    `cqdt.relabel.COST_CRITIC_OPTIONS`'s rule)."""
    try:
        value = float(max_kappa_error)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InvalidDatasetError(
            f"max_kappa_error: expected a number, got {max_kappa_error!r}"
        ) from None
    if not (math.isfinite(value) and value >= 0):
        raise InvalidDatasetError(f"max_kappa_error: must be finite and >= 0, got {value}")
    return value


def gate_by_kappa_error(
    rtg_labels: np.ndarray,
    ctg_labels: np.ndarray,
    q_c: np.ndarray,
    kappa: np.ndarray,
    changed: np.ndarray,
    offsets: np.ndarray,
    max_error: float,
) -> np.ndarray:
    """Undo Algorithm 2 (in place) on the trajectories no critic describes, and return them.

    A deviation. κ selection picks the closest cost critic even when none is close: a
    trajectory that costs more than any κ-policy is read by the loosest critic, whose Q_r
    at its early states then lifts a poor trajectory's RTG (generated DroneRun: 69
    trajectories of median return 79 relabeled to about 405, RESULTS.md). Here a trajectory
    whose selected critic misses its C_0 by more than `max_error`, |Q_c[κ*](s_0, a_0) − C_0|
    > max_error in CTG units, keeps its plain labels in the relabeled half of the
    [plain | relabeled] buffers, and its `changed` count becomes 0.
    """
    n = offsets[-1]
    starts, lengths = offsets[:-1], np.diff(offsets)
    gated: np.ndarray = selection_error(q_c, kappa, starts, ctg_labels[starts]) > max_error
    steps = np.repeat(gated, lengths)
    for labels in (rtg_labels, ctg_labels):
        relabeled = labels[n:]
        relabeled[steps] = labels[:n][steps]
    changed[gated] = 0
    return gated
