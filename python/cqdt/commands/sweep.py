"""`cqdt sweep SPEC --out DIR`: run a grid of training runs on Ray Tune (or in sequence)."""

from __future__ import annotations

import argparse
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("spec", help="TOML sweep spec (format: README 'Sweeps', experiments/)")
    parser.add_argument("--out", required=True, help="sweep folder; rerun the command to resume")
    parser.add_argument(
        "--runner",
        choices=("auto", "ray", "local"),
        default="auto",
        help="ray: Ray Tune (local Ray, or --address); local: one run after another in this "
        "process; auto (default): ray when installed",
    )
    parser.add_argument(
        "--address", default=None, help="Ray cluster to join (e.g. ray://head:10001 or auto)"
    )
    parser.add_argument(
        "--no-report", action="store_true", help="skip writing DIR/report at the end"
    )


def main(args: argparse.Namespace) -> int:
    """Run the sweep, print its summary and write its report; exit 1 if any run failed."""
    from cqdt.sweep import run_sweep

    summary = run_sweep(
        args.spec, args.out, runner=args.runner, address=args.address, quiet=args.quiet
    )
    print(
        f"sweep {summary['spec']} ({summary['runner']}): {summary['done']}/{summary['runs']} runs "
        f"done, {summary['critics']} critic bank(s), {len(summary['failed'])} failed"
    )
    for fail in summary["failed"]:
        last = fail["errors"][-1] if fail["errors"] else "unfinished"
        print(f"  failed {fail['kind']} {fail['id']}: {last}", file=sys.stderr)
    if summary["done"] and not args.no_report:
        from cqdt.sweep.report import write_report

        written = write_report(args.out, only=summary["run_dirs"])  # this grid's runs
        print(f"report: {written[0]}")
    return 1 if summary["failed"] else 0
