"""`cqdt train`: train CDT / CQDT / QDT or a Table 1 baseline (resumes when --out holds a run)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from cqdt.config import add_dataclass_arguments, from_namespace
from cqdt.presets import PARTS, PRESETS, TrainConfig, preset


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Every TrainConfig field as an option; `--preset` picks the defaults the rest override."""
    parser.epilog = f"presets: {', '.join(sorted(PRESETS))} (paper = Table 5)"
    add_dataclass_arguments(parser, TrainConfig, PARTS)


def main(args: argparse.Namespace) -> int:
    """Build the config from the preset plus the given options, then train and evaluate."""
    from cqdt.train import train

    cfg = from_namespace(TrainConfig, args, base=preset(args.preset or "paper"))
    out = train(cfg, quiet=args.quiet)
    result = Path(out) / "eval.json"
    if result.exists():
        for row in json.loads(result.read_text())["results"]:
            target = "" if row["target_return"] is None else f"R*={row['target_return']:g} "
            print(
                f"[{cfg.preset}/{cfg.algo}] {target}κ={row['kappa']:g}: "
                f"reward {row['reward']:.1f} (norm {row['norm_reward']:.3f}), "
                f"cost {row['cost']:.1f} (norm {row['norm_cost']:.3f})"
            )
    print(f"run folder: {out}")
    return 0
