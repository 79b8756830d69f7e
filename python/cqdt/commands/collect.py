"""`cqdt collect --task T --out FILE`: generate a DSRL-format dataset on pybullet."""

from __future__ import annotations

import argparse
import json

from cqdt.config import add_dataclass_arguments, from_namespace


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from cqdt.data.collect import CollectConfig

    add_dataclass_arguments(parser, CollectConfig)
    parser.add_argument("--out", required=True, help="output DSRL HDF5 file")
    parser.add_argument(
        "--fresh", action="store_true", help="discard an unfinished run's work folder"
    )
    parser.add_argument(
        "--keep-work", action="store_true", help="keep <out>.work/ (chunks, policy) afterwards"
    )


def main(args: argparse.Namespace) -> int:
    from cqdt.data.collect import CollectConfig, collect

    cfg = from_namespace(CollectConfig, args)
    report = collect(
        cfg, args.out, fresh=args.fresh, keep_work=args.keep_work, progress=not args.quiet
    )
    print(json.dumps(report, indent=1))
    return 0
