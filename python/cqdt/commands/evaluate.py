"""`cqdt evaluate`: the paper's protocol on trained runs (κ list × episodes × seeds).

Each RUN folder counts as one seed (train with --seed 0/1/2); `--seeds N` also repeats the
evaluation with N environment seeds per run. Results are mean ± std over all of them.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cqdt.errors import ConfigError
from cqdt.io import atomic_write_text

if TYPE_CHECKING:
    from cqdt.data.tasks import TaskSpec
    from cqdt.presets import TrainConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `cqdt evaluate`."""
    parser.add_argument("runs", nargs="+", help="run folders written by `cqdt train`")
    parser.add_argument("--episodes", type=int, default=20, help="episodes per target and seed")
    parser.add_argument("--seeds", type=int, default=1, help="evaluation seeds per run")
    parser.add_argument(
        "--kappas",
        type=float,
        nargs="+",
        default=None,
        help="cost limits (default: the task's, e.g. 10 20 40)",
    )
    which = parser.add_mutually_exclusive_group()
    which.add_argument(
        "--target-return",
        type=float,
        default=None,
        help="target return at every kappa (default: the run's eval target, else the "
        "task's Table 5 value)",
    )
    which.add_argument(
        "--frontier",
        action="store_true",
        help="target return at each kappa: the training data's best return at cost <= kappa "
        "(PF(kappa), eval_targets frontier)",
    )
    parser.add_argument(
        "--sweep",
        action="store_true",
        help="zero-shot sweep: every target cost of the task's Table 5 list",
    )
    parser.add_argument(
        "--env",
        default=None,
        help="override the env: a task name or module:EnvId for gymnasium.make",
    )
    parser.add_argument("--num-envs", type=int, default=10, help="envs stepped together")
    parser.add_argument("--device", default="cpu", help="torch device for the policy")
    parser.add_argument(
        "--out",
        default=None,
        help="write OUT.json and OUT.png (a .json or .png suffix of OUT is replaced)",
    )


def run_targets(
    args: argparse.Namespace, run: str, cfg: TrainConfig, task: TaskSpec
) -> list[tuple[float, float]]:
    """The (R*, C*) a run is evaluated at: the run's own κ rows (`eval_kappas`, and its
    frontier or fixed R*) unless the command line names other limits (`--kappas`, or
    `--sweep`: Table 5's zero-shot list) or another R* (`--target-return`, `--frontier`)."""
    from cqdt.train import evaluation_targets, run_dataset
    from cqdt.train_parts import KAPPA_TARGETS

    ev = cfg.eval
    changes: dict[str, Any] = {}
    if args.sweep and not task.cost_sweep[1]:
        raise ConfigError(f"{task.name} has no zero-shot cost list (Table 5) for --sweep")
    limits = task.cost_sweep[1] if args.sweep else args.kappas
    if limits:
        changes["eval_kappas"] = tuple(float(k) for k in limits)
    if args.frontier:
        changes.update(eval_targets="frontier", target_return=None)
    elif args.target_return is not None:
        changes.update(eval_targets="kappas", target_return=float(args.target_return))
    elif ev.eval_targets not in KAPPA_TARGETS:  # a zero-shot run read at its κ rows
        changes["eval_targets"] = "kappas"
    cfg = cfg.replace(**changes)
    dataset = run_dataset(run, cfg) if cfg.eval.eval_targets == "frontier" else None
    return evaluation_targets(cfg, task, dataset)


def output_paths(out: str) -> tuple[Path, Path]:
    """The JSON and PNG files `--out OUT` writes: OUT with its `.json` or `.png` suffix
    swapped, else OUT with both appended, so a run name with a dot in it (`...-0.3-k120-s0`)
    keeps all of its name instead of losing what follows the dot."""
    path = Path(out)
    stem = path.with_suffix("") if path.suffix.lower() in (".json", ".png") else path
    if not stem.name:
        raise ConfigError(f"--out {out!r} names a folder, not a file")
    return stem.with_name(stem.name + ".json"), stem.with_name(stem.name + ".png")


def main(args: argparse.Namespace) -> int:
    """Evaluate, print a table, optionally write JSON and a reward/cost-vs-target plot."""
    from cqdt.data.tasks import get_task
    from cqdt.evaluate import aggregate, evaluate_targets
    from cqdt.train import load_policy

    per_seed = []
    task = None
    for run in args.runs:
        model, cfg = load_policy(run, args.device)
        task = get_task(cfg.task)
        targets = run_targets(args, run, cfg, task)
        for s in range(args.seeds):
            per_seed.append(
                evaluate_targets(
                    model,
                    task,
                    targets,
                    episodes=args.episodes,
                    seed=cfg.seed * 1000 + s,
                    num_envs=args.num_envs,
                    device=args.device,
                    env=args.env,
                )
            )
    rows = aggregate(per_seed)
    print(f"{'R*':>7} {'C*':>6} {'reward':>16} {'norm reward':>16} {'cost':>14} {'norm cost':>14}")
    for r in rows:
        print(
            f"{r['target_return']:7g} {r['target_cost']:6g} "
            f"{r['reward']:8.1f} ± {r['reward_std']:5.1f} "
            f"{r['norm_reward']:8.3f} ± {r['norm_reward_std']:5.3f} "
            f"{r['cost']:6.1f} ± {r['cost_std']:5.1f} "
            f"{r['norm_cost']:6.3f} ± {r['norm_cost_std']:5.3f}"
        )
    if args.out:
        json_path, png_path = output_paths(args.out)
        payload = {
            "runs": [str(r) for r in args.runs],
            "episodes": args.episodes,
            "seeds_per_run": args.seeds,
            "results": rows,
        }
        atomic_write_text(json_path, json.dumps(payload, indent=2))
        from cqdt.plots import plot_target_sweep

        kappa = None if args.sweep or len(rows) != 1 else rows[0]["kappa"]
        plot_target_sweep({"policy": rows}, png_path, kappa=kappa, title=task.name if task else "")
    return 0
