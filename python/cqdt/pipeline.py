"""Dataset → (critics) → relabel + PF augmentation → window sampler, per algorithm.

- `cdt`:  no relabel, OSRL's PF augmentation (`mode="none", pf_method="osrl"`).
- `cqdt`: CPQ critics for every κ, κ selection and the joint backward relabel, then the
  paper's PF augmentation (`mode="joint", pf_method="paper"`); `--separate` is Ablation 1.
- `qdt`:  QDT as published (Yamagata et al. 2023), the paper's Figure 1 foil: a CQL critic
  (`cqdt.algos.cql`), V(s) = the mean over 10 policy actions of its ensemble-mean Q, the
  reward-only backward rule R̂_t = r_t + max(R̂_{t+1}, V(s_{t+1})) (`mode="reward_only"`,
  R̂ = r at the last step), no PF augmentation (no cost to trade off), and a DT that does
  not read the CTG.
- `qdt-cpq`: the same relabel and DT with the CPQ bank's least constrained critic (largest
  κ) and its Q(s_t, a_t) in place of V: this project's first QDT, weaker than published
  because that critic's reward targets are gated by its cost critic.
`pf_method` (`--pf-method paper|near|osrl`) overrides each algorithm's augmentation: the
paper says CQDT "employs the same data enhancement strategy as CDT" (Appendix A.2) and then
prints Algorithm 4, which is not what OSRL's CDT does, so both readings are offered; `near`
(a deviation) is Algorithm 4 with its source drawn from a δ-band under the frontier, which
stops the listing from piling its copies onto the frontier's few argmax trajectories.
`pf=False` (`--no-pf`) turns the augmentation off for any of them. Everything is seeded
from the run seed, so a resumed run rebuilds exactly the data it had.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Sequence
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from cqdt.data.tasks import TaskSpec, get_task
from cqdt.errors import ConfigError, InvalidDatasetError
from cqdt.presets import TrainConfig

if TYPE_CHECKING:
    from cqdt.relabel import CtgFloor
    from cqdt.relabeled import RelabeledDataset

log = logging.getLogger(__name__)

Mode = Literal["joint", "separate", "reward_only", "none"]
PFMethod = Literal["paper", "near", "osrl", "none"]
RELABEL_MODE: dict[str, Mode] = {
    "cdt": "none",
    "cqdt": "joint",
    "qdt": "reward_only",
    "qdt-cpq": "reward_only",
}
PF_METHOD: dict[str, PFMethod] = {"cdt": "osrl", "cqdt": "paper", "qdt": "none", "qdt-cpq": "none"}


@dataclasses.dataclass
class TrainingData:
    """What training needs: the task, raw arrays, the relabeled view and its stats."""

    task: TaskSpec
    dataset: dict[str, np.ndarray]
    relabeled: Any
    critics_dir: Path | None
    stats: dict[str, Any]
    data_hash: str = ""  # content hash of `dataset` (what a resume must find again)


def packaged_dataset(name: str) -> Path:
    """Path of a dataset shipped inside the package (`cqdt/resources/<name>`)."""
    path = Path(str(resources.files("cqdt") / "resources" / name))
    if not path.is_file():
        raise ConfigError(f"packaged dataset {name} is missing from {path.parent}")
    return path


def load_dataset(cfg: TrainConfig) -> tuple[TaskSpec, dict[str, np.ndarray]]:
    """The run's task and dataset: `cfg.dataset`, else a toy's generator / packaged file."""
    from cqdt.data.dsrl import load_dsrl, resolve_dataset

    task = get_task(cfg.task)
    if cfg.dataset:
        return task, load_dsrl(cfg.dataset, obs_dim=task.obs_dim, act_dim=task.act_dim)
    if task.generate is not None:
        return task, task.generate()  # the task's one dataset, whatever the run seed
    if task.name == "CarCircle":
        return task, load_dsrl(packaged_dataset("carcircle_small.hdf5"))
    return task, load_dsrl(resolve_dataset(task.name))


def load_checked_dataset(
    cfg: TrainConfig, out: Path, expect_hash: str | None
) -> tuple[TaskSpec, dict[str, np.ndarray], str]:
    """The run's task, dataset and content hash; a resumed run (`expect_hash`) must find the
    data it started with."""
    from cqdt.data.fingerprint import content_hash

    task, dataset = load_dataset(cfg)
    data_hash = content_hash(dataset)
    if expect_hash is not None and data_hash != expect_hash:
        raise ConfigError(
            f"{out} was trained on other data (content hash {expect_hash}, this dataset "
            f"{data_hash}); use another --out, or the dataset it started with"
        )
    return task, dataset, data_hash


def cpq_config(name: str, options: Sequence[str] = ()) -> Any:
    """CPQ preset by name (`cqdt.critics.config.CPQ_PRESETS`) with a run's `cpq_options`
    (key=value) over it; imports the critics lazily."""
    from cqdt.critics import CPQConfig

    return CPQConfig.preset(name).with_options(options)


def run_cpq_config(cfg: TrainConfig) -> Any:
    """The CPQ config a run's critics train with: its `cpq_preset` with its `cpq_options`
    over it (the one place that knows which run fields make it)."""
    return cpq_config(cfg.relabel.cpq_preset, cfg.relabel.cpq_options)


def critic_kappas(cfg: TrainConfig, task: TaskSpec) -> tuple[float, ...]:
    """The cost limits of a run's critic bank: `relabel.kappas`, else the task's Table 4 list."""
    return tuple(cfg.relabel.kappas) or task.cpq_kappas


def train_critics(
    cfg: TrainConfig,
    task: TaskSpec,
    dataset: dict[str, np.ndarray],
    run_dir: Path,
    *,
    seed: int,
    quiet: bool = False,
) -> Path:
    """Train (or resume, or find finished) the critics a run of `cfg` relabels with.

    `relabel.critics` picks them: CPQ (a `train_cpq` run) or BCQ-L / BEAR-L (a `cqdt train
    --algo` run with one policy per critic κ). What they depend on: the dataset,
    `critic_kappas`, the critic algorithm's config, the episode length, the seed and the
    device; a sweep shares one bank among the runs that agree on those.
    """
    if critic_algorithm(cfg) != "cpq":
        from cqdt.train import train

        return train(
            baseline_critics_config(cfg, task, run_dir, seed), quiet=quiet, final_eval=False
        )
    from cqdt.critics import train_cpq

    return Path(
        train_cpq(
            dataset,
            critic_kappas(cfg, task),
            run_cpq_config(cfg),
            run_dir,
            episode_len=task.episode_len,
            seed=seed,
            device=cfg.device,
            quiet=quiet,
        )
    )


def critic_algorithm(cfg: TrainConfig) -> str:
    """Whose critics a run relabels with: CQL for QDT, else `relabel.critics`."""
    return "cql" if cfg.algo == "qdt" else cfg.relabel.critics


#: The fields of a TrainConfig that a BCQ-L / BEAR-L / CQL critic run depends on.
BASELINE_CRITIC_FIELDS = (
    "task",
    "dataset",
    "device",
    "update_steps",
    "mlp_batch_size",
    "mlp_hidden",
    "mlp_vae_hidden",
    "mlp_lr",
    "gamma",
    "pid",
    "mlp_reward_scale",
    "mlp_cost_scale",
    "checkpoint_every",
    "log_every",
    "num_threads",
)


def baseline_critics_config(cfg: TrainConfig, task: TaskSpec, out: Path, seed: int) -> TrainConfig:
    """The `cqdt train --algo bcq-lag|bear-lag|cql` run behind BCQL-CDT / BEARL-CDT / QDT:
    one policy per critic κ (CQL: one), the run's own budget and mlp_* options, no
    evaluation."""
    flat = cfg.flat()
    return TrainConfig.from_flat(
        {
            **{name: flat[name] for name in BASELINE_CRITIC_FIELDS},
            "algo": critic_algorithm(cfg),
            "preset": cfg.preset,
            "seed": seed,
            "out": str(out),
            "eval_kappas": critic_kappas(cfg, task),
        }
    )


def critic_values(
    cfg: TrainConfig, task: TaskSpec, dataset: dict[str, np.ndarray], out: Path, quiet: bool
) -> tuple[np.ndarray, np.ndarray, Path]:
    """Train (or reuse) the critic bank and evaluate Q_r, Q_c [m, N] on the dataset."""
    from cqdt.algos.critics import load_value_functions

    if cfg.relabel.critics_dir:
        run_dir = Path(cfg.relabel.critics_dir)
    else:
        run_dir = train_critics(cfg, task, dataset, out / "critics", seed=cfg.seed, quiet=quiet)
    bank = load_value_functions(run_dir)
    q_r, q_c = bank.evaluate(dataset, units=cfg.relabel.critic_units)
    if cfg.algo == "qdt-cpq":  # its one reward critic: the least constrained of the bank
        row = int(np.argmax(bank.kappas))
        q_r, q_c = q_r[row : row + 1], q_c[row : row + 1]
    return np.ascontiguousarray(q_r, np.float32), np.ascontiguousarray(q_c, np.float32), run_dir


def check_augment_percent(share: float, name: str) -> None:
    """One rule for OSRL's augmentation share, checked where it is given (`name`: the CLI flag
    or the config field), before any data is read; the core also bounds its size."""
    if not (math.isfinite(share) and share >= 0):
        raise ConfigError(f"{name} must be finite and >= 0, got {share}")


def pf_options(
    task: TaskSpec | None,
    method: str,
    augment_percent: float | None = None,
    near_delta: float | None = None,
) -> dict[str, float] | None:
    """OSRL's per-task augmentation settings (Table/config values from the TaskSpec; OSRL's
    defaults without a task), and its size where `augment_percent` is given (else 0.2);
    for `near`, its δ-band share where `near_delta` is given (else the default 0.1)."""
    if method == "near":
        return None if near_delta is None else {"delta": near_delta}
    if method != "osrl":
        return None
    opts: dict[str, float] = {}
    if task is not None:
        opts = {
            "deg": task.pf_deg,
            "max_reward": task.pf_max_reward,
            "max_rew_decrease": task.pf_max_rew_decrease,
            "min_reward": task.pf_min_reward,
        }
    if augment_percent is not None:
        opts["augment_percent"] = augment_percent
    return opts


def relabel_for_task(
    task: TaskSpec | None,
    dataset: dict[str, np.ndarray],
    q_r: np.ndarray | None,
    q_c: np.ndarray | None,
    *,
    mode: Mode,
    method: PFMethod,
    seed: int,
    ctg_floor: CtgFloor = "none",
    keep_unchanged: bool = True,
    max_kappa_error: float = 0.0,
    pf_samples: int | None = None,
    augment_percent: float | None = None,
    near_delta: float | None = None,
    tail: Literal["error", "drop"] = "error",
) -> Any:
    """The one relabeling step of `cqdt train` and `cqdt relabel`: `relabel_dataset` with
    the task's own OSRL augmentation settings (`pf_options`; OSRL's defaults without a
    task)."""
    from cqdt.relabel import relabel_dataset

    return relabel_dataset(
        dataset,
        q_r,
        q_c,
        mode=mode,
        ctg_floor=ctg_floor,
        pf_method=method,
        pf_samples=pf_samples,
        pf_options=pf_options(task, method, augment_percent, near_delta),
        keep_unchanged=keep_unchanged,
        max_kappa_error=max_kappa_error,
        seed=seed,
        tail=tail,
    )


def check_relabel_rule(cfg: TrainConfig) -> None:
    """The relabel rule's options (`separate`, `ctg_floor`, `max_kappa_error`) change CQDT's
    Algorithm 2 only: refuse them elsewhere, before any critic is trained."""
    from cqdt.kappa_gate import check_kappa_error
    from cqdt.relabel import check_ctg_floor, cost_critic_options_set

    rel = cfg.relabel
    if rel.separate and cfg.algo != "cqdt":
        raise ConfigError("--separate (Ablation 1) applies to --algo cqdt only")
    try:  # the relabel layer's own value rules, raised here as a configuration error
        check_ctg_floor(rel.ctg_floor)
        gate = check_kappa_error(rel.max_kappa_error)
    except InvalidDatasetError as err:
        raise ConfigError(f"TrainConfig.{err}") from None
    in_use = cost_critic_options_set(ctg_floor=rel.ctg_floor, max_kappa_error=gate)
    if in_use and cfg.algo != "cqdt":
        name, _, what = in_use[0]
        raise ConfigError(
            f"--{name.replace('_', '-')} {what} in CQDT's relabel: it applies to --algo cqdt only"
        )


def prepare(
    cfg: TrainConfig, out: Path, *, quiet: bool = False, expect_hash: str | None = None
) -> TrainingData:
    """Build the relabeled dataset for `cfg.algo` (critics are written under `out/critics`).

    `expect_hash`: the content hash a resumed run recorded; other data are refused before
    any critic training.
    """
    from cqdt.data.trajectories import Trajectories

    if cfg.algo not in RELABEL_MODE:
        raise ConfigError(f"unknown algo {cfg.algo!r}; choose from {sorted(RELABEL_MODE)}")
    rel = cfg.relabel
    check_relabel_rule(cfg)
    task, dataset, data_hash = load_checked_dataset(cfg, out, expect_hash)
    # Cheap checks first: a trajectory or a context longer than the task's episode would
    # overflow the timestep table, and must fail before minutes of critic training.
    lengths = Trajectories.of(dataset).lengths
    if lengths.max() > task.episode_len:
        raise ConfigError(
            f"{task.name}: a trajectory has {lengths.max()} steps, more than the task's "
            f"episode_len {task.episode_len} (the timestep table would overflow)"
        )
    if cfg.model.seq_len > task.episode_len:
        raise ConfigError(
            f"TrainConfig.seq_len {cfg.model.seq_len} is longer than {task.name}'s episodes "
            f"({task.episode_len} steps)"
        )
    mode: Mode = "separate" if rel.separate else RELABEL_MODE[cfg.algo]
    method: PFMethod = "none"
    if rel.pf:
        method = PF_METHOD[cfg.algo] if rel.pf_method == "auto" else rel.pf_method
    q_r = q_c = None
    critics_dir = None
    if mode != "none":
        q_r, q_c, critics_dir = critic_values(cfg, task, dataset, out, quiet)
    relabeled = relabel_for_task(
        task,
        dataset,
        q_r,
        q_c,
        mode=mode,
        method=method,
        ctg_floor=rel.ctg_floor,
        keep_unchanged=rel.keep_unchanged,
        max_kappa_error=rel.max_kappa_error,
        augment_percent=rel.augment_percent,
        near_delta=rel.near_delta,
        seed=cfg.seed,
    )
    stats = {"mode": mode, "pf_method": method, **dict(getattr(relabeled, "stats", {}))}
    log.info("relabel %s/%s: %s", mode, method, stats)
    return TrainingData(task, dataset, relabeled, critics_dir, stats, data_hash)


def _weights_option(cfg: TrainConfig) -> Any:
    """The config's `sample_weights` as the sampler takes it ("none": None, uniform)."""
    scheme = cfg.optim.sample_weights
    return None if scheme == "none" else scheme


def sampling_weights(relabeled: RelabeledDataset, cfg: TrainConfig) -> np.ndarray:
    """The per-trajectory weights `make_sampler`'s sampler draws with for `cfg` (ones where
    it draws uniformly), unnormalized: what the diagnostics read the training mass from."""
    from cqdt.sampler import trajectory_weights

    w = trajectory_weights(relabeled, _weights_option(cfg), basis=cfg.optim.weights_basis)
    return np.ones(relabeled.n_traj) if w is None else np.asarray(w, dtype=np.float64)


def make_sampler(data: TrainingData, cfg: TrainConfig, seed: int) -> Any:
    """A `SequenceSampler` over the relabeled data with the config's weights and windows."""
    from cqdt.sampler import SequenceSampler

    opt = cfg.optim
    return SequenceSampler(
        data.relabeled,
        cfg.model.seq_len,
        seed=seed,
        weights=_weights_option(cfg),
        window=opt.window,
        weights_basis=opt.weights_basis,
    )
