"""Critic units → undiscounted RTG/CTG units, the units CQDT's relabeling compares against.

A critic trained with reward scale ρ and discount γ estimates ρ·Σ_k γ^k r_{t+k}; RTG is
R_t = Σ_k r_{t+k} over the rest of the trajectory. Two conversions:

* ``literal``: Q / ρ. Keeps the discount, so it underestimates long RTGs (and CTGs).
* ``horizon``: Q / ρ · n / W, with n = remaining steps (t … end, inclusive) and W the
  discounted weight the critic's value covers: (1 − γ^n)/(1 − γ) when the trajectory ends
  in a true terminal, 1/(1 − γ) when it ends in a timeout that the critic bootstrapped
  through (its value runs past the data's end). Q(1−γ)/W is the discounted average per-step
  value; times n it is that average over the remaining undiscounted horizon. Exact when
  the per-step reward is constant.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from cqdt.errors import ConfigError

Units = Literal["literal", "horizon"]


def discounted_weight(n: np.ndarray, gamma: float) -> np.ndarray:
    """Σ_{k<n} γ^k = (1 − γ^n)/(1 − γ), in float64."""
    n = np.asarray(n, dtype=np.float64)
    out: np.ndarray = -np.expm1(n * np.log(gamma)) / (1.0 - gamma)
    return out


def horizon_factor(
    remaining: np.ndarray, ends_terminal: np.ndarray, gamma: float, bootstrap_timeouts: bool
) -> np.ndarray:
    """n / W per step (see the module docstring); float64 [N]."""
    finite = discounted_weight(remaining, gamma)
    if bootstrap_timeouts:
        weight = np.where(ends_terminal, finite, 1.0 / (1.0 - gamma))
    else:
        weight = finite
    out: np.ndarray = remaining / weight
    return out


def to_rtg_units(
    q: np.ndarray,
    *,
    scale: float,
    units: Units,
    factor: np.ndarray | None = None,
) -> np.ndarray:
    """Convert critic values q [m, N] to RTG units: q/scale (literal) or q/scale·factor."""
    if units == "literal":
        out = np.asarray(q, dtype=np.float64) / scale
    elif units == "horizon":
        if factor is None:
            raise ConfigError("units='horizon' needs the per-step horizon factor")
        out = np.asarray(q, dtype=np.float64) / scale * factor[None, :]
    else:
        raise ConfigError(f"units must be 'literal' or 'horizon', got {units!r}")
    return np.ascontiguousarray(out, dtype=np.float32)
