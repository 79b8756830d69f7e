"""The CPQ training loop: VAE pre-training, ν calibration, then vectorised CPQ for all κ.

A run is resumable: every `checkpoint_every` steps (and on Ctrl-C) model, optimizers,
RNG state and step go to `checkpoint.pt` atomically; calling `train_cpq` again on the same
directory with the same data and config continues from there (and returns at once when done).
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from cqdt import tuning
from cqdt.critics.checkpoint import (
    FORMAT_VERSION,
    load_checkpoint,
    meta_differences,
    read_run_meta,
    save_checkpoint,
    write_run_meta,
)
from cqdt.critics.config import CPQConfig, validate_kappas
from cqdt.critics.cpq import Batch, CPQModel, CPQOptimizers, cpq_step, vae_step
from cqdt.critics.transitions import (
    TRANSITION_KEYS,
    check_arrays,
    fingerprint,
    legacy_fingerprint,
)
from cqdt.critics.vae import calibrate_threshold
from cqdt.errors import CheckpointError, ConfigError, NonFiniteError
from cqdt.io import folder_lock
from cqdt.metrics import MetricsLogger, check_finite, kappa_scalars
from cqdt.runtime import cpu_supports_bf16, seed_everything

log = logging.getLogger(__name__)


def resolve_amp(amp: str, device: torch.device) -> bool:
    """bf16 autocast on? "auto" = only on a CPU with native bf16 (where it is ~2.5x faster)."""
    if amp == "off":
        return False
    if amp == "bf16":
        return True
    return device.type == "cpu" and cpu_supports_bf16()


def _tensors(arrays: Mapping[str, np.ndarray], cfg: CPQConfig, dev: torch.device) -> Batch:
    """The whole dataset on `dev`, in critic units (scaled rewards/costs, not-done mask)."""
    done = arrays["terminals"].copy()
    if not cfg.bootstrap_timeouts:
        done |= arrays["timeouts"]

    def put(x: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32)).to(dev)

    return Batch(
        obs=put(arrays["observations"]),
        act=put(arrays["actions"]),
        next_obs=put(arrays["next_observations"]),
        reward=put(arrays["rewards"] * np.float32(cfg.reward_scale)),
        cost=put(arrays["costs"] * np.float32(cfg.cost_scale)),
        not_done=put(1.0 - done.astype(np.float32)),
    )


def _run_meta(
    arrays: Mapping[str, np.ndarray],
    kappas: tuple[float, ...],
    cfg: CPQConfig,
    episode_len: int,
    seed: int,
) -> dict[str, Any]:
    meta = {
        "format_version": FORMAT_VERSION,
        "kappas": list(kappas),
        "episode_len": episode_len,
        "seed": seed,
        "obs_dim": int(arrays["observations"].shape[1]),
        "act_dim": int(arrays["actions"].shape[1]),
        "n_transitions": int(arrays["rewards"].shape[0]),
        "dataset_fingerprint": fingerprint(arrays),
        "config": dataclasses.asdict(cfg),
    }
    normalised: dict[str, Any] = json.loads(json.dumps(meta))
    return normalised  # tuples → lists, as read back from run.json


def train_cpq(
    dataset: Mapping[str, Any],
    kappas: Sequence[float],
    cfg: CPQConfig,
    out_dir: str | Path,
    *,
    episode_len: int,
    seed: int = 0,
    device: str = "auto",
    quiet: bool = False,
) -> Path:
    """Train CPQ for every cost limit in `kappas` in one vectorised run; returns the run dir.

    `dataset` is a DSRL-layout dict; `episode_len` T sets the discounted threshold
    κ(1−γ^T)/((1−γ)T). Load the result with `CriticBank.load(run_dir)`. The folder is
    locked while the run writes to it: a second writer is refused.
    """
    with folder_lock(out_dir):
        return _train(
            dataset,
            kappas,
            cfg,
            out_dir,
            episode_len=episode_len,
            seed=seed,
            device=device,
            quiet=quiet,
        )


def _train(
    dataset: Mapping[str, Any],
    kappas: Sequence[float],
    cfg: CPQConfig,
    out_dir: str | Path,
    *,
    episode_len: int,
    seed: int = 0,
    device: str = "auto",
    quiet: bool = False,
    stop_at: int | None = None,
) -> Path:
    """`train_cpq` with `stop_at`: checkpoint and return after that many total steps (tests
    use it to simulate an interrupted run)."""
    cfg.validate()
    kappa_t = validate_kappas(kappas)
    if int(episode_len) < 1:
        raise ConfigError(f"episode_len must be >= 1, got {episode_len}")
    arrays = check_arrays(dataset, TRANSITION_KEYS)
    a_max = float(np.abs(arrays["actions"]).max())
    if a_max > cfg.max_action * (1 + 1e-3):
        log.warning(
            "dataset actions reach |a| = %.3f > max_action = %g; the tanh policy and "
            "decoder cannot produce them",
            a_max,
            cfg.max_action,
        )
    dev = tuning.apply(tuning.Runtime.of(cfg, device=device))["device"]
    amp = resolve_amp(cfg.amp, dev)
    run_dir = Path(out_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    meta = _run_meta(arrays, kappa_t, cfg, int(episode_len), int(seed))
    state = None
    if (run_dir / "run.json").exists():
        old = read_run_meta(run_dir)
        if len(str(old.get("dataset_fingerprint"))) == 8:  # a run from before full hashing
            meta = {**meta, "dataset_fingerprint": legacy_fingerprint(arrays)}
        diffs = meta_differences(old, meta)
        if diffs:
            raise CheckpointError(
                f"{run_dir} holds a run with different {', '.join(diffs)}; use a new --out"
            )
        if (run_dir / "checkpoint.pt").exists():
            state = load_checkpoint(run_dir)
    else:
        write_run_meta(run_dir, meta)

    seed_everything(seed)
    model = CPQModel(kappa_t, meta["obs_dim"], meta["act_dim"], int(episode_len), cfg).to(dev)
    opt = CPQOptimizers.build(model, cfg)
    gen = torch.Generator(device=dev)
    gen.manual_seed(seed)
    total = cfg.vae_steps + cfg.update_steps
    step = 0
    if state is not None:
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optim"])
        gen.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
        step = int(state["step"])
        if step >= total:
            return run_dir
        log.info("resuming %s at step %d of %d", run_dir, step, total)

    def checkpoint() -> None:
        bad = [name for name, p in model.named_parameters() if not bool(p.isfinite().all())]
        if bad:  # a finite loss can still come with an update that overflowed
            raise NonFiniteError(
                f"CPQ update {step}: parameter {bad[0]} is not finite; "
                f"{run_dir / 'checkpoint.pt'} (if any) is the last good state"
            )
        save_checkpoint(
            run_dir,
            {
                "step": step,
                "total_steps": total,
                "model": model.state_dict(),
                "optim": opt.state_dict(),
                "generator": gen.get_state(),
                "torch_rng": torch.get_rng_state(),
            },
        )

    data = _tensors(arrays, cfg, dev)
    n = data.reward.shape[0]
    end = total if stop_at is None else min(total, stop_at)
    bar = tqdm(total=total, initial=step, disable=quiet, desc="cpq", dynamic_ncols=True)
    try:
        with MetricsLogger(run_dir) as logger:
            while step < end:
                idx = torch.randint(n, (cfg.batch_size,), generator=gen, device=dev)
                if step < cfg.vae_steps:
                    metrics = vae_step(model, opt, data.obs[idx], data.act[idx], gen, cfg, amp)
                else:
                    if torch.isnan(model.ood_threshold):
                        _calibrate(model, data, cfg, amp)
                        logger.log(step, {"ood/threshold": float(model.ood_threshold)})
                    batch = Batch(*(x[idx] for x in data))
                    metrics = cpq_step(model, opt, batch, gen, cfg, amp)
                step += 1
                check_finite(metrics, step, run_dir, what="CPQ")
                bar.update(1)
                if step % cfg.log_every == 0 or step == total:
                    logger.log(step, kappa_scalars(metrics, kappa_t))
                if step % cfg.checkpoint_every == 0 and step < end:
                    checkpoint()
            if step == total and torch.isnan(model.ood_threshold):
                _calibrate(model, data, cfg, amp)  # update_steps == 0: still a usable ν
            checkpoint()
    except KeyboardInterrupt:
        checkpoint()
        log.warning("interrupted at step %d; rerun the same command to resume", step)
        raise
    finally:
        bar.close()
    return run_dir


def _calibrate(model: CPQModel, data: Batch, cfg: CPQConfig, amp: bool) -> None:
    """Fix ν's threshold d (Algorithm 3, line 5) once the VAE is trained."""
    if cfg.ood_threshold is not None:
        d = float(cfg.ood_threshold)
    else:
        with torch.autocast(data.obs.device.type, dtype=torch.bfloat16, enabled=amp):
            d = calibrate_threshold(model.vae, data.obs, data.act, cfg.ood_quantile)
    model.ood_threshold.fill_(d)
    log.info("OOD threshold d = %.4g (KL quantile %.2f)", d, cfg.ood_quantile)
