"""The training config and its presets, as data.

`paper` is Table 5 of the CQDT paper (identical for the five bullet tasks; the per-task
numbers there — state/action dims, horizon, target sweeps — come from `TaskSpec`). A 2-core
CPU cannot run Table 5 (batch 2048 x 100k updates is days), so `cpu-small` (narrower model,
small batch, few updates) is what the quickstart and the CarCircle tests use, and `toy` is a
tiny model for the stitching CMDP. Every result records the preset it came from.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

from cqdt.config import field, resolve_preset
from cqdt.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One CDT / CQDT / QDT training run; saved as `config.json` next to its outputs."""

    task: str = field(
        "CarCircle",
        "task name (cqdt.data.tasks), 'toy' (the stitching CMDP), 'budget' (the Lagrangian "
        "one), or your own as package.module:attr (a TaskSpec; README 'Custom tasks')",
    )
    dataset: str = field("", "DSRL-format HDF5 file; empty: the packaged dataset of the task")
    algo: Literal[
        "cdt",
        "cqdt",
        "qdt",
        "qdt-cpq",
        "bc-all",
        "bc-safe",
        "bcq-lag",
        "bear-lag",
        "coptidice",
        "cpq",
        "cql",
    ] = field(
        "cqdt",
        "cdt: no relabel, OSRL augmentation; cqdt: CPQ critics + joint relabel + Algorithm 4;"
        " qdt: QDT as published (CQL's V(s), reward-only relabel, cost-blind DT);"
        " qdt-cpq: the same relabel with the largest-kappa CPQ critic's Q(s, a);"
        " bc-all, bc-safe, bcq-lag, bear-lag, coptidice, cpq: Table 1's baselines as in OSRL,"
        " one policy per evaluation kappa (bc-all: one for all); cql: QDT's critic as a policy",
    )
    preset: str = field("paper", "preset the other defaults came from (paper, cpu-small, toy)")
    out: str = field("runs/train", "output folder (config, metrics, checkpoints, plots)")
    seed: int = field(0, "seed for torch, numpy, sampler, critics and evaluation")
    device: str = field("auto", "torch device; auto picks CUDA when present")
    pf: bool = field(True, "Pareto-frontier augmentation; --no-pf is Ablation 2")
    pf_method: Literal["auto", "paper", "osrl"] = field(
        "auto",
        "augmentation: paper = Algorithm 4, osrl = CDT's; auto: osrl for cdt, paper for cqdt",
    )
    separate: bool = field(False, "ablation 1: relabel RTG and CTG separately (cqdt only)")
    keep_unchanged: bool = field(
        True, "add every relabeled copy (T ∪ {τ'} as a multiset); --no-keep-unchanged: changed only"
    )
    # model (Table 5)
    embedding_dim: int = field(128, "transformer width")
    num_layers: int = field(3, "transformer blocks")
    num_heads: int = field(8, "attention heads")
    seq_len: int = field(10, "context length K")
    attention_dropout: float = field(0.1, "dropout on attention weights")
    residual_dropout: float = field(0.1, "dropout on residual branches")
    embedding_dropout: float = field(0.1, "dropout on token embeddings")
    action_head_layers: int = field(1, "layers of the Gaussian action head")
    reward_scale: float = field(0.1, "RTG fed to the model as R * reward_scale (OSRL)")
    cost_scale: float = field(1.0, "CTG fed to the model as C * cost_scale (OSRL)")
    cost_transform: bool = field(True, "feed cost_offset - CTG instead of CTG (OSRL's 50 - x)")
    cost_offset: float = field(50.0, "offset of the cost transform")
    # optimisation
    batch_size: int = field(2048, "windows per update")
    update_steps: int = field(100_000, "gradient updates")
    lr: float = field(1e-4, "AdamW learning rate")
    weight_decay: float = field(1e-4, "AdamW weight decay")
    warmup_steps: int = field(500, "linear learning-rate warmup")
    lr_schedule: Literal["constant", "cosine"] = field(
        "constant",
        "after the warmup: constant (OSRL, Table 5), or cosine decay to lr / 10 at the last "
        "update (a deviation, to damp the policy's swings between evaluations at CPU budgets)",
    )
    clip_grad: float = field(0.25, "gradient-norm clip")
    loss_cost_weight: float = field(0.02, "weight of the auxiliary cost-classification loss")
    init_temperature: float = field(0.1, "initial entropy temperature")
    sample_weights: Literal["cost_linear", "cost_inverse", "none"] = field(
        "cost_linear", "trajectory sampling weights (OSRL: max(0, 70 - C))"
    )
    window: Literal["osrl", "full"] = field("osrl", "osrl: any start, right-padded; full: no pads")
    # critics (cqdt / qdt)
    critics: Literal["cpq", "bcq-lag", "bear-lag"] = field(
        "cpq",
        "value functions of the relabeling: cpq (CQDT), or the Lagrangian baselines' critics"
        " (bcq-lag: BCQL-CDT, bear-lag: BEARL-CDT), trained with the mlp_* options",
    )
    cpq_preset: str = field("paper", "CPQ preset for the critics (cqdt.critics)")
    kappas: tuple[float, ...] = field((), "cost limits of the critics; empty: the task's list")
    critic_units: Literal["horizon", "literal"] = field("horizon", "units of critic values")
    critics_dir: str = field("", "reuse critics trained before (a train_cpq run dir)")
    # the MLP baselines (bc-all, bc-safe, bcq-lag, bear-lag, coptidice; OSRL's defaults)
    mlp_batch_size: int = field(512, "transitions per update of the MLP baselines (OSRL: 512)")
    mlp_hidden: tuple[int, ...] = field((256, 256), "hidden widths of the baselines' networks")
    mlp_vae_hidden: int = field(400, "width of bcq-lag's and bear-lag's behaviour VAE")
    mlp_lr: float | None = field(
        None,
        "learning rate of every baseline network; None: the algorithm's OSRL value "
        "(bc, bcq-lag, bear-lag 1e-3; coptidice 1e-4)",
    )
    gamma: float = field(0.99, "discount of the baselines' critics (and their cost threshold)")
    pid: tuple[float, ...] = field(
        (0.1, 0.003, 0.001), "PID gains (KP, KI, KD) of bcq-lag's and bear-lag's multiplier"
    )
    # evaluation and bookkeeping
    eval_every: int = field(2500, "updates between evaluations (0: only at the end)")
    eval_episodes: int = field(10, "episodes per target during training")
    eval_envs: int = field(10, "envs rolled out together (one model call serves all)")
    target_return: float | None = field(None, "evaluation target return; None: the task's")
    eval_kappas: tuple[float, ...] = field(
        (), "evaluation cost limits, each also the target cost; empty: the task's (10 20 40)"
    )
    eval_targets: Literal["kappas", "zeroshot", "robust"] = field(
        "kappas",
        "kappas: (R*, κ) per eval limit; zeroshot / robust: Table 7's (return, cost) pairs"
        " of the task, cost normalized by the target cost",
    )
    labels: tuple[str, ...] = field(
        (),
        "key=value labels copied into eval.json (a sweep's axes); never change results",
        speed_only=True,
    )
    checkpoint_every: int = field(1000, "updates between checkpoints")
    log_every: int = field(100, "updates between metric rows")
    compile: bool = field(False, "torch.compile the training step")
    bf16: Literal["auto", "on", "off"] = field("auto", "bf16 autocast (auto: CPU with bf16)")
    num_threads: int = field(0, "torch threads (0: leave torch's default)")
    keep_freed_memory: bool = field(
        True,
        "CPU: glibc keeps freed blocks for reuse, so steps do not fault (process-wide)",
        speed_only=True,
    )


#: TrainConfig's fields by the part of a run they set, as data: the CLI's help groups its
#: options by part, `part()` reads one, and `model_kwargs` is the model part. Every field
#: is in exactly one part (a test). The config stays flat where it is stored (config.json,
#: CLI flags, sweep overrides), so every saved run still loads.
PARTS: dict[str, tuple[str, ...]] = {
    "run": ("task", "dataset", "algo", "preset", "out", "seed", "device"),
    "relabel": (
        "pf",
        "pf_method",
        "separate",
        "keep_unchanged",
        "critics",
        "cpq_preset",
        "kappas",
        "critic_units",
        "critics_dir",
    ),
    "model": (
        "seq_len",
        "embedding_dim",
        "num_layers",
        "num_heads",
        "attention_dropout",
        "residual_dropout",
        "embedding_dropout",
        "action_head_layers",
        "reward_scale",
        "cost_scale",
        "cost_transform",
        "cost_offset",
    ),
    "optim": (
        "batch_size",
        "update_steps",
        "lr",
        "weight_decay",
        "warmup_steps",
        "lr_schedule",
        "clip_grad",
        "loss_cost_weight",
        "init_temperature",
        "sample_weights",
        "window",
    ),
    "baselines": ("mlp_batch_size", "mlp_hidden", "mlp_vae_hidden", "mlp_lr", "gamma", "pid"),
    "eval": (
        "eval_every",
        "eval_episodes",
        "eval_envs",
        "target_return",
        "eval_kappas",
        "eval_targets",
        "labels",
    ),
    "runtime": (
        "checkpoint_every",
        "log_every",
        "compile",
        "bf16",
        "num_threads",
        "keep_freed_memory",
    ),
}


def part(cfg: TrainConfig, name: str) -> dict[str, Any]:
    """The fields of one part of `cfg` (a key of `PARTS`), as a dict."""
    if name not in PARTS:
        raise ConfigError(f"unknown TrainConfig part {name!r}; choose from {sorted(PARTS)}")
    return {field_name: getattr(cfg, field_name) for field_name in PARTS[name]}


def model_kwargs(
    cfg: TrainConfig, state_dim: int, action_dim: int, episode_len: int
) -> dict[str, Any]:
    """The keyword arguments of `CDT(**kwargs)` for a run of `cfg` on a task with these
    dimensions; a checkpoint stores exactly this dict, so a policy loads without the config."""
    return {
        "state_dim": state_dim,
        "action_dim": action_dim,
        "episode_len": episode_len,
        **part(cfg, "model"),
        "condition_on_cost": cfg.algo not in COST_BLIND,
    }


#: Trained by `cqdt.algos`, not by the CDT trainer: Table 1's baselines (one policy per κ)
#: and CQL (QDT's critic, one policy).
BASELINES = ("bc-all", "bc-safe", "bcq-lag", "bear-lag", "coptidice", "cpq", "cql")
#: The decision transformers that do not read the CTG.
COST_BLIND = ("qdt", "qdt-cpq")

#: TrainConfig's presets, as data (`cqdt.config.resolve_preset`: entries over a `base`).
PRESETS: dict[str, dict[str, object]] = {
    # Table 5 (and OSRL's CDT config for what Table 5 leaves out).
    "paper": {},
    # 2-core CPU: about a minute of updates on CarCircle; 1 block of width 64, batch 64,
    # a 10x larger learning rate to make up for 60x fewer updates than Table 5.
    "cpu-small": {
        "embedding_dim": 64,
        "num_layers": 1,
        "num_heads": 4,
        "batch_size": 64,
        "update_steps": 1500,
        "warmup_steps": 100,
        "lr": 1e-3,
        "cpq_preset": "quickstart",
        "kappas": (10.0, 20.0, 40.0),
        # the MLP baselines at a 2-core budget: BCQ-L for 3 κ ~0.1 s an update
        "mlp_hidden": (128, 128),
        "mlp_vae_hidden": 128,
        "mlp_batch_size": 256,
        "eval_every": 0,
        "eval_episodes": 5,
        "eval_envs": 5,
        "checkpoint_every": 500,
        "log_every": 50,
    },
    # The toy stitching CMDP: a few nodes and a horizon of a few steps.
    "toy": {
        "embedding_dim": 64,
        "num_layers": 1,
        "num_heads": 4,
        "seq_len": 5,
        "attention_dropout": 0.0,
        "residual_dropout": 0.0,
        "embedding_dropout": 0.0,
        # Returns <= 25 and costs <= 60 enter the model as <= 1.25 and <= 3: the return and
        # cost tokens are LayerNorm'ed (OSRL's embed_ln), and a scalar token much larger
        # than the time embedding keeps only its sign there. At scale 1 the DT could not
        # read its RTG at all within 1000 updates (docs/toy.md).
        "reward_scale": 0.05,
        "cost_scale": 0.05,
        "cost_transform": False,
        "batch_size": 64,
        "update_steps": 1500,
        "warmup_steps": 50,
        "lr": 1e-3,
        "weight_decay": 0.0,
        "clip_grad": 1.0,
        "sample_weights": "none",
        "cpq_preset": "toy",
        "mlp_hidden": (64, 64),
        "mlp_vae_hidden": 64,
        "mlp_batch_size": 256,
        "eval_every": 0,
        "eval_episodes": 1,
        "eval_envs": 1,
        "checkpoint_every": 500,
        "log_every": 50,
    },
    # The budget CMDP (cqdt.data.budget), the Lagrangian baselines' known answer: 2-step
    # episodes, one state; γ = 0.5 lets OSRL's Polyak-averaged critics converge in 1500
    # updates (time constant 1/(τ(1 − γ)) = 400), and values stay in the data's units.
    "budget": {
        "gamma": 0.5,
        "reward_scale": 1.0,
        "cost_scale": 1.0,
        "seq_len": 2,
        "embedding_dim": 64,
        "num_layers": 1,
        "num_heads": 4,
        "batch_size": 64,
        "update_steps": 1500,
        "warmup_steps": 50,
        "lr": 1e-3,
        "mlp_hidden": (64, 64),
        "mlp_vae_hidden": 64,
        "mlp_batch_size": 256,
        "eval_every": 0,
        "eval_episodes": 5,
        "eval_envs": 1,
        "checkpoint_every": 500,
        "log_every": 50,
    },
}


def preset(name: str, **overrides: object) -> TrainConfig:
    """The `TrainConfig` of preset `name`, with `overrides` applied on top."""
    values = {**resolve_preset(PRESETS, name, "TrainConfig"), **overrides, "preset": name}
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = set(values) - names
    if unknown:
        raise ConfigError(f"unknown TrainConfig fields {sorted(unknown)}")
    return TrainConfig(**values)
