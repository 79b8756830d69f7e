"""Where a training table's sampling mass sits by cost label, against what its trajectories
really cost: the diagnosis of CQDT's unsafety at low κ.

For each recipe (CDT; CDT with Algorithm 4; CQDT; CQDT with OSRL's augmentation; CDT and
CQDT with Algorithm 4 drawing from the δ-band, `pf_method near`, and CQDT with it and timed
critic units; CQDT without augmentation; CQDT with the separate relabel; CQDT with its
weights on true costs, `--weights-basis true`; CQDT with each `--ctg-floor`) it builds the
exact table a `cqdt train` run would train on (`cqdt.pipeline.prepare`, with a finished
critic bank), weighs its trajectories with the run's `sample_weights`, and reports, for
each κ, the share of sampling mass whose CTG label at t = 0 is <= κ, and how much of that
mass lies on trajectories whose true episode cost is > κ. A label <= κ is what the policy
is conditioned on when it is asked for κ; mass there on dearer trajectories teaches it that
dear behaviour fits a cheap limit.

It also reports the mass next to the evaluation's own query (RTG label within `--margin` of
the run's target return, CTG label <= κ) and from how many distinct raw trajectories that
mass comes: the paper's Algorithm 4 copies only the frontier's argmax trajectories, so on
CarCircle the whole neighbourhood of Table 1's query (500, κ) is one trajectory's actions,
where OSRL's augmentation spreads it over ten or more. For the augmented trajectories it
gives how many raw trajectories they copy, the one whose copies carry the most mass, and
how many copies carry relabeled labels (Algorithm 4 builds its frontier on the labels, so
it can copy a relabeled trajectory's optimism many times over).

Usage: python benchmarks/label_mass.py --task DroneRun --dataset data/DroneRun.hdf5 \
           --critics runs/t1-dr-cpu/critics/DroneRun-original-4e75185680046768 --out mass.json
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from cqdt.data.tasks import get_task
from cqdt.pipeline import prepare, sampling_weights
from cqdt.presets import preset
from cqdt.relabeled import KIND_AUGMENTED, RelabeledDataset
from cqdt.train import evaluation_targets

RECIPES: dict[str, tuple[str, dict[str, Any]]] = {
    "cdt": ("cdt", {}),
    "cqdt": ("cqdt", {}),
    "cdt, Algorithm 4": ("cdt", {"pf_method": "paper"}),
    "cqdt, OSRL's augmentation": ("cqdt", {"pf_method": "osrl"}),
    "cdt, Algorithm 4 near": ("cdt", {"pf_method": "near"}),
    "cqdt, Algorithm 4 near": ("cqdt", {"pf_method": "near"}),
    "cqdt, timed units": ("cqdt", {"critic_units": "timed"}),
    "cqdt, timed units, Algorithm 4 near": ("cqdt", {"pf_method": "near", "critic_units": "timed"}),
    "cqdt, no augmentation": ("cqdt", {"pf": False}),
    "cqdt, separate relabel": ("cqdt", {"separate": True}),
    "cqdt, weights on true cost": ("cqdt", {"weights_basis": "true"}),
    "cqdt, ctg_floor zero": ("cqdt", {"ctg_floor": "zero"}),
    "cqdt, ctg_floor own": ("cqdt", {"ctg_floor": "own"}),
}


def label_mass(
    label_c0: np.ndarray, true_cost: np.ndarray, weights: np.ndarray, kappa: float
) -> dict[str, float]:
    """Mass with label <= κ, the share of it on trajectories dearer than κ, their mean true
    cost, and the same counted by trajectories (weights: any non-negative, not all zero)."""
    w = weights / weights.sum()
    low = label_c0 <= kappa
    dear = low & (true_cost > kappa)
    mass = float(w[low].sum())
    return {
        "mass": mass,
        "dear_share_of_mass": float(w[dear].sum() / mass) if mass > 0 else 0.0,
        "mean_true_cost": float((w[low] * true_cost[low]).sum() / mass) if mass > 0 else 0.0,
        "trajectories": int(low.sum()),
        "dear_trajectories": int(dear.sum()),
    }


def near_query_mass(
    label_r0: np.ndarray,
    label_c0: np.ndarray,
    source: np.ndarray,
    weights: np.ndarray,
    kappa: float,
    target_return: float,
    margin: float,
) -> dict[str, float]:
    """Mass whose labels at t = 0 sit next to the evaluation's query (RTG >= target - margin,
    CTG <= κ), and how many distinct raw trajectories (`source`) carry it."""
    w = weights / weights.sum()
    near = (label_c0 <= kappa) & (label_r0 >= target_return - margin)
    return {
        "near_query_mass": float(w[near].sum()),
        "near_query_sources": int(np.unique(source[near]).size),
    }


def top_source(
    source: np.ndarray, true_cost: np.ndarray, weights: np.ndarray, picked: np.ndarray
) -> dict[str, float]:
    """The raw trajectory whose copies among `picked` carry the most sampling mass: its
    share of all the mass, its number of copies and what its actions really cost."""
    if not picked.any():
        return {"mass": 0.0, "copies": 0, "true_cost": 0.0}
    w = weights / weights.sum()
    ids, inverse = np.unique(source[picked], return_inverse=True)
    mass = np.bincount(inverse, weights=w[picked])
    best = int(np.argmax(mass))
    first = int(np.flatnonzero(picked & (source == ids[best]))[0])
    return {
        "mass": float(mass[best]),
        "copies": int((inverse == best).sum()),
        "true_cost": float(true_cost[first]),
    }


def from_relabeled(
    table: RelabeledDataset, weights: np.ndarray, picked: np.ndarray
) -> dict[str, float]:
    """How many of the `picked` trajectories carry relabeled labels (label set 1, which
    starts after the data's own steps) and their share of all the sampling mass: Algorithm 4
    builds its frontier on the labels, so it can copy a relabeled trajectory's optimism."""
    relabeled = picked & (table.label_start >= table.offsets[-1])
    return {
        "copies": int(relabeled.sum()),
        "mass": float(weights[relabeled].sum() / weights.sum()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", required=True)
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--critics", required=True, help="a finished CPQ bank (run folder)")
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--kappas", type=float, nargs="+", default=[10.0, 20.0, 40.0])
    parser.add_argument(
        "--margin", type=float, default=50.0, help="RTG distance below the target return"
    )
    parser.add_argument(
        "--recipes", nargs="+", choices=sorted(RECIPES), default=None, help="default: all"
    )
    parser.add_argument("--out", required=True, help="JSON file")
    args = parser.parse_args()
    report: dict[str, Any] = {"task": args.task, "preset": args.preset, "recipes": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for name, (algo, extra) in RECIPES.items():
            if args.recipes is not None and name not in args.recipes:
                continue
            cfg = preset(
                args.preset,
                task=args.task,
                algo=algo,
                dataset=args.dataset,
                seed=args.seed,
                critics_dir=args.critics if algo == "cqdt" else "",
                out=tmp,
                **extra,
            )
            table = prepare(cfg, Path(tmp), quiet=True).relabeled
            true_cost = table.true_costs()
            w = sampling_weights(table, cfg)
            label_c0, label_r0 = table.initial_costs(), table.initial_returns()
            # The run's own R* (Table 1's protocol: one return target for every κ).
            target = evaluation_targets(cfg, get_task(args.task))[0][0]
            rows = {
                f"{k:g}": {
                    **label_mass(label_c0, true_cost, w, k),
                    **near_query_mass(label_r0, label_c0, table.source, w, k, target, args.margin),
                }
                for k in args.kappas
            }
            augmented = table.kind == KIND_AUGMENTED
            negative = float(w[label_c0 < 0].sum() / w.sum())  # bins the data never had
            report["recipes"][name] = {
                "trajectories": table.n_traj,
                "weights": cfg.optim.sample_weights,
                "negative_label_mass": negative,
                "target_return": target,
                "augmented": int(augmented.sum()),
                "augmented_sources": int(np.unique(table.source[augmented]).size),
                "augmented_mass": float(w[augmented].sum() / w.sum()),
                "augmented_top_source": top_source(table.source, true_cost, w, augmented),
                "augmented_from_relabeled": from_relabeled(table, w, augmented),
                **rows,
            }
            print(name, f"negative labels {negative:.3f}", json.dumps(rows), flush=True)
    Path(args.out).write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
