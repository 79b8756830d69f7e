"""`cqdt critics`: train CPQ critics for a list of cost limits in one vectorised run.

    cqdt critics --dataset data.hdf5 --kappas 10 20 40 --out runs/cpq --preset cpu-small

Rerunning the same command on the same --out resumes an interrupted run.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging

import numpy as np

from cqdt.config import add_dataclass_arguments, from_namespace

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from cqdt.critics.config import CPQ_PRESETS, CPQConfig
    from cqdt.presets import PRESETS

    parser.add_argument("--dataset", required=True, help="DSRL-format HDF5 file")
    parser.add_argument("--out", required=True, help="run directory (resumed if it exists)")
    parser.add_argument(
        "--kappas",
        type=float,
        nargs="+",
        default=None,
        help="cost limits; default: the task's Table 4 list (needs --task)",
    )
    parser.add_argument(
        "--task", default=None, help="task name (e.g. CarCircle): default kappas and episode length"
    )
    parser.add_argument(
        "--episode-len",
        type=int,
        default=None,
        help="horizon T of the discounted threshold; default: the task's, "
        "else the longest trajectory in the data",
    )
    parser.add_argument(
        "--preset",
        default="paper",
        help=f"base config, a CPQ preset ({', '.join(CPQ_PRESETS)}; "
        "cqdt.critics.config.CPQ_PRESETS); single options below override it. With "
        f"--critics bcq-lag/bear-lag: a TrainConfig preset ({', '.join(PRESETS)})",
    )
    parser.add_argument(
        "--critics",
        choices=("cpq", "bcq-lag", "bear-lag"),
        default="cpq",
        help="which algorithm's critics: cpq (CQDT), or BCQ-L / BEAR-L's (BCQL-CDT, "
        "BEARL-CDT; needs --task, trains `cqdt train --algo` with --preset's mlp options "
        "and update_steps; the CPQ options below do not apply)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of init, batches and noise")
    parser.add_argument("--device", default="auto", help="auto, cpu, cuda or cuda:N")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    parser.add_argument(
        "--no-report",
        action="store_true",
        help="skip the calibration report written at the end when --task is given "
        "(`cqdt critics report`)",
    )
    group = parser.add_argument_group("CPQ options (override the preset)")
    add_dataclass_arguments(group, CPQConfig)  # type: ignore[arg-type]


def _longest_trajectory(dataset: dict[str, np.ndarray]) -> int:
    ends = np.flatnonzero(np.asarray(dataset["terminals"]) | np.asarray(dataset["timeouts"]))
    starts = np.concatenate([[-1], ends[:-1]])
    return int((ends - starts).max()) if ends.size else len(dataset["terminals"])


def main(args: argparse.Namespace) -> int:
    import torch

    from cqdt.critics import CPQConfig, train_cpq
    from cqdt.data.dsrl import load_dsrl
    from cqdt.errors import ConfigError

    if args.threads:
        torch.set_num_threads(args.threads)
    if args.critics != "cpq":
        return _lagrangian_critics(args)
    cfg = from_namespace(CPQConfig, args, base=CPQConfig.preset(args.preset))
    task = None
    if args.task:
        from cqdt.data.tasks import get_task

        task = get_task(args.task)
    kappas = args.kappas if args.kappas is not None else (task.cpq_kappas if task else None)
    if kappas is None:
        raise ConfigError("give --kappas, or --task to use its Table 4 cost-limit list")
    dims = {"obs_dim": task.obs_dim, "act_dim": task.act_dim} if task else {}
    dataset = load_dsrl(args.dataset, **dims)  # a file of another task fails here, not later
    episode_len = args.episode_len or (task.episode_len if task else _longest_trajectory(dataset))
    log.info(
        "CPQ for kappas %s, T = %d, config %s", list(kappas), episode_len, dataclasses.asdict(cfg)
    )
    run_dir = train_cpq(
        dataset,
        kappas,
        cfg,
        args.out,
        episode_len=episode_len,
        seed=args.seed,
        device=args.device,
        quiet=args.quiet,
    )
    print(run_dir)
    if task is not None and not args.no_report:
        from cqdt.critics.report import format_report, write_critics_report

        report, _, _ = write_critics_report(run_dir, dataset, task, seed=args.seed)
        print(format_report(report))
    return 0


def _lagrangian_critics(args: argparse.Namespace) -> int:
    """BCQ-L / BEAR-L critics for the κ list: a `cqdt train --algo` run, not evaluated."""
    from cqdt.errors import ConfigError
    from cqdt.presets import preset
    from cqdt.train import train

    if not args.task:
        raise ConfigError(f"--critics {args.critics} needs --task (dimensions, horizon, kappas)")
    from cqdt.data.tasks import get_task

    task = get_task(args.task)
    kappas = tuple(args.kappas) if args.kappas is not None else task.cpq_kappas
    cfg = preset(
        args.preset,
        task=task.name,
        dataset=args.dataset,
        algo=args.critics,
        eval_kappas=kappas,
        seed=args.seed,
        device=args.device,
        out=args.out,
        num_threads=args.threads or 0,
    )
    print(train(cfg, quiet=args.quiet, final_eval=False))
    return 0
