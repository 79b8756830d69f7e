"""Which trajectories Algorithm 1's κ selection reads badly, and what the relabel gives them.

Line 8 picks, per trajectory, the critic whose Q_c(s_0, a_0) is closest to its C_0, even
when none is close. This relabels a bank's data (Algorithm 2, no augmentation) and splits
the relabeled trajectories in two: the poor ones (raw return below `--poor`) whose CTG
label at t = 0 lands in `--band` (the band a query at C* in it reads), and the rest. For
each: how many, their selection error |Q_c[κ*](s_0, a_0) − C_0|, raw return and cost, the
labels the relabel gives them, and the κ they were read by; then how many of each a gate
`max_kappa_error = e` would leave relabeled, for every `--gates` e.

    python benchmarks/kappa_error.py --dataset data/DroneRun.hdf5 \\
        --critics runs/t1-dr-t4/critics/DroneRun-original-2f5bdce77e9e26c6 \\
        --units timed --band 60 135 --gates 10 20 30 40 --out kappa_error.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from cqdt.kappa_gate import selection_error
from cqdt.relabeled import KIND_ORIGINAL, KIND_RELABELED


def per_trajectory(table: Any, q_c: np.ndarray) -> dict[str, np.ndarray]:
    """Per raw trajectory, in source order: raw return and cost, the κ selected, its
    selection error, the relabeled copy's labels at t = 0 and whether the relabel changed
    them. `table` is a `RelabeledDataset` holding every relabeled copy (no augmentation)."""
    orig = np.flatnonzero(table.kind == KIND_ORIGINAL)
    copy = np.flatnonzero(table.kind == KIND_RELABELED)
    orig, copy = orig[np.argsort(table.source[orig])], copy[np.argsort(table.source[copy])]
    if not np.array_equal(table.source[orig], table.source[copy]):
        raise ValueError("every trajectory needs one relabeled copy (keep_unchanged=True)")
    starts = table.offsets[:-1][table.source[orig]]
    kappa = table.kappa_index[copy]
    raw_r, raw_c = table.true_returns()[orig], table.true_costs()[orig]
    r0, c0 = table.initial_returns()[copy], table.initial_costs()[copy]
    return {
        "raw_return": raw_r,
        "raw_cost": raw_c,
        "kappa": kappa,
        "error": selection_error(q_c, kappa, starts, raw_c),
        "rtg_label": r0,
        "ctg_label": c0,
        "changed": (r0 != raw_r) | (c0 != raw_c),
    }


def _summary(rows: dict[str, np.ndarray], m: np.ndarray, n_kappas: int) -> dict[str, Any]:
    """Count, median and 10/90th percentiles of each column, and the κ histogram, of `m`."""
    out: dict[str, Any] = {"trajectories": int(m.sum())}
    if not m.any():
        return out
    for key in ("error", "raw_return", "raw_cost", "rtg_label", "ctg_label"):
        out[key] = np.percentile(rows[key][m], [10, 50, 90]).round(2).tolist()
    out["kappa_histogram"] = np.bincount(rows["kappa"][m], minlength=n_kappas).tolist()
    return out


def groups(
    rows: dict[str, np.ndarray],
    band: tuple[float, float],
    poor: float,
    gates: list[float],
    n_kappas: int,
) -> dict[str, Any]:
    """The two groups of the module docstring, and per gate how many of each stay relabeled
    (a gate e keeps a changed trajectory when its error is <= e)."""
    lo, hi = band
    changed = rows["changed"]
    in_band = (rows["ctg_label"] >= lo) & (rows["ctg_label"] <= hi)
    suspect = changed & in_band & (rows["raw_return"] < poor)
    other = changed & ~suspect
    kept = {
        str(e): {
            "poor_in_band": int((suspect & (rows["error"] <= e)).sum()),
            "other": int((other & (rows["error"] <= e)).sum()),
        }
        for e in gates
    }
    return {
        "trajectories": int(changed.shape[0]),
        "relabeled": int(changed.sum()),
        "poor_in_band": _summary(rows, suspect, n_kappas),
        "other_relabeled": _summary(rows, other, n_kappas),
        "kept_by_gate": kept,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset", required=True, help="DSRL-format HDF5 file")
    parser.add_argument("--critics", required=True, help="a finished CPQ bank")
    parser.add_argument("--units", choices=("horizon", "literal", "timed"), default="horizon")
    parser.add_argument("--band", type=float, nargs=2, required=True, metavar=("LO", "HI"))
    parser.add_argument("--poor", type=float, default=300.0, help="raw return below is poor")
    parser.add_argument("--gates", type=float, nargs="*", default=[], help="max_kappa_error")
    parser.add_argument("--out", default=None, help="JSON file")
    args = parser.parse_args()
    if args.band[0] > args.band[1]:
        parser.error(f"--band: LO {args.band[0]} above HI {args.band[1]}")
    from cqdt.algos.critics import load_value_functions
    from cqdt.data.dsrl import load_dsrl
    from cqdt.relabel import relabel_dataset

    data = load_dsrl(args.dataset)
    bank = load_value_functions(args.critics)
    q_r, q_c = bank.evaluate(data, units=args.units)
    table = relabel_dataset(data, q_r, q_c, mode="joint", pf_method="none")
    report = {
        "dataset": args.dataset,
        "critics": args.critics,
        "kappas": [float(k) for k in bank.kappas],
        "units": args.units,
        "band": args.band,
        "poor_return": args.poor,
        **groups(per_trajectory(table, q_c), tuple(args.band), args.poor, args.gates, q_c.shape[0]),
    }
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
