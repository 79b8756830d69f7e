"""`cqdt report DIR`: the paper's tables (Markdown, CSV) and plots from a sweep's eval.json.

Every eval.json under DIR counts, grid points since dropped from the spec included (the
report that `cqdt sweep` writes at its end reads only its current grid's runs)."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("folder", help="a sweep folder (or any folder holding run eval.json files)")
    parser.add_argument("--out", default=None, help="where to write (default: FOLDER/report)")
    parser.add_argument("--no-plots", action="store_true", help="tables only")


def main(args: argparse.Namespace) -> int:
    """Write report.md, table.csv, targets.csv and plots/; print the Markdown."""
    from cqdt.sweep.report import write_report

    written = write_report(args.folder, args.out, plots=not args.no_plots)
    if not args.quiet:
        print(written[0].read_text())
    for path in written:
        print(f"wrote {path}")
    return 0
