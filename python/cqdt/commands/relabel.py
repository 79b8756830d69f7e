"""`cqdt relabel`: run Algorithm 1's relabeling on a dataset and print its statistics.

Critic values come from a CPQ run directory (evaluated with `CriticBank`) or an `.npz` file
holding `q_r` and `q_c` [m, N]; without critics the data are only split and augmented
(plain CDT). `--demo STEPS` uses a synthetic DSRL-shaped dataset with noisy oracle critics,
so the command works on a fresh checkout. The relabeling is the pipeline's own step
(`relabel_for_task`), so OSRL's augmentation uses the task's settings as `cqdt train` does;
the task is `--task`, else the one a `cqdt collect` file names.
"""

from __future__ import annotations

import argparse
import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from cqdt.errors import ConfigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--dataset", type=Path, help="DSRL-format HDF5 file")
    src.add_argument("--demo", type=int, metavar="STEPS", help="synthetic dataset of STEPS steps")
    parser.add_argument("--critics", type=Path, help="CPQ run directory or .npz with q_r, q_c")
    parser.add_argument(
        "--units",
        choices=("horizon", "literal", "timed"),
        default="horizon",
        help="critic-to-RTG unit conversion when --critics is a run directory (timed, a "
        "deviation: the cost critic read with each trajectory's own cost timing)",
    )
    parser.add_argument(
        "--mode",
        choices=("joint", "separate", "reward_only", "none"),
        default="joint",
        help="joint = Algorithm 2, separate = Ablation 1, reward_only = QDT",
    )
    parser.add_argument(
        "--ctg-floor",
        choices=("none", "zero", "own"),
        default="none",
        help="how low the cost critic may count (joint/separate; a deviation): none as "
        "published, zero = max(Q_c, 0), own = max(Q_c, the trajectory's own cost-to-go)",
    )
    parser.add_argument(
        "--pf",
        choices=("paper", "near", "osrl", "none"),
        default="paper",
        help="Pareto-frontier augmentation: paper = Algorithm 4, near = its source drawn from "
        "the --near-delta band under the frontier (a deviation), osrl = CDT's, none = "
        "Ablation 2",
    )
    parser.add_argument(
        "--near-delta",
        type=float,
        default=None,
        help="--pf near: the band's depth under PF(kappa) as a share of the return range "
        "(default 0.1)",
    )
    parser.add_argument(
        "--max-kappa-error",
        type=float,
        default=0.0,
        help="relabel only trajectories whose selected cost critic reads their C_0 within "
        "this many cost units (joint/separate; a deviation; 0: off, as published)",
    )
    parser.add_argument("--pf-samples", type=int, default=None, help="Algorithm 4 draws")
    parser.add_argument(
        "--augment-percent",
        type=float,
        default=None,
        help="size of OSRL's augmentation (--pf osrl) as a share of the trajectories its "
        "frontier filter keeps (default: OSRL's 0.2)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--tail",
        choices=("error", "drop"),
        default="error",
        help="steps after the last terminal/timeout flag",
    )
    parser.add_argument(
        "--task",
        default=None,
        help="task whose settings apply (OSRL augmentation); default: the file's own",
    )
    parser.add_argument(
        "--out",
        type=Path,
        help="write the trajectory table here (.npz; RelabeledDataset.load reads it back)",
    )


def _demo(steps: int, seed: int) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    import cqdt

    rng = np.random.default_rng(seed)
    length = 200
    n = max(1, steps // length) * length
    timeouts = np.zeros(n, bool)
    timeouts[length - 1 :: length] = True
    u = np.repeat(rng.random(n // length), length)
    data = {
        "observations": rng.standard_normal((n, 8), dtype=np.float32),
        "actions": rng.uniform(-1, 1, (n, 2)).astype(np.float32),
        "rewards": (np.sqrt(u) * 2.5).astype(np.float32),
        "costs": (rng.random(n) < 0.3 * u).astype(np.float32),
        "terminals": np.zeros(n, bool),
        "timeouts": timeouts,
    }
    off = cqdt.episode_offsets(data["terminals"], data["timeouts"])
    rtg, ctg = cqdt.returns_to_go(data["rewards"], off), cqdt.returns_to_go(data["costs"], off)
    q_r = np.stack([rtg + rng.normal(k, 3, n) for k in range(3)]).astype(np.float32)
    q_c = np.stack([ctg + rng.normal(-k, 3, n) for k in range(3)]).astype(np.float32)
    return data, q_r, q_c


def _critics(path: Path, data: dict[str, np.ndarray], units: str) -> tuple[Any, Any]:
    if path.suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                if "q_r" not in z or "q_c" not in z:
                    raise ConfigError(f"{path}: expected arrays 'q_r' and 'q_c'")
                return z["q_r"], z["q_c"]
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:  # not an npz
            if isinstance(err, ConfigError):
                raise
            raise ConfigError(f"{path}: not a readable .npz of q_r, q_c ({err})") from None
    from cqdt.critics import CriticBank

    return CriticBank.load(path).evaluate(data, units=units)


def _task(args: argparse.Namespace) -> Any:
    """The task whose settings apply: `--task`, else the one the dataset file names."""
    from cqdt.data.tasks import get_task

    if args.task is not None:
        return get_task(args.task)
    if args.dataset is None:
        return None
    from cqdt.data.dsrl import read_attrs

    named = read_attrs(args.dataset).get("cqdt_task")
    return get_task(str(named)) if named else None


def main(args: argparse.Namespace) -> int:
    from cqdt.pipeline import check_augment_percent, relabel_for_task
    from cqdt.relabel import COST_CRITIC_MODES, cost_critic_options_set

    q_r: Any = None
    q_c: Any = None
    task = _task(args)
    if args.demo is not None:
        data, q_r, q_c = _demo(args.demo, args.seed)
    else:
        from cqdt.data.dsrl import load_dsrl

        data = load_dsrl(args.dataset)
    if args.critics is not None:
        q_r, q_c = _critics(args.critics, data, args.units)
    share = args.augment_percent
    if share is not None:
        if args.pf != "osrl":
            raise ConfigError("--augment-percent sizes OSRL's augmentation: use it with --pf osrl")
        check_augment_percent(share, "--augment-percent")
    if args.near_delta is not None and args.pf != "near":
        raise ConfigError("--near-delta sets the band of --pf near: use it with --pf near")
    mode = args.mode if q_r is not None else "none"
    in_use = cost_critic_options_set(ctg_floor=args.ctg_floor, max_kappa_error=args.max_kappa_error)
    if in_use and mode not in COST_CRITIC_MODES:
        name, _, what = in_use[0]
        raise ConfigError(
            f"--{name.replace('_', '-')} {what}: it needs critics and --mode joint or separate"
        )
    out = relabel_for_task(
        task,
        data,
        q_r,
        q_c,
        mode=mode,
        method=args.pf,
        ctg_floor=args.ctg_floor,
        max_kappa_error=args.max_kappa_error,
        pf_samples=args.pf_samples,
        augment_percent=share,
        near_delta=args.near_delta,
        seed=args.seed,
        tail=args.tail,
    )
    print(json.dumps(out.stats, indent=2))
    if args.out is not None:
        out.save(args.out)
    return 0
