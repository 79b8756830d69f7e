"""CPQ as a Table 1 baseline: the critics' own trainer (`cqdt.critics`, Algorithm 3) run for
the evaluation limits, and each κ's actor evaluated as the policy.

Nothing is re-implemented: the run under `<out>/cpq` is a `train_cpq` run (resumable, its
own checkpoints), with the CPQ preset the relabeling critics use (`--cpq-preset`), so CPQ
the baseline and CPQ the critic of CQDT are the same algorithm at the same budget.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cqdt.data.tasks import TaskSpec
from cqdt.presets import TrainConfig

Policy = Callable[[np.ndarray], np.ndarray]


def train_cpq_policies(
    cfg: TrainConfig,
    out: Path,
    task: TaskSpec,
    dataset: dict[str, Any],
    kappas: Sequence[float],
    *,
    quiet: bool,
) -> tuple[list[Policy], int]:
    """Train (or resume) CPQ for `kappas`; its deterministic policy per κ and its step."""
    from cqdt.critics import CriticBank, train_cpq
    from cqdt.pipeline import run_cpq_config

    run = train_cpq(
        dataset,
        kappas,
        run_cpq_config(cfg),
        out / "cpq",
        episode_len=task.episode_len,
        seed=cfg.seed,
        device=cfg.device,
        quiet=quiet,
    )
    bank = CriticBank.load(run, device=cfg.device)
    steps = bank.config.vae_steps + bank.config.update_steps
    return [bank.policy(i) for i in range(len(kappas))], steps
