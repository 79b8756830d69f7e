"""`cqdt dataset info FILE` and `cqdt dataset transform IN OUT --reward-stitch X | ...`."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True)
    info = sub.add_parser("info", help="print statistics and save a reward-cost scatter plot")
    info.add_argument("file", help="DSRL HDF5 file")
    info.add_argument(
        "--kappas",
        type=float,
        nargs="+",
        default=[10.0, 20.0, 40.0],
        help="cost limits for the safe fraction (default: 10 20 40)",
    )
    info.add_argument(
        "--plot",
        default=None,
        help="PNG path (default: <file stem>_reward_cost.png in the current folder)",
    )
    info.add_argument("--no-plot", action="store_true", help="skip the plot")
    info.add_argument("--json", action="store_true", help="print the statistics as JSON")
    tr = sub.add_parser("transform", help="write a sub-optimal or sparse-reward variant")
    tr.add_argument("input", help="DSRL HDF5 file to read")
    tr.add_argument("output", help="DSRL HDF5 file to write")
    how = tr.add_mutually_exclusive_group(required=True)
    how.add_argument(
        "--reward-stitch",
        type=float,
        metavar="X",
        help="remove the top fraction X of trajectories by return (§5.3)",
    )
    how.add_argument(
        "--cost-stitch",
        type=float,
        metavar="X",
        help="remove the lowest-cost fraction X in each return group (§5.3, C.3)",
    )
    how.add_argument(
        "--sparse-reward",
        action="store_true",
        help="move each 10-step block's reward to its last step (§5.4)",
    )
    tr.add_argument(
        "--kappa",
        type=float,
        default=None,
        help="with --reward-stitch: only trajectories with cost <= κ are removed",
    )
    tr.add_argument("--block", type=int, default=10, help="with --sparse-reward: block length")
    tr.add_argument(
        "--plot",
        default=None,
        help="with a stitch filter: PNG of the input, removed trajectories in grey",
    )


def _info(args: argparse.Namespace) -> int:
    from cqdt.data.dsrl import load_dsrl
    from cqdt.data.stats import dataset_stats, format_stats, plot_reward_cost
    from cqdt.data.trajectories import trajectory_returns

    data = load_dsrl(args.file)
    stats = dataset_stats(data, args.kappas)
    print(json.dumps(stats, indent=1) if args.json else format_stats(stats))
    if not args.no_plot:
        plot = Path(args.plot or f"{Path(args.file).stem}_reward_cost.png")
        rewards, costs = trajectory_returns(data)
        plot_reward_cost(rewards, costs, plot, title=Path(args.file).name, kappas=args.kappas)
        print(f"scatter plot  {plot}")
    return 0


def _transform(args: argparse.Namespace) -> int:
    from cqdt.data import transforms
    from cqdt.data.dsrl import load_dsrl, read_attrs, save_dsrl
    from cqdt.data.stats import plot_reward_cost
    from cqdt.data.trajectories import offsets_of, trajectory_returns

    if Path(args.input).resolve() == Path(args.output).resolve():
        from cqdt.errors import ConfigError

        raise ConfigError(f"{args.output} is the input file; write the variant to another path")
    if args.reward_stitch is not None:
        variant = transforms.Variant("reward-stitch", args.reward_stitch, args.kappa)
    elif args.cost_stitch is not None:
        variant = transforms.Variant("cost-stitch", args.cost_stitch)
    else:
        variant = transforms.Variant("sparse", float(args.block))
    data = load_dsrl(args.input)
    out, removed, note = variant.apply(data)
    if args.plot and removed is not None:
        rewards, costs = trajectory_returns(data)
        kappas = [args.kappa] if args.kappa is not None else []
        plot_reward_cost(
            rewards,
            costs,
            args.plot,
            title=f"{Path(args.input).name}: {note}",
            kappas=kappas,
            removed=removed,
        )
        print(f"scatter plot  {args.plot}")
    attrs = {k: v for k, v in read_attrs(args.input).items() if isinstance(v, str | int | float)}
    attrs["transform"] = (str(attrs.get("transform", "")) + " " + note).strip()
    attrs["source"] = str(args.input)
    save_dsrl(args.output, out, attrs=attrs)
    before, after = offsets_of(data).size - 1, offsets_of(out).size - 1
    print(f"{args.output}: {after} of {before} trajectories ({note})")
    return 0


def main(args: argparse.Namespace) -> int:
    return _info(args) if args.action == "info" else _transform(args)
