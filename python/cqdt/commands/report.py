"""`cqdt report DIR`: the paper's tables (Markdown, CSV) and plots from a sweep's eval.json;
`cqdt report docs/results/index.toml`: docs/RESULTS.md from the published results folders.

Every eval.json under DIR counts, grid points since dropped from the spec included (the
report that `cqdt sweep` writes at its end reads only its current grid's runs)."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "folder",
        help="a sweep folder (or any folder holding run eval.json files), or a results "
        "index (.toml, e.g. docs/results/index.toml) to render RESULTS.md from",
    )
    parser.add_argument(
        "--out",
        default=None,
        help="where to write (default: FOLDER/report; for an index, the index's `out`)",
    )
    parser.add_argument("--no-plots", action="store_true", help="tables only")


def main(args: argparse.Namespace) -> int:
    """Write report.md, table.csv, targets.csv and plots/ (or the results book); print it."""
    if str(args.folder).endswith(".toml"):
        from cqdt.sweep.book import write_book

        written = [write_book(args.folder, args.out)]
    else:
        from cqdt.sweep.report import write_report

        written = write_report(args.folder, args.out, plots=not args.no_plots)
    if not args.quiet:
        print(written[0].read_text())
    for path in written:
        print(f"wrote {path}")
    return 0
