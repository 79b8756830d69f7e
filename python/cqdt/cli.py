"""The `cqdt` command: a table of subcommands, each a module imported only when it runs.

A subcommand module provides `add_arguments(parser)` and `main(args) -> int | None`.
Keeping the table static means `cqdt --help` stays fast (no torch import).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

# name -> (module, one-line help). Modules live in cqdt.commands.
COMMANDS: dict[str, tuple[str, str]] = {
    "quickstart": (
        "cqdt.commands.quickstart",
        "run the whole CQDT pipeline and CDT on the embedded defaults",
    ),
    "relabel": (
        "cqdt.commands.relabel",
        "relabel a DSRL file with saved critic values and print stats",
    ),
    "collect": ("cqdt.commands.collect", "generate a DSRL-format dataset on pybullet"),
    "dataset": ("cqdt.commands.dataset", "inspect or transform DSRL-format datasets"),
    "critics": (
        "cqdt.commands.critics",
        "train CPQ (or BCQ-L / BEAR-L) critics for a list of cost limits",
    ),
    "critics report": (
        "cqdt.commands.critics_report",
        "calibration of a critic bank: its policies' real cost, its Q, what it relabels",
    ),
    "train": ("cqdt.commands.train", "train CDT / CQDT / QDT or a Table 1 baseline on a dataset"),
    "evaluate": ("cqdt.commands.evaluate", "evaluate a trained policy in its environment"),
    "sweep": ("cqdt.commands.sweep", "run a grid of training runs (Ray Tune or in sequence)"),
    "report": ("cqdt.commands.report", "tables and plots of a sweep, from its eval.json files"),
}

ENVIRONMENT = """environment:
  CQDT_KERNELS       auto (default) or portable: the Rust kernels' portable loops, fp32 and
                     rayon on any CPU (with ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2,
                     what an AVX2-only CPU computes; README "Numeric paths")
  CQDT_NUM_THREADS   threads of the Rust data path (default: all cores)"""


def _top_parser() -> argparse.ArgumentParser:
    lines = "\n".join(f"  {name:<15} {text}" for name, (_, text) in COMMANDS.items())
    return argparse.ArgumentParser(
        prog="cqdt",
        description="Constrained Q-learning Decision Transformer (safe offline RL).",
        epilog=f"commands:\n{lines}\n\nRun `cqdt COMMAND --help` for a command's options.\n\n"
        + ENVIRONMENT,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )


def _silence_stdout() -> None:
    """Point stdout at /dev/null, so the interpreter's final flush of a closed pipe does
    not print a second error."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # no real stdout (a test's capture): nothing to flush
        pass


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `cqdt` console script."""
    args = list(sys.argv[1:] if argv is None else argv)
    top = _top_parser()
    top.add_argument("command", nargs="?", help=argparse.SUPPRESS)
    top.add_argument("--version", action="store_true", help="print the version and exit")
    if not args or args[0] in ("-h", "--help"):
        top.print_help()
        return 0
    if args[0] == "--version":
        from cqdt import __version__

        print(__version__)
        return 0
    name = args[0]
    if len(args) > 1 and f"{name} {args[1]}" in COMMANDS:  # a two-word command
        name = f"{name} {args[1]}"
        args = [name, *args[2:]]
    if name not in COMMANDS:
        top.error(f"unknown command {name!r}; choose from {', '.join(COMMANDS)}")
    module_name, text = COMMANDS[name]
    module = importlib.import_module(module_name)
    parser = argparse.ArgumentParser(prog=f"cqdt {name}", description=text)
    parser.add_argument("--quiet", action="store_true", help="no progress bars, warnings only")
    module.add_arguments(parser)
    ns = parser.parse_args(args[1:])
    logging.basicConfig(
        level=logging.WARNING if ns.quiet else logging.INFO,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    from cqdt.errors import CQDTError

    try:
        from cqdt.runtime import kernels_mode

        kernels_mode()  # a bad CQDT_KERNELS is a one-line error before any work
        code = module.main(ns)
    except CQDTError as err:
        print(f"cqdt {name}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"cqdt {name}: interrupted; rerun the same command to resume from the last checkpoint",
            file=sys.stderr,
        )
        return 130
    except BrokenPipeError:  # `cqdt ... | head`: the reader stopped; end as Unix tools do
        _silence_stdout()
        return 128 + 13  # SIGPIPE's exit status, with no message
    except OSError as err:  # unwritable folder, full disk, missing file: the OS's own words
        where = f": {err.filename}" if err.filename else ""
        print(f"cqdt {name}: error: {err.strerror or err}{where}", file=sys.stderr)
        return 2
    return int(code or 0)


if __name__ == "__main__":
    raise SystemExit(main())
