"""Train and evaluate a Table 1 baseline: the shared loop behind `cqdt train --algo A`.

The run folder has the layout of a CDT run (config.json, dataset.json, checkpoint.pt,
metrics, eval.json), and the same guarantees: a second writer is refused, a changed config
or dataset is refused on resume, checkpoints are atomic and checksummed, a run killed at any
point (kill -9 included) resumes bit-identically (the sampling and noise generator is
checkpointed), and a NaN stops the run naming the metric. Evaluation is CDT's protocol: each
κ of `eval_kappas` (the task's 10 / 20 / 40 by default) with that κ's own policy, the same
episode seeds, DSRL-normalized reward and cost / κ.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from cqdt import tuning
from cqdt.algos import MLP_BASELINES, Baseline
from cqdt.algos.base import TransitionTable
from cqdt.checkpoint import load_checkpoint, save_checkpoint, set_rng_state
from cqdt.data.tasks import TaskSpec
from cqdt.errors import CheckpointError, ConfigError, NonFiniteError
from cqdt.evaluate import env_factory, rollout_policy, score
from cqdt.metrics import MetricsLogger, check_finite, kappa_scalars
from cqdt.pipeline import load_checked_dataset, load_dataset
from cqdt.presets import TrainConfig
from cqdt.runtime import resolve_device, seed_everything
from cqdt.train import CHECKPOINT, CONFIG, _eval_metrics, claim_run, resume_check, write_eval

log = logging.getLogger(__name__)

Policy = Callable[[np.ndarray], np.ndarray]


def train_baseline(cfg: TrainConfig, out: Path, *, quiet: bool, final_eval: bool) -> Path:
    """Run (or resume) the baseline `cfg.algo` in the (locked) folder `out`."""
    expect_hash = resume_check(cfg, out)
    device = tuning.apply(tuning.Runtime.of(cfg))["device"]
    task, dataset, data_hash = load_checked_dataset(cfg, out, expect_hash)
    kappas = tuple(float(k) for k in (cfg.eval.eval_kappas or task.eval_kappas))
    # Only a run that really started claims its folder (bad input fails before it).
    if cfg.algo == "cpq":
        from cqdt.algos.cpq import train_cpq_policies
        from cqdt.critics.config import validate_kappas

        validate_kappas(kappas)
        claim_run(cfg, out, data_hash)
        seed_everything(cfg.seed)
        policies, step = train_cpq_policies(cfg, out, task, dataset, kappas, quiet=quiet)
    else:
        seed_everything(cfg.seed)  # the init must not depend on what loading consumed
        algo, table = _instantiate(cfg, task, dataset, kappas, device)  # bad data fails here
        claim_run(cfg, out, data_hash)
        step = _train_mlp(cfg, out, algo, table, device, quiet=quiet)
        policies = _policies(algo.eval(), kappas, device, seed=cfg.seed + 10_000)
    if final_eval:
        rows = evaluate_policies(policies, task, kappas, cfg)
        with MetricsLogger(out) as metrics:
            metrics.log(step, _eval_metrics(rows))
        write_eval(out, cfg, task.name, step, rows)
    return out


def _instantiate(
    cfg: TrainConfig,
    task: TaskSpec,
    dataset: dict[str, Any],
    kappas: Sequence[float],
    device: torch.device,
) -> tuple[Baseline, TransitionTable]:
    """`cfg.algo` for `kappas` over `dataset`, and its data table, on `device`."""
    table = TransitionTable(
        dataset,
        reward_scale=cfg.baselines.mlp_reward_scale,
        cost_scale=cfg.baselines.mlp_cost_scale,
        device=device,
    )
    algo = MLP_BASELINES[cfg.algo](
        kappas, task.obs_dim, task.act_dim, task.episode_len, cfg, table
    ).to(device)
    return algo, table


def _train_mlp(
    cfg: TrainConfig,
    out: Path,
    algo: Baseline,
    table: TransitionTable,
    device: torch.device,
    *,
    quiet: bool,
) -> int:
    """Train (or resume) `algo` to cfg.optim.update_steps; returns the step reached."""
    gen = torch.Generator(device=device)
    gen.manual_seed(cfg.seed)
    ckpt, step = out / CHECKPOINT, 0
    if ckpt.exists():
        payload = load_checkpoint(ckpt, map_location=device)
        state = payload["trainer"]
        try:
            algo.load_state_dict(state["model"])
            for name, opt in algo.opt.items():
                opt.load_state_dict(state["optim"][name])
        except (KeyError, RuntimeError, ValueError) as err:
            raise CheckpointError(f"{ckpt}: does not match {cfg.algo} ({err})") from None
        gen.set_state(state["generator"].cpu())
        set_rng_state(payload["rng"])
        step = int(state["step"])
        log.info("resumed %s at step %d", out, step)
    if step > cfg.optim.update_steps:
        raise CheckpointError(f"{ckpt}: step {step} > update_steps {cfg.optim.update_steps}")

    def checkpoint() -> None:
        bad = [n for n, p in algo.named_parameters() if not bool(p.isfinite().all())]
        if bad:  # a finite loss can still come with an update that overflowed
            raise NonFiniteError(
                f"{cfg.algo} update {step}: parameter {bad[0]} is not finite; {ckpt} "
                "(if any) is the last good state"
            )
        save_checkpoint(
            ckpt,
            {
                "model": algo.state_dict(),
                "optim": {name: opt.state_dict() for name, opt in algo.opt.items()},
                "generator": gen.get_state(),
                "step": step,
            },
            algo=cfg.algo,
            kappas=list(algo.kappas),
        )

    bar = tqdm(
        total=cfg.optim.update_steps,
        initial=step,
        disable=quiet,
        desc=f"train {cfg.algo}",
        dynamic_ncols=True,
    )
    with MetricsLogger(out) as metrics:
        while step < cfg.optim.update_steps:
            stats = algo.update(algo.sample(table, gen, cfg.baselines.mlp_batch_size), gen)
            step += 1
            check_finite(stats, step, out, what=cfg.algo)
            bar.update(1)
            if step % cfg.runtime.log_every == 0 or step == cfg.optim.update_steps:
                metrics.log(step, kappa_scalars(stats, algo.kappas))
            if step % cfg.runtime.checkpoint_every == 0 or step == cfg.optim.update_steps:
                checkpoint()
        if not ckpt.exists():  # update_steps == 0: still leave a loadable policy
            checkpoint()
    bar.close()
    return step


def load_baseline(run_dir: str | Path, device: str = "cpu") -> tuple[Baseline, TrainConfig]:
    """The trained baseline (eval mode) and config of a `cqdt train --algo A` run folder."""
    from cqdt.config import load_config

    run = Path(run_dir)
    cfg = load_config(TrainConfig, run / CONFIG)
    if cfg.algo not in MLP_BASELINES:
        raise ConfigError(f"{run} is a {cfg.algo} run, not an MLP baseline")
    payload = load_checkpoint(run / CHECKPOINT)
    task, dataset = load_dataset(cfg)
    kappas = payload["extra"].get("kappas") or list(cfg.eval.eval_kappas or task.eval_kappas)
    algo, _ = _instantiate(cfg, task, dataset, kappas, resolve_device(device))
    try:
        algo.load_state_dict(payload["trainer"]["model"])
    except RuntimeError as err:
        raise CheckpointError(f"{run / CHECKPOINT}: does not match {cfg.algo} ({err})") from None
    return algo.eval(), cfg


def policy_of(algo: Baseline, index: int, gen: torch.Generator) -> Policy:
    """Policy `index` of `algo` as `obs f32 [B, S] -> actions [B, A]`; `gen` feeds its
    noise where the evaluation action is stochastic (BCQ-L's VAE z)."""
    device = next(algo.parameters()).device

    @torch.no_grad()
    def act(obs: np.ndarray) -> np.ndarray:
        x = torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32)).to(device)
        return algo.act(x, gen)[index].float().cpu().numpy()

    return act


def _policies(
    algo: Baseline, kappas: Sequence[float], device: torch.device, seed: int
) -> list[Policy]:
    """One policy per κ (BC-All's one policy for all), sharing one seeded generator."""
    gen = torch.Generator(device=device)
    gen.manual_seed(seed)
    return [policy_of(algo, i if algo.per_kappa else 0, gen) for i in range(len(kappas))]


def evaluate_policies(
    policies: Sequence[Policy], task: TaskSpec, kappas: Sequence[float], cfg: TrainConfig
) -> list[dict[str, Any]]:
    """Each κ's policy rolled out with CDT's episode seeds; cost normalized by that κ."""
    make = env_factory(task)
    rows: list[dict[str, Any]] = []
    for policy, kappa in zip(policies, kappas, strict=True):
        episodes, _ = rollout_policy(
            policy,
            make,
            episodes=cfg.eval.eval_episodes,
            episode_len=task.episode_len,
            seed=cfg.seed + 10_000,
            num_envs=cfg.eval.eval_envs,
        )
        rows.append(
            {
                "target_return": None,
                "target_cost": kappa,
                "kappa": kappa,
                **score(task, episodes, kappa),
            }
        )
    return rows
