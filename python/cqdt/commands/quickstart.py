"""`cqdt quickstart`: the whole CQDT pipeline and CDT beside it, on data that ships with cqdt.

Part (a) is the toy stitching CMDP (the paper's Figure 1 idea: only fragments of the best
safe path are in the data); part (b) the small CarCircle dataset packaged in cqdt, rolled
out in pybullet. For each: critics → relabel → PF → CDT training → evaluation at the task's
κ list and over a target-cost sweep; then a results table, `results.json` and PNG plots in
`--out`. Presets: `toy` and `cpu-small` (with the smaller `quickstart` CPQ preset), sized to
finish in under 10 minutes on a 2-core CPU; the paper's Table 5 preset is for GPUs.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from cqdt.experiments.toy import TOY_STEPS
from cqdt.io import atomic_write_text

PARTS: dict[str, dict[str, Any]] = {
    "toy": {"task": "toy", "preset": "toy", "overrides": {"update_steps": TOY_STEPS}},
    "carcircle": {
        "task": "CarCircle",
        "preset": "cpu-small",
        "overrides": {"cpq_preset": "quickstart", "update_steps": 4000},
        "sweep": (5.0, 10.0, 20.0, 40.0, 70.0),
    },
}
ALGOS = ("cqdt", "cdt")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `cqdt quickstart`."""
    parser.add_argument("--out", default="runs/quickstart", help="output folder")
    parser.add_argument("--seed", type=int, default=0, help="seed of every part")
    parser.add_argument(
        "--parts", nargs="+", choices=sorted(PARTS), default=list(PARTS), help="which parts to run"
    )
    parser.add_argument("--steps", type=int, default=None, help="override update steps")
    parser.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="evaluation episodes per target (default: the preset's)",
    )
    parser.add_argument("--device", default="auto", help="torch device")


def _run_part(name: str, args: argparse.Namespace, out: Path) -> dict[str, Any]:
    from cqdt.data.tasks import get_task
    from cqdt.evaluate import default_target_return, evaluate_targets
    from cqdt.presets import preset
    from cqdt.runtime import numeric_path
    from cqdt.train import load_policy, train

    spec = PARTS[name]
    task = get_task(spec["task"])
    extra: dict[str, Any] = dict(spec["overrides"])
    if args.steps is not None:
        extra["update_steps"] = args.steps
    if args.episodes is not None:
        extra["eval_episodes"] = args.episodes
    r_star = default_target_return(task)
    sweep = spec.get("sweep") or tuple(task.cost_sweep[1])
    part: dict[str, Any] = {"task": task.name, "preset": spec["preset"], "algos": {}}
    for algo in ALGOS:
        cfg = preset(
            spec["preset"],
            task=spec["task"],
            algo=algo,
            seed=args.seed,
            device=args.device,
            out=str(out / name / algo),
            **extra,
        )
        t0 = time.perf_counter()
        run = train(cfg, quiet=args.quiet, final_eval=False)
        model, _ = load_policy(run)
        # one pass over the sweep and the κ list; cost normalized by each target cost
        rows = evaluate_targets(
            model,
            task,
            [(r_star, c) for c in sorted({*sweep, *task.eval_kappas})],
            episodes=cfg.eval.eval_episodes,
            seed=cfg.seed + 20_000,
            num_envs=cfg.eval.eval_envs,
        )
        main = [r for r in rows if r["target_cost"] in task.eval_kappas]
        swept = [r for r in rows if r["target_cost"] in sweep]
        relabel = json.loads((run / "relabel_stats.json").read_text())
        report = {
            "preset": cfg.preset,
            "algo": algo,
            "numeric_path": numeric_path(),
            "results": main,
        }
        atomic_write_text(run / "eval.json", json.dumps(report, indent=2))
        part["algos"][algo] = {
            "run": str(run),
            "kappa_results": main,
            "sweep": swept,
            "relabel": relabel,
            "seconds": time.perf_counter() - t0,
        }
    _plots(name, part, out)
    return part


def _plots(name: str, part: dict[str, Any], out: Path) -> None:
    from cqdt.plots import plot_learning_curves, plot_target_sweep

    algos = part["algos"]
    plot_target_sweep(
        {a.upper(): v["sweep"] for a, v in algos.items()},
        out / f"{name}_reward_cost_vs_target.png",
        title=f"{part['task']} ({part['preset']} preset)",
    )
    plot_learning_curves(
        {a.upper(): Path(v["run"]) / "metrics.csv" for a, v in algos.items()},
        out / f"{name}_learning_curves.png",
    )


def format_table(results: dict[str, Any]) -> str:
    """The quickstart's results table (one row per part, algo and κ)."""
    lines = [
        f"{'task':<10} {'preset':<10} {'algo':<5} {'κ':>5} {'reward':>8} "
        f"{'norm R':>7} {'cost':>7} {'norm C':>7}"
    ]
    for part in results.values():
        for algo, res in part["algos"].items():
            for r in res["kappa_results"]:
                lines.append(
                    f"{part['task']:<10} {part['preset']:<10} {algo.upper():<5} "
                    f"{r['kappa']:5g} {r['reward']:8.2f} {r['norm_reward']:7.3f} "
                    f"{r['cost']:7.2f} {r['norm_cost']:7.3f}"
                )
    return "\n".join(lines)


def format_relabel(results: dict[str, Any]) -> str:
    """One line per part and algorithm: what relabeling and augmentation did to the data
    (a CQDT row whose critics relabeled nothing is CDT on a different augmentation)."""
    lines = []
    for part in results.values():
        for algo, res in part["algos"].items():
            st = res.get("relabel", {})
            lines.append(
                f"{part['task']} {algo.upper()}: {st.get('relabeled_steps', 0)} of "
                f"{st.get('steps', '?')} steps relabeled in "
                f"{st.get('relabeled_trajectories', 0)} trajectories; "
                f"{st.get('trajectories_out', '?')} trajectories after "
                f"{st.get('pf_method', '?')} augmentation "
                f"({st.get('augmented', 0)} augmented)"
            )
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    """Run the selected parts, print the table, write results.json and plots."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    results = {name: _run_part(name, args, out) for name in args.parts}
    atomic_write_text(out / "results.json", json.dumps(results, indent=2))
    print(format_table(results))
    print(format_relabel(results))
    print(f"normalized cost = cost / κ (safe if <= 1); total {time.perf_counter() - t0:.0f} s")
    print(f"plots and results in {out}")
    return 0
