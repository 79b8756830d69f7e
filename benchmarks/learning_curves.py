"""Learning curves of CDT/CQDT runs: reward and cost at each κ against updates, over seeds.

Reads the `eval/reward_k*` and `eval/cost_k*` rows that `--eval-every` writes to each run's
metrics.csv; groups the runs given as NAME=RUN[,RUN...] (one group per recipe, its runs the
seeds); writes one PNG (reward and cost panels, one line per κ and group, mean ± std over
seeds) and a JSON with every point.

Usage: python benchmarks/learning_curves.py osrl=runs/a-s0,runs/a-s1 scaled=runs/b-s0 \
           --out docs/results/curves
"""

from __future__ import annotations

import argparse
import csv
import json
import re
from collections import defaultdict
from pathlib import Path

import numpy as np

KEY = re.compile(r"eval/(reward|cost)_k([0-9.]+)$")


def read_curve(run: Path) -> dict[str, dict[float, dict[int, float]]]:
    """{"reward"|"cost": {κ: {update: value}}} of one run."""
    out: dict[str, dict[float, dict[int, float]]] = {"reward": {}, "cost": {}}
    with (run / "metrics.csv").open() as f:
        for row in csv.reader(f):
            if len(row) != 3:
                continue
            m = KEY.match(row[1])
            if m:
                out[m.group(1)].setdefault(float(m.group(2)), {})[int(row[0])] = float(row[2])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("groups", nargs="+", help="NAME=RUN[,RUN...]")
    ap.add_argument("--out", required=True, help="output folder (curves.png, curves.json)")
    args = ap.parse_args()
    summary: dict[str, dict[str, dict[str, list[list[float]]]]] = defaultdict(dict)
    for group in args.groups:
        name, _, runs = group.partition("=")
        curves = [read_curve(Path(r)) for r in runs.split(",")]
        for metric in ("reward", "cost"):
            kappas = sorted(set.intersection(*(set(c[metric]) for c in curves)))
            for k in kappas:
                steps = sorted(set.intersection(*(set(c[metric][k]) for c in curves)))
                vals = np.array([[c[metric][k][s] for s in steps] for c in curves])
                summary[name][f"{metric}_k{k:g}"] = [
                    [float(s), float(m), float(sd)]
                    for s, m, sd in zip(steps, vals.mean(0), vals.std(0), strict=True)
                ]
        summary[name]["seeds"] = [[float(len(curves))]]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "curves.json").write_text(json.dumps(summary, indent=1) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    styles = ["-", "--", ":", "-."]
    for gi, (name, series) in enumerate(summary.items()):
        for key, points in sorted(series.items()):
            if key == "seeds":
                continue
            metric, kappa = key.split("_k")
            ax = axes[0 if metric == "reward" else 1]
            p = np.array(points)
            line = ax.plot(p[:, 0], p[:, 1], styles[gi % 4], label=f"{name} κ={kappa}")[0]
            ax.fill_between(
                p[:, 0], p[:, 1] - p[:, 2], p[:, 1] + p[:, 2], alpha=0.12, color=line.get_color()
            )
            if metric == "cost":
                ax.axhline(float(kappa), color=line.get_color(), lw=0.6, alpha=0.5)
    axes[0].set(title="episode reward", xlabel="updates")
    axes[1].set(title="episode cost (thin lines: κ)", xlabel="updates")
    axes[1].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=110)
    print(out / "curves.png")


if __name__ == "__main__":
    main()
