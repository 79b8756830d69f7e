"""How much of a trajectory's true cost a perfect discounted critic reports in horizon
units: the ceiling on CQDT's κ selection that no amount of critic training lifts.

A critic with discount γ values a trajectory's costs as Σ_t γ^t c_t. The `horizon` units
(`cqdt.critics.units`) turn that into undiscounted units by assuming the cost is spread
evenly over the remaining steps. When costs come late, the ratio
(horizon value of the perfect discounted cost-to-go) / (true cost C_0) falls below 1, so
Q_c(s_0, a_0) under-reads C_0 and Algorithm 1 picks too small a κ for dear trajectories.
This script reports that ratio's distribution over the cost-bearing trajectories of a DSRL
file, for a few γ: the pure effect of cost timing, with the finite-horizon weight. (The
critics bootstrap timeouts by default, so their conversion uses 1/(1 − γ) and their value
includes a learned continuation past the data's end, which a file cannot supply;
`--bootstrap-timeouts` applies that weight with no continuation, a lower bound.)

Usage: python benchmarks/cost_timing.py data/DroneRun.hdf5 data/CarCircle.hdf5 --out t.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from cqdt.critics.units import horizon_factor
from cqdt.data.dsrl import load_dsrl
from cqdt.data.trajectories import Trajectories


def perfect_critic_ratio(
    costs: np.ndarray, index: Trajectories, gamma: float, bootstrap_timeouts: bool
) -> np.ndarray:
    """Per trajectory of `index` with positive cost: the horizon-unit value of its exact
    discounted cost from step 0, over its undiscounted cost."""
    costs = np.asarray(costs, np.float64)[: index.n_steps]
    t, _, _ = index.positions()
    discounted = index.sums(costs * gamma**t)
    total = index.sums(costs)
    factor = horizon_factor(index.lengths, index.ends_terminal, gamma, bootstrap_timeouts)
    keep = total > 0
    out: np.ndarray = discounted[keep] * factor[keep] / total[keep]
    return out


def describe(ratio: np.ndarray) -> dict[str, float]:
    p10, p50, p90 = np.percentile(ratio, [10, 50, 90])
    return {"mean": float(ratio.mean()), "p10": float(p10), "median": float(p50), "p90": float(p90)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("datasets", nargs="+", help="DSRL-format HDF5 files")
    parser.add_argument("--gammas", type=float, nargs="+", default=[0.99, 0.995, 0.999])
    parser.add_argument("--bootstrap-timeouts", action="store_true")
    parser.add_argument("--out", help="JSON file")
    args = parser.parse_args()
    report: dict[str, Any] = {}
    for path in args.datasets:
        data = load_dsrl(path)
        index = Trajectories.of(data)
        entry: dict[str, Any] = {"trajectories": index.n_traj}
        for gamma in args.gammas:
            ratio = perfect_critic_ratio(data["costs"], index, gamma, args.bootstrap_timeouts)
            key = f"gamma={gamma:g}, bootstrap_timeouts={args.bootstrap_timeouts}"
            entry[key] = describe(ratio)
            print(path, key, json.dumps(entry[key]), flush=True)
        report[str(path)] = entry
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
