"""Train CDT / CQDT / QDT end to end, resumably.

The run folder holds `config.json` (the resolved TrainConfig), `checkpoint.pt` (everything
needed to continue: model, optimisers, schedule, temperature, step, RNG states), the
metrics CSV/TensorBoard logs and `eval.json`. Restarting the same command after a kill
continues from the last checkpoint and ends bit-identical to an uninterrupted run (the
sampler's batches are random-access by index, and its position is checkpointed).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from cqdt import tuning
from cqdt.checkpoint import load_checkpoint, save_checkpoint, set_rng_state
from cqdt.config import load_config, result_fields, save_config
from cqdt.data.tasks import TaskSpec
from cqdt.errors import CheckpointError, ConfigError, NonFiniteError
from cqdt.evaluate import default_target_return, evaluate_targets, frontier_returns
from cqdt.io import atomic_write_text, folder_lock
from cqdt.metrics import MetricsLogger
from cqdt.models.cdt import CDT
from cqdt.pipeline import (
    TrainingData,
    check_augment_percent,
    check_relabel_rule,
    make_sampler,
    prepare,
)
from cqdt.presets import BASELINES, TrainConfig
from cqdt.runtime import numeric_path, resolve_device, seed_everything
from cqdt.train_loop import BATCH_KEYS, CDTTrainer, batch_to_tensors
from cqdt.train_parts import KAPPA_TARGETS

log = logging.getLogger(__name__)

CHECKPOINT = "checkpoint.pt"
CONFIG = "config.json"


def validate(cfg: TrainConfig) -> None:
    """Raise ConfigError naming the first field that cannot work."""
    values = cfg.flat()  # the names the messages use, whatever part they are in
    for name in (
        "batch_size",
        "seq_len",
        "embedding_dim",
        "num_layers",
        "num_heads",
        "checkpoint_every",
        "log_every",
        "eval_episodes",
        "eval_envs",
    ):
        if values[name] < 1:
            raise ConfigError(f"TrainConfig.{name} must be >= 1, got {values[name]}")
    if cfg.optim.update_steps < 0 or cfg.eval.eval_every < 0:
        raise ConfigError("TrainConfig.update_steps and eval_every must be >= 0")
    model = cfg.model
    if model.embedding_dim % model.num_heads:
        raise ConfigError(
            f"embedding_dim {model.embedding_dim} is not divisible by num_heads {model.num_heads}"
        )
    decay = cfg.optim.ema_decay
    if not (math.isfinite(decay) and 0 <= decay < 1):
        raise ConfigError(f"TrainConfig.ema_decay must be finite and in [0, 1), got {decay}")
    for name in ("lr", "init_temperature", "clip_grad"):
        value = values[name]
        if not (math.isfinite(value) and value > 0):  # NaN fails both tests
            raise ConfigError(f"TrainConfig.{name} must be finite and > 0, got {value}")
    check_augment_percent(cfg.relabel.augment_percent, "TrainConfig.augment_percent")
    near = cfg.relabel.near_delta
    if not (math.isfinite(near) and 0 <= near <= 1):
        raise ConfigError(f"TrainConfig.near_delta must be a share in [0, 1], got {near}")
    check_relabel_rule(cfg)
    ev = cfg.eval
    if ev.target_return is not None and not math.isfinite(ev.target_return):
        raise ConfigError(f"TrainConfig.target_return must be finite, got {ev.target_return}")
    if not all(math.isfinite(k) and k >= 0 for k in ev.eval_kappas):
        raise ConfigError(f"TrainConfig.eval_kappas must be finite and >= 0, got {ev.eval_kappas}")
    parse_labels(ev.labels)
    if cfg.algo in BASELINES and ev.eval_targets not in KAPPA_TARGETS:
        raise ConfigError(
            f"--algo {cfg.algo} reads no target (return, cost), so only --eval-targets "
            "kappas (or frontier, the same for it) applies; zero-shot and robustness sweeps "
            "are for cdt / cqdt / qdt"
        )
    mlp = cfg.baselines
    if (
        mlp.mlp_batch_size < 1
        or mlp.mlp_vae_hidden < 1
        or not mlp.mlp_hidden
        or min(mlp.mlp_hidden) < 1
    ):
        raise ConfigError(
            "TrainConfig.mlp_batch_size, mlp_vae_hidden and mlp_hidden must be >= 1, got "
            f"{mlp.mlp_batch_size}, {mlp.mlp_vae_hidden}, {mlp.mlp_hidden}"
        )
    for name in ("mlp_reward_scale", "mlp_cost_scale"):
        scale = float(getattr(mlp, name))
        if not (math.isfinite(scale) and scale > 0):
            raise ConfigError(f"TrainConfig.{name} must be finite and > 0, got {scale}")
    if mlp.mlp_lr is not None and not (math.isfinite(mlp.mlp_lr) and mlp.mlp_lr > 0):
        raise ConfigError(f"TrainConfig.mlp_lr must be finite and > 0, got {mlp.mlp_lr}")
    if not (math.isfinite(mlp.gamma) and 0 < mlp.gamma < 1):
        raise ConfigError(f"TrainConfig.gamma must be in (0, 1), got {mlp.gamma}")
    if len(mlp.pid) != 3 or not all(math.isfinite(g) and g >= 0 for g in mlp.pid):
        raise ConfigError(f"TrainConfig.pid must be 3 finite gains >= 0, got {mlp.pid}")


def parse_labels(labels: tuple[str, ...]) -> dict[str, str]:
    """`("variant=sparse", ...)` as a dict; a label without `=` is a ConfigError."""
    out = {}
    for label in labels:
        key, sep, value = label.partition("=")
        if not sep or not key:
            raise ConfigError(f"TrainConfig.labels: {label!r} is not key=value")
        out[key] = value
    return out


# Where a run lives and what it reads are compared by meaning, not spelling: the folder is
# the run itself (it may move), the dataset by its content hash (DATA_KEY), the critics by
# resolved path.
LOCATION_FIELDS = ("out", "dataset")
DATA_KEY = "dataset.json"


def comparable_config(values: dict[str, Any]) -> dict[str, Any]:
    """The fields of a config (in flat form, `TrainConfig.flat`) that a resume must find
    unchanged; flat, so a run saved before the parts were nested compares the same."""
    out = {k: v for k, v in result_fields(TrainConfig, values).items() if k not in LOCATION_FIELDS}
    if out.get("critics_dir"):
        out["critics_dir"] = str(Path(out["critics_dir"]).resolve())
    return out


def _check_same_dataset_path(cfg: TrainConfig, out: Path) -> None:
    saved = load_config(TrainConfig, out / CONFIG).dataset
    same = (
        (Path(saved).resolve() == Path(cfg.dataset).resolve())
        if saved and cfg.dataset
        else (saved == cfg.dataset)
    )
    if not same:
        raise ConfigError(
            f"{out} holds a run on dataset {saved!r}, not {cfg.dataset!r}; use another --out"
        )


def _check_same_config(cfg: TrainConfig, out: Path) -> None:
    saved = comparable_config(load_config(TrainConfig, out / CONFIG).flat())
    current = comparable_config(cfg.flat())
    if saved != current:
        diff = sorted(k for k, v in current.items() if saved.get(k) != v)
        raise ConfigError(
            f"{out} holds a run with a different config (fields {diff}); "
            "use another --out or the same options to resume"
        )


def evaluation_targets(
    cfg: TrainConfig, task: TaskSpec, dataset: Mapping[str, np.ndarray] | None = None
) -> list[tuple[float, float]]:
    """(R*, C*) of every evaluation; each cost is normalized by its own target C*.

    `kappas` (the default) pairs the run's R* with each evaluation limit κ (C* = κ, the
    paper's Table 1 protocol); `frontier` pairs each κ with the training data's PF(κ), so no
    κ row asks for a return its data never reach at that cost (`dataset` is needed; without
    it the targets are checked and R* is NaN); `zeroshot` / `robust` are Table 7's pairs.
    """
    ev = cfg.eval
    if ev.eval_targets in ("zeroshot", "robust"):
        pairs = task.zeroshot_targets if ev.eval_targets == "zeroshot" else task.robust_targets
        if not pairs:
            raise ConfigError(f"{task.name} has no {ev.eval_targets} targets (Table 7)")
        return [(float(r), float(c)) for r, c in pairs]
    kappas = [float(k) for k in (ev.eval_kappas or task.eval_kappas)]
    if ev.eval_targets == "frontier":
        if ev.target_return is not None:
            raise ConfigError("eval_targets 'frontier' sets R* per kappa; drop target_return")
        if dataset is None:
            return [(math.nan, k) for k in kappas]
        return list(zip(frontier_returns(dataset, kappas), kappas, strict=True))
    r_star = ev.target_return if ev.target_return is not None else default_target_return(task)
    return [(float(r_star), k) for k in kappas]


def run_eval(
    model: CDT, cfg: TrainConfig, data: TrainingData, device: torch.device, episodes: int
) -> list[dict[str, float]]:
    """Evaluate at every κ of the task; cost normalized by that κ."""
    return evaluate_targets(
        model,
        data.task,
        evaluation_targets(cfg, data.task, data.dataset),
        episodes=episodes,
        seed=cfg.seed + 10_000,
        num_envs=cfg.eval.eval_envs,
        device=device,
    )


def _eval_metrics(rows: list[dict[str, float]]) -> dict[str, float]:
    out = {}
    unique_kappas = len({row["kappa"] for row in rows}) == len(rows)
    for row in rows:
        tag = f"k{row['kappa']:g}"
        if not unique_kappas:  # a robustness sweep: one cost, many returns
            tag = f"r{row['target_return']:g}_{tag}"
        for key in ("reward", "cost", "norm_reward", "norm_cost"):
            out[f"eval/{key}_{tag}"] = row[key]
    out["eval/norm_reward"] = float(np.mean([r["norm_reward"] for r in rows]))
    out["eval/norm_cost"] = float(np.mean([r["norm_cost"] for r in rows]))
    return out


def final_step(cfg: TrainConfig) -> int:
    """The update count a finished run of `cfg` records in eval.json (CPQ: its preset's
    VAE and CPQ steps; everything else: update_steps)."""
    if cfg.algo == "cpq":
        from cqdt.pipeline import run_cpq_config

        cpq = run_cpq_config(cfg)
        return int(cpq.vae_steps + cpq.update_steps)
    return cfg.optim.update_steps


def resume_check(cfg: TrainConfig, out: Path) -> str | None:
    """Refuse a run folder that holds another config; the content hash its data had."""
    if not (out / CONFIG).exists():
        return None
    _check_same_config(cfg, out)
    if (out / DATA_KEY).exists():
        return recorded_data_hash(out)
    _check_same_dataset_path(cfg, out)  # a run from before the content key
    return None


def recorded_data_hash(out: Path) -> str | None:
    """The content hash of the data the run in `out` started on (None: none recorded)."""
    if not (out / DATA_KEY).exists():
        return None
    value = json.loads((out / DATA_KEY).read_text()).get("content_hash")
    return str(value) if value else None


def run_dataset(run_dir: str | Path, cfg: TrainConfig) -> dict[str, np.ndarray]:
    """The dataset a finished run trained on, checked against the content hash it recorded
    (a file changed since is a ConfigError, not a silently different frontier)."""
    from cqdt.pipeline import load_checked_dataset

    out = Path(run_dir)
    return load_checked_dataset(cfg, out, recorded_data_hash(out))[1]


def claim_run(cfg: TrainConfig, out: Path, data_hash: str) -> None:
    """Write config.json (nested, as `to_dict` lays it out) and the data key. Only a run
    that really started claims its folder: a start that failed on bad input must not make
    the corrected retry look like a "different config"."""
    save_config(cfg, out / CONFIG)
    path = cfg.dataset and str(Path(cfg.dataset).resolve())
    atomic_write_text(out / DATA_KEY, json.dumps({"content_hash": data_hash, "path": path}) + "\n")


def write_eval(
    out: Path, cfg: TrainConfig, task: str, step: int, rows: list[dict[str, Any]]
) -> None:
    """eval.json: what was evaluated, by which run, and its per-target results."""
    summary = {
        "task": task,
        "dataset": cfg.dataset,
        "preset": cfg.preset,
        "algo": cfg.algo,
        "seed": cfg.seed,
        "eval_targets": cfg.eval.eval_targets,
        "labels": parse_labels(cfg.eval.labels),
        "step": step,
        "numeric_path": numeric_path(),  # what decided this run's rounding
        "results": rows,
    }
    atomic_write_text(out / "eval.json", json.dumps(summary, indent=2))


def train(cfg: TrainConfig, *, quiet: bool = False, final_eval: bool = True) -> Path:
    """Run (or resume) training described by `cfg`; returns the run folder.

    The folder is locked while the run writes to it: a second `train` into it is refused.
    """
    validate(cfg)
    with folder_lock(cfg.out) as out:
        return _train(cfg, out, quiet=quiet, final_eval=final_eval)


def _train(cfg: TrainConfig, out: Path, *, quiet: bool, final_eval: bool) -> Path:
    if cfg.algo in BASELINES:
        from cqdt.algos.trainer import train_baseline

        return train_baseline(cfg, out, quiet=quiet, final_eval=final_eval)
    expect_hash = resume_check(cfg, out)
    device = tuning.apply(tuning.Runtime.of(cfg))["device"]
    seed_everything(cfg.seed)
    data = prepare(cfg, out, quiet=quiet, expect_hash=expect_hash)
    claim_run(cfg, out, data.data_hash)
    atomic_write_text(out / "relabel_stats.json", json.dumps(data.stats, indent=2, default=str))
    seed_everything(cfg.seed)  # the model init must not depend on what the critics consumed
    kwargs = cfg.model_kwargs(data.task.obs_dim, data.task.act_dim, data.task.episode_len)
    model = CDT(**kwargs)
    trainer = CDTTrainer(model, cfg, device)
    ckpt = out / CHECKPOINT
    if ckpt.exists():
        payload = load_checkpoint(ckpt, map_location=device)
        trainer.load_state_dict(payload["trainer"])
        set_rng_state(payload["rng"])
        log.info("resumed %s at step %d", out, trainer.step_count)
    opt, rt = cfg.optim, cfg.runtime
    if trainer.step_count > opt.update_steps:
        raise CheckpointError(f"{ckpt}: step {trainer.step_count} > update_steps")
    every = rt.checkpoint_every
    sampler = make_sampler(data, cfg, cfg.seed)
    if ckpt.exists():
        sampler.load_state_dict(payload["extra"]["sampler"])
    meta = {"model_kwargs": kwargs, "task": data.task.name}
    bar = tqdm(
        total=opt.update_steps,
        initial=trainer.step_count,
        disable=quiet,
        desc=f"train {cfg.algo}",
        dynamic_ncols=True,
    )
    # One set of batch buffers for the whole run: each step has finished with its batch (on
    # CPU the tensors alias these arrays) before the next one is gathered into them.
    buffers = sampler.buffers(opt.batch_size, keys=BATCH_KEYS)  # only what the loss reads
    with MetricsLogger(out) as metrics:
        while trainer.step_count < opt.update_steps:
            try:
                batch = sampler.sample(opt.batch_size, out=buffers)
                stats = trainer.step(batch_to_tensors(batch, device))
            except NonFiniteError as err:
                raise NonFiniteError(f"{err}; {_last_good(ckpt)}") from None
            done = trainer.step_count
            bar.update(1)
            if done % rt.log_every == 0 or done == opt.update_steps:
                values = {k: float(v) for k, v in stats.items()}
                values["train/lr"] = float(trainer.sched.get_last_lr()[0])
                metrics.log(done, values)
                bar.set_postfix(loss=f"{values['train/loss']:.3f}")
            if cfg.eval.eval_every and done % cfg.eval.eval_every == 0 and done < opt.update_steps:
                metrics.log(
                    done,
                    _eval_metrics(
                        run_eval(trainer.policy, cfg, data, device, cfg.eval.eval_episodes)
                    ),
                )
            if done % every == 0 or done == opt.update_steps:
                bad = [n for n, p in model.named_parameters() if not bool(p.isfinite().all())]
                if bad:
                    raise NonFiniteError(
                        f"update {done}: parameter {bad[0]} is not finite; {_last_good(ckpt)}"
                    )
                save_checkpoint(ckpt, trainer.state_dict(), sampler=sampler.state_dict(), **meta)
        bar.close()
        if not ckpt.exists():  # update_steps == 0: still leave a loadable policy
            save_checkpoint(ckpt, trainer.state_dict(), sampler=sampler.state_dict(), **meta)
        if final_eval:
            rows = run_eval(trainer.policy, cfg, data, device, cfg.eval.eval_episodes)
            metrics.log(trainer.step_count, _eval_metrics(rows))
            write_eval(out, cfg, data.task.name, trainer.step_count, rows)
    return out


def _last_good(ckpt: Path) -> str:
    """Where a stopped run's last good state is, for the error message."""
    if not ckpt.exists():
        return "no checkpoint was written before it (check the data and the learning rate)"
    step = load_checkpoint(ckpt)["trainer"]["step"]
    return f"the last good checkpoint ({ckpt}, update {step}) is kept"


def load_policy(run_dir: str | Path, device: str = "cpu") -> tuple[CDT, TrainConfig]:
    """The trained model (eval mode) and config of a run folder."""
    run = Path(run_dir)
    cfg = load_config(TrainConfig, run / CONFIG)
    if cfg.algo in BASELINES:
        raise ConfigError(
            f"{run} is a {cfg.algo} run, not a decision transformer: its scores are in "
            "eval.json; load its policy with cqdt.algos.trainer.load_baseline"
        )
    payload = load_checkpoint(run / CHECKPOINT)
    kwargs = payload["extra"].get("model_kwargs")
    if not isinstance(kwargs, dict):
        raise CheckpointError(f"{run / CHECKPOINT}: no model_kwargs; not a cqdt train run")
    model = CDT(**kwargs)
    state = payload["trainer"]
    model.load_state_dict(state.get("ema_model", state["model"]))  # the average, if kept
    done = int(payload["trainer"].get("step", cfg.optim.update_steps))
    if done < cfg.optim.update_steps:  # a killed run: its checkpoint is a partial policy
        log.warning(
            "%s is unfinished: its policy has %d of %d updates (rerun its train command "
            "to finish it)",
            run,
            done,
            cfg.optim.update_steps,
        )
    return model.to(resolve_device(device)).eval(), cfg
