"""What a training table promises in one CTG band, against what its rows really do.

The policy asked for (R*, C*) imitates the rows whose t = 0 labels sit near that query.
For one recipe's table this prints, for the rows whose CTG label at t = 0 lies in
[lo, hi]: their share of the sampling mass, split into original, relabeled and augmented
rows, the mean RTG label they carry, and the mean return and cost of the raw trajectories
they copy. A relabel that promises far more than its rows return shows up here.

    python benchmarks/label_band.py --task DroneRun --dataset data/DroneRun.hdf5 \\
        --critics runs/t1-dr-t4/critics/DroneRun-original-2f5bdce77e9e26c6 \\
        --kappas 15 30 45 60 75 90 105 120 135 --band 60 135 \\
        --set critic_units=timed --set pf_method=near --out band.json
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from cqdt.pipeline import prepare, sampling_weights
from cqdt.presets import preset
from cqdt.relabeled import KIND_AUGMENTED, KIND_ORIGINAL, KIND_RELABELED


def band_rows(
    r0: np.ndarray,
    true_return: np.ndarray,
    true_cost: np.ndarray,
    w: np.ndarray,
    m: np.ndarray,
    poor: float,
) -> dict[str, float]:
    """Mass, mean RTG label and mean true return / cost of the rows `m` (weights `w`, which
    sum to 1 over the whole table), and the mass of those whose raw return is below `poor`."""
    if not m.any() or w[m].sum() == 0:  # no row, or only rows the sampler never draws
        return {"rows": int(m.sum()), "mass": 0.0}
    return {
        "rows": int(m.sum()),
        "mass": float(w[m].sum()),
        "rtg_label": float(np.average(r0[m], weights=w[m])),
        "true_return": float(np.average(true_return[m], weights=w[m])),
        "true_cost": float(np.average(true_cost[m], weights=w[m])),
        "mass_true_return_below_poor": float(w[m & (true_return < poor)].sum()),
    }


def parse_value(text: str) -> Any:
    """A --set value: JSON where it parses (numbers, booleans), else the string."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", required=True)
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--critics", default="", help="a finished CPQ bank, for --algo cqdt")
    parser.add_argument("--algo", default="cqdt")
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--kappas", type=float, nargs="+", default=None, help="the bank's κ list")
    parser.add_argument("--band", type=float, nargs=2, required=True, metavar=("LO", "HI"))
    parser.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE", help="a TrainConfig field"
    )
    parser.add_argument(
        "--poor", type=float, default=300.0, help="a raw return below this counts as poor"
    )
    parser.add_argument("--out", default=None, help="JSON file")
    args = parser.parse_args()
    lo, hi = args.band
    if lo > hi:
        parser.error(f"--band: LO {lo} above HI {hi}")
    extra = {k: parse_value(v) for k, v in (item.split("=", 1) for item in args.set)}
    if args.kappas:
        extra["kappas"] = tuple(args.kappas)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = preset(
            args.preset,
            task=args.task,
            algo=args.algo,
            dataset=args.dataset,
            seed=args.seed,
            critics_dir=args.critics,
            out=tmp,
            **extra,
        )
        table = prepare(cfg, Path(tmp), quiet=True).relabeled
    w = sampling_weights(table, cfg)
    w = w / w.sum()
    r0, c0 = table.initial_returns(), table.initial_costs()
    true_cost = table.true_costs()
    true_return = table.true_returns()
    in_band = (c0 >= lo) & (c0 <= hi)
    report = {
        "task": args.task,
        "algo": args.algo,
        "settings": extra,
        "band": [lo, hi],
        "trajectories": table.n_traj,
        "band_mass": float(w[in_band].sum()),
        "poor_return": args.poor,
        **{
            name: band_rows(
                r0, true_return, true_cost, w, in_band & (table.kind == kind), args.poor
            )
            for name, kind in (
                ("original", KIND_ORIGINAL),
                ("relabeled", KIND_RELABELED),
                ("augmented", KIND_AUGMENTED),
            )
        },
    }
    text = json.dumps(report, indent=2, default=list)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
