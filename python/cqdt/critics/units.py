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
* ``timed`` (a deviation, for the cost critic): Q_c / ρ · C_t / C_t^γ, with C_t and C_t^γ
  the data trajectory's own undiscounted and discounted cost-to-go from t, so the critic's
  discounted value is read with the timing of the costs it is compared against. The
  horizon conversion spreads the cost evenly over the remaining steps, which under-reads
  costs that come late: a perfect γ = 0.99 critic reads 0.51 of the generated DroneRun
  file's C_0 in horizon units (benchmarks/cost_timing.py), 1.0 in timed units. Steps with
  no cost left (C_t^γ = 0) keep the horizon factor; the reward critic keeps the horizon
  conversion (rewards are dense, and may be negative).
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from cqdt.errors import ConfigError

Units = Literal["literal", "horizon", "timed"]
UNITS: tuple[Units, ...] = ("literal", "horizon", "timed")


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


def timed_factor(
    costs: np.ndarray, offsets: np.ndarray, gamma: float, horizon: np.ndarray
) -> np.ndarray:
    """C_t / C_t^γ per step (see the module docstring), `horizon` where no cost remains;
    float64 [N], N = offsets[-1] (rows of `costs` past the last trajectory are not read)."""
    from cqdt import _relabel

    o = np.ascontiguousarray(offsets, dtype=np.int64)
    c = np.ascontiguousarray(np.asarray(costs)[: int(o[-1])], dtype=np.float32)
    plain = _relabel.discounted_returns_to_go(c, o, 1.0)
    disc = _relabel.discounted_returns_to_go(c, o, float(gamma))
    ok = (disc > 0) & (plain > 0)
    out: np.ndarray = np.where(ok, plain / np.where(ok, disc, 1.0), horizon)
    return out


def check_units(units: object) -> None:
    """Refuse an unknown unit convention with the choices named."""
    if units not in UNITS:
        raise ConfigError(f"units must be one of {UNITS}, got {units!r}")


def to_rtg_units(
    q: np.ndarray,
    *,
    scale: float,
    units: Units,
    factor: np.ndarray | None = None,
) -> np.ndarray:
    """Convert critic values q [m, N] to RTG units: q/scale (literal) or q/scale·factor
    (horizon, timed: the per-step factor of that convention)."""
    check_units(units)
    if units == "literal":
        out = np.asarray(q, dtype=np.float64) / scale
    else:
        if factor is None:
            raise ConfigError(f"units={units!r} needs the per-step factor")
        out = np.asarray(q, dtype=np.float64) / scale * factor[None, :]
    return np.ascontiguousarray(out, dtype=np.float32)
