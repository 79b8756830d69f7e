"""The parts of a `TrainConfig`, one frozen dataclass each (`cqdt.presets.PARTS` lists them).

Why parts: the model is built from its part alone (`TrainConfig.model_kwargs`), and a reader
of `cfg.optim.lr` knows what a field sets. Field names are unique across parts, so the flat
names stay the interface (CLI flags, sweep overrides, preset tables, `TrainConfig.replace`).
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from cqdt.config import field


@dataclasses.dataclass(frozen=True)
class RelabelConfig:
    """What the DT trains on: the augmentation and the critics of the relabeling."""

    pf: bool = field(True, "Pareto-frontier augmentation; --no-pf is Ablation 2")
    pf_method: Literal["auto", "paper", "near", "osrl"] = field(
        "auto",
        "augmentation: paper = Algorithm 4, near = Algorithm 4 with its source drawn from the "
        "near_delta band under the frontier (a deviation), osrl = CDT's; auto: osrl for cdt, "
        "paper for cqdt",
    )
    near_delta: float = field(
        0.1,
        "pf_method near: the band's depth under PF(kappa), as a share of the return range "
        "(0 = Algorithm 4's argmax)",
    )
    augment_percent: float = field(
        0.2,
        "size of OSRL's CDT augmentation (pf_method osrl), as a share of the trajectories its "
        "frontier filter keeps (OSRL: 0.2); Algorithm 4 keeps its own size (a fifth of the "
        "trajectories)",
    )
    separate: bool = field(False, "ablation 1: relabel RTG and CTG separately (cqdt only)")
    ctg_floor: Literal["none", "zero", "own"] = field(
        "none",
        "how low the cost critic may count in Algorithm 2 (cqdt only; a deviation): none as "
        "published, zero = max(Q_c, 0), own = max(Q_c, the trajectory's own cost-to-go)",
    )
    max_kappa_error: float = field(
        0.0,
        "relabel only trajectories whose selected cost critic reads their C_0 within this many "
        "cost units, |Q_c(s_0, a_0) - C_0| (cqdt only; a deviation; 0: off, as published)",
    )
    keep_unchanged: bool = field(
        True, "add every relabeled copy (T ∪ {τ'} as a multiset); --no-keep-unchanged: changed only"
    )
    # critics (cqdt / qdt)
    critics: Literal["cpq", "bcq-lag", "bear-lag"] = field(
        "cpq",
        "value functions of the relabeling: cpq (CQDT), or the Lagrangian baselines' critics"
        " (bcq-lag: BCQL-CDT, bear-lag: BEARL-CDT), trained with the mlp_* options",
    )
    cpq_preset: str = field("paper", "CPQ preset for the critics (cqdt.critics)")
    cpq_options: tuple[str, ...] = field(
        (),
        "CPQ fields over cpq_preset, as key=value (e.g. penalty=osrl tau=0.05), parsed as "
        "`cqdt critics --key value` parses them: a critic variant in one sweep line",
    )
    kappas: tuple[float, ...] = field((), "cost limits of the critics; empty: the task's list")
    critic_units: Literal["horizon", "literal", "timed"] = field(
        "horizon",
        "units of critic values: horizon spreads a discounted value evenly over the remaining "
        "steps; timed (a deviation) reads the cost critic with the trajectory's own cost "
        "timing, C_t / C_t^gamma (cqdt.critics.units)",
    )
    critics_dir: str = field("", "reuse critics trained before (a train_cpq run dir)")


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """The CDT network (Table 5); its fields are `CDT`'s keyword arguments of the same name."""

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


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    """The DT's optimisation: batches, AdamW and its schedule, the loss and the sampler."""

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
    ema_decay: float = field(
        0.0,
        "exponential moving average of the weights (decay per update, warmed up as "
        "min(decay, (1 + t) / (10 + t))), evaluated and saved as the policy; a deviation, to "
        "stop the policy switching between behaviours from one update to the next; 0: off",
    )
    loss_cost_weight: float = field(0.02, "weight of the auxiliary cost-classification loss")
    init_temperature: float = field(0.1, "initial entropy temperature")
    sample_weights: Literal[
        "cost_linear", "cost_inverse", "cost_balanced", "cost_balanced_capped", "none"
    ] = field(
        "cost_linear",
        "trajectory sampling weights: OSRL's max(0, 70 - C) or 1 / (C + 10); cost_balanced "
        "(a deviation): equal mass per 10-unit bin of episode cost; cost_balanced_capped: "
        "the same over C < 70 only (OSRL's support); none: uniform",
    )
    weights_basis: Literal["label", "true"] = field(
        "label",
        "what the named sample weights read: each trajectory's initial CTG label, or (a "
        "deviation) the true cost of the trajectory it copies, so relabeled copies with "
        "understated CTG labels are not drawn as members of rare cheap bins",
    )
    window: Literal["osrl", "full"] = field("osrl", "osrl: any start, right-padded; full: no pads")


@dataclasses.dataclass(frozen=True)
class BaselineConfig:
    """The MLP baselines (bc-all, bc-safe, bcq-lag, bear-lag, coptidice; OSRL's defaults)."""

    mlp_batch_size: int = field(512, "transitions per update of the MLP baselines (OSRL: 512)")
    mlp_hidden: tuple[int, ...] = field((256, 256), "hidden widths of the baselines' networks")
    mlp_vae_hidden: int = field(400, "width of bcq-lag's and bear-lag's behaviour VAE")
    mlp_lr: float | None = field(
        None,
        "learning rate of every baseline network; None: the algorithm's OSRL value "
        "(bc, bcq-lag, bear-lag 1e-3; coptidice 1e-4)",
    )
    gamma: float = field(0.99, "discount of the baselines' critics (and their cost threshold)")
    # Not the DT's token scales (ModelConfig.reward_scale / cost_scale): the cpu preset
    # shrinks those to O(1) tokens, and a critic fed rewards x 0.002 and costs x 0.02 would
    # weigh its PID-Lagrangian penalty 50x less against Q_r than OSRL's baselines do.
    mlp_reward_scale: float = field(
        0.1, "rewards x this for the baselines' critics (OSRL's bcql, bearl, coptidice: 0.1)"
    )
    mlp_cost_scale: float = field(
        1.0, "costs x this for the baselines' critics and cost threshold (OSRL: 1.0)"
    )
    pid: tuple[float, ...] = field(
        (0.1, 0.003, 0.001), "PID gains (KP, KI, KD) of bcq-lag's and bear-lag's multiplier"
    )


#: The eval_targets kinds that score one row per κ, normalized by κ (Table 1's layout).
KAPPA_TARGETS = ("kappas", "frontier")


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """Evaluation: when, how many episodes, at which targets, and the labels of eval.json."""

    eval_every: int = field(2500, "updates between evaluations (0: only at the end)")
    eval_episodes: int = field(10, "episodes per target during training")
    eval_envs: int = field(10, "envs rolled out together (one model call serves all)")
    target_return: float | None = field(None, "evaluation target return; None: the task's")
    eval_kappas: tuple[float, ...] = field(
        (), "evaluation cost limits, each also the target cost; empty: the task's (10 20 40)"
    )
    eval_targets: Literal["kappas", "frontier", "zeroshot", "robust"] = field(
        "kappas",
        "kappas: (R*, κ) per eval limit; frontier: (PF(κ), κ), R* the data's best return at"
        " cost ≤ κ; zeroshot / robust: Table 7's (return, cost) pairs of the task, cost"
        " normalized by the target cost",
    )
    labels: tuple[str, ...] = field(
        (),
        "key=value labels copied into eval.json (a sweep's axes); never change results",
        speed_only=True,
    )


@dataclasses.dataclass(frozen=True)
class RuntimeConfig:
    """Bookkeeping and speed: checkpoints, logs, compile, bf16 and the process settings."""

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
