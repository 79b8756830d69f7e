"""The training config and its presets, as data.

`paper` is Table 5 of the CQDT paper (identical for the five bullet tasks; the per-task
numbers there — state/action dims, horizon, target sweeps — come from `TaskSpec`). A 2-core
CPU cannot run Table 5 (batch 2048 x 100k updates is days), so `cpu-small` (narrower model,
small batch, few updates) is what the quickstart and the CarCircle tests use; `cpu` is the
recipe measured to make CDT follow its target cost on full-size CarCircle and DroneRun
within about 6 min a run on one core (issue 14); `toy` is a tiny model for the stitching CMDP.
Every result records the preset it came from.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, Literal

from cqdt.config import (
    field,
    flat_fields,
    flatten,
    from_flat,
    part_types,
    replace_flat,
    resolve_preset,
)
from cqdt.train_parts import (
    BaselineConfig,
    EvalConfig,
    ModelConfig,
    OptimConfig,
    RelabelConfig,
    RuntimeConfig,
)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One CDT / CQDT / QDT training run; saved as `config.json` next to its outputs.

    The run's own fields are at the top, the rest in one part each (`cqdt.train_parts`).
    Field names are unique across parts, so flat names stay the interface: `replace`,
    `from_flat`, CLI flags, sweep overrides, presets, and `flat()`, the form that
    identifies a run (resume checks, sweep keys) as it did before the parts were nested.
    """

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
    preset: str = field(
        "paper", "preset the other defaults came from (paper, cpu, cpu-small, toy, budget)"
    )
    out: str = field("runs/train", "output folder (config, metrics, checkpoints, plots)")
    seed: int = field(0, "seed for torch, numpy, sampler, critics and evaluation")
    device: str = field("auto", "torch device; auto picks CUDA when present")
    relabel: RelabelConfig = dataclasses.field(default_factory=RelabelConfig)
    model: ModelConfig = dataclasses.field(default_factory=ModelConfig)
    optim: OptimConfig = dataclasses.field(default_factory=OptimConfig)
    baselines: BaselineConfig = dataclasses.field(default_factory=BaselineConfig)
    eval: EvalConfig = dataclasses.field(default_factory=EvalConfig)
    runtime: RuntimeConfig = dataclasses.field(default_factory=RuntimeConfig)

    def flat(self) -> dict[str, Any]:
        """Every field by its flat name (`cqdt.config.flatten`)."""
        return flatten(self)

    def replace(self, **values: Any) -> TrainConfig:
        """This config with fields set by flat name (`cfg.replace(lr=3e-4)` sets
        `optim.lr`); an unknown name is a ConfigError."""
        return replace_flat(self, values)

    @classmethod
    def from_flat(cls, values: Mapping[str, Any]) -> TrainConfig:
        """The config with these flat field values over the defaults."""
        return from_flat(cls, values)

    def model_kwargs(self, state_dim: int, action_dim: int, episode_len: int) -> dict[str, Any]:
        """`CDT(**kwargs)` for this run on a task of these dimensions: the model part, the
        task's sizes and whether the algorithm reads the CTG. A checkpoint stores exactly
        this dict, so a policy loads without its config."""
        return {
            "state_dim": state_dim,
            "action_dim": action_dim,
            "episode_len": episode_len,
            **dataclasses.asdict(self.model),
            "condition_on_cost": self.algo not in COST_BLIND,
        }


#: TrainConfig's fields by the part of a run they set: the run's own, then each part's. The
#: CLI's help groups its options by part; every field is in exactly one part (a test).
PARTS: dict[str, tuple[str, ...]] = {
    "run": tuple(name for name, (where, _, _) in flat_fields(TrainConfig).items() if where is None),
    **{
        name: tuple(f.name for f in dataclasses.fields(tp))
        for name, tp in part_types(TrainConfig).items()
    },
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
    # 2-core CPU, chosen by measurement on full-size CarCircle and DroneRun (docs/RESULTS.md,
    # "The cpu preset" and the sections after it): cpu-small's model read through a 2-step
    # context, 12k updates of 256 windows (about 4 min a DroneRun run, 6 a CarCircle one,
    # on one core), and three named deviations from OSRL's CDT:
    # tokens scaled to O(1) (R x 0.002, C x 0.02, no 50 - C: OSRL's embedding LayerNorm
    # keeps little more than the sign of a large scalar); cost_balanced_capped trajectory
    # weights (equal mass per 10-unit cost bin below OSRL's cap of 70: OSRL's max(0, 70 - C)
    # starves CarCircle's costly trajectories and uniform weights DroneRun's rare cheap
    # ones); and a cosine decay to lr / 10 (the policy swings by tens of cost units between
    # evaluations at a constant lr). Cost rises with kappa on 5 of 5 seeds of each file,
    # mean 0.51 kappa (DroneRun) and 0.80 kappa (CarCircle); DroneRun seed 3 is flat from
    # kappa 10 to 20, and 1 of 10 DroneRun seeds flips to the dear mode at kappa 10. The
    # first cpu preset (batch 128, uniform weights) failed DroneRun (issue 14). Its critics
    # are the `cpu` CPQ preset (20k updates, about 12 min on one core for 3 kappas on
    # CarCircle); the results published before 2026-12-24 used `quickstart`'s 1500.
    "cpu": {
        "base": "cpu-small",
        "seq_len": 2,
        "reward_scale": 0.002,
        "cost_scale": 0.02,
        "cost_transform": False,
        "batch_size": 256,
        "update_steps": 12_000,
        "warmup_steps": 200,
        "lr": 3e-4,
        "lr_schedule": "cosine",
        "sample_weights": "cost_balanced_capped",
        "cpq_preset": "cpu",
        "eval_every": 2000,
        "checkpoint_every": 1000,
        "log_every": 100,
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
        # QDT's CQL critic on the toy keeps the scales it was tuned with (the DT's above)
        "mlp_reward_scale": 0.05,
        "mlp_cost_scale": 0.05,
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
        "mlp_reward_scale": 1.0,
        "mlp_cost_scale": 1.0,
        "eval_every": 0,
        "eval_episodes": 5,
        "eval_envs": 1,
        "checkpoint_every": 500,
        "log_every": 50,
    },
}


def preset(name: str, **overrides: object) -> TrainConfig:
    """The `TrainConfig` of preset `name`, with `overrides` (flat field names) on top."""
    return TrainConfig.from_flat(
        {**resolve_preset(PRESETS, name, "TrainConfig"), **overrides, "preset": name}
    )
