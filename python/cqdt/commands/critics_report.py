"""`cqdt critics report RUN --dataset FILE --task TASK`: how good is a critic bank?

Rolls out CPQ's policy per κ against the critics' own predictions and measures what
Algorithm 2 would relabel on the dataset (cqdt.critics.report); writes the JSON and a
calibration plot into the run folder (or --out) and prints a summary.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", help="a `cqdt critics` run folder")
    parser.add_argument("--dataset", default=None, help="DSRL file (default: the task's own)")
    parser.add_argument("--task", required=True, help="task whose env the policies run in")
    parser.add_argument("--episodes", type=int, default=10, help="episodes per κ (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="evaluation seed")
    parser.add_argument("--out", default=None, help="folder for the JSON and PNG (default: RUN)")


def main(args: argparse.Namespace) -> int:
    """Write and print the report."""
    from cqdt.critics.report import format_report, write_critics_report
    from cqdt.pipeline import load_dataset
    from cqdt.presets import TrainConfig

    task, dataset = load_dataset(TrainConfig(task=args.task, dataset=args.dataset or ""))
    report, json_path, png = write_critics_report(
        args.run, dataset, task, args.out, episodes=args.episodes, seed=args.seed
    )
    print(format_report(report))
    print(f"wrote {json_path}\nwrote {png}")
    return 0
