"""CPQConfig: every CPQ hyper-parameter, with the paper's Table 4 and OSRL's defaults."""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any, Literal

from cqdt.config import add_dataclass_arguments, field, from_namespace, resolve_preset
from cqdt.errors import ConfigError


class _OptionParser(argparse.ArgumentParser):
    """argparse that raises ConfigError where it would print usage and exit."""

    def error(self, message: str) -> Any:
        raise ConfigError(f"{self.prog}: {message}")


@dataclasses.dataclass(frozen=True)
class CPQConfig:
    """CPQ settings. Defaults = paper Table 4 where it speaks, OSRL's CPQ where it is silent.

    Deliberate choices (see docs/critics.md): the cost critic's OOD penalty carries its
    gradient (`penalty="paper"`, Eq. 2) unless `penalty="osrl"`; ν uses a fixed KL threshold d
    calibrated once after VAE pre-training (Algorithm 3, lines 1–5); only `terminals` stop
    bootstrapping, timeouts are bootstrapped through (`bootstrap_timeouts`).
    """

    actor_hidden: tuple[int, ...] = field((256, 256), "actor hidden layer sizes (Table 4)")
    critic_hidden: tuple[int, ...] = field((256, 256), "critic hidden layer sizes (Table 4)")
    vae_hidden: int = field(400, "CVAE hidden size (Table 4)")
    vae_latent: int | None = field(None, "CVAE latent size; None = 2 x action dim (OSRL)")
    vae_beta: float = field(0.5, "KL weight beta of the ELBO (OSRL config)")
    num_q: int = field(2, "reward critics per cost limit (ensemble min)")
    num_qc: int = field(2, "cost critics per cost limit (ensemble min)")
    sample_action_num: int = field(10, "policy actions sampled per state for the OOD penalty")
    batch_size: int = field(2048, "transitions per update (Table 4; OSRL uses 512)")
    update_steps: int = field(100_000, "CPQ updates after VAE pre-training (Table 4)")
    vae_steps: int = field(100_000, "VAE pre-training updates (OSRL trains it 100k steps)")
    actor_lr: float = field(1e-4, "actor Adam learning rate (Table 4)")
    critic_lr: float = field(1e-3, "reward and cost critic Adam learning rate (Table 4)")
    vae_lr: float = field(1e-3, "CVAE Adam learning rate (Table 4)")
    alpha_lr: float = field(1e-4, "step size of the OOD-penalty multiplier log(alpha) (OSRL)")
    init_log_alpha: float = field(0.0, "initial log(alpha)")
    log_alpha_min: float = field(-5.0, "lower clamp of log(alpha) (OSRL)")
    log_alpha_max: float = field(5.0, "upper clamp of log(alpha) (OSRL)")
    gamma: float = field(0.99, "critic discount (OSRL)")
    tau: float = field(0.005, "target-network Polyak rate (OSRL)")
    reward_scale: float = field(0.1, "rewards are multiplied by this for the critic (OSRL)")
    cost_scale: float = field(1.0, "costs are multiplied by this for the critic (OSRL)")
    qc_scalar: float = field(1.5, "OOD cost target = qc_scalar x discounted threshold (OSRL)")
    penalty: Literal["paper", "osrl"] = field(
        "paper", "paper: -alpha E[Qc nu] with gradient; osrl: constant term (plain TD)"
    )
    cost_ensemble: Literal["min", "max"] = field(
        "min", "cost-critic ensemble reduction: min = OSRL (optimistic), max = pessimistic"
    )
    cost_head: Literal["linear", "softplus"] = field(
        "linear",
        "cost critic output: linear = CPQ; softplus = Q_c >= 0 everywhere, as costs are "
        "(a deviation: the actor cannot find actions whose Q_c is negative)",
    )
    actor_bc: float = field(
        0.0, "TD3+BC weight a: actor loss -a*gate*Qr/mean|gate*Qr| + |pi - a_data|^2; 0 = CPQ"
    )
    actor_unsafe: Literal["zero", "cost"] = field(
        "zero",
        "actor samples with Qc > threshold: zero = CPQ (no gradient); cost = descend Qc (CRPO)",
    )
    ood_quantile: float = field(0.9, "d = this quantile of the VAE KL over dataset pairs")
    ood_threshold: float | None = field(None, "fixed KL threshold d; None = calibrate")
    osrl_ood_quantile: float = field(0.75, "per-batch KL quantile flagging OOD (penalty=osrl)")
    bootstrap_timeouts: bool = field(True, "bootstrap through DSRL timeouts (mask terminals)")
    max_action: float = field(1.0, "action bound of the tanh policy and decoder")
    amp: Literal["off", "bf16", "auto"] = field(
        "off", "bf16 autocast of hidden layers: off, bf16, or auto (when the CPU has bf16)"
    )
    checkpoint_every: int = field(5000, "steps between resumable checkpoints")
    log_every: int = field(1000, "steps between metric rows")
    keep_freed_memory: bool = field(
        True,
        "CPU: glibc keeps freed blocks for reuse, so updates do not fault (process-wide)",
        speed_only=True,
    )

    @classmethod
    def preset(cls, name: str) -> CPQConfig:
        """The config of preset `name` of `CPQ_PRESETS` (`paper`: Table 4 as is)."""
        return cls(**resolve_preset(CPQ_PRESETS, name, "CPQ"))

    def with_options(self, options: Sequence[str], where: str = "cpq_options") -> CPQConfig:
        """This config with `key=value` options over it, each parsed as `cqdt critics --key
        value` parses it (a tuple's items space-separated, `none` for an unset optional), so
        a run or a sweep names a critic variant without a preset of its own. Raises
        ConfigError naming a bad option; the result is validated."""
        if not options:
            return self
        parser = _OptionParser(prog=where, add_help=False)
        add_dataclass_arguments(parser, CPQConfig)
        argv: list[str] = []
        for option in options:
            key, sep, value = str(option).partition("=")
            key = key.strip().replace("-", "_")
            if not sep or not key or not value.strip():
                raise ConfigError(f"{where}: {option!r} is not key=value")
            if key not in _FIELD_NAMES:
                raise ConfigError(
                    f"{where}: {key!r} is not a CPQ field; use one of {sorted(_FIELD_NAMES)}"
                )
            flag = key.replace("_", "-")
            if key in _BOOL_FIELDS:  # a switch: key=true / key=false
                if value.strip().lower() not in ("true", "false"):
                    raise ConfigError(f"{where}: {key} is true or false, not {value!r}")
                argv.append(("--" if value.strip().lower() == "true" else "--no-") + flag)
            else:
                argv += ["--" + flag, *value.split()]
        ns = parser.parse_args(argv)
        cfg = from_namespace(CPQConfig, ns, base=self)
        cfg.validate()
        return cfg

    def validate(self) -> None:
        """Raise ConfigError naming the first bad field."""
        positive_ints = (
            "vae_hidden",
            "num_q",
            "num_qc",
            "sample_action_num",
            "batch_size",
            "checkpoint_every",
            "log_every",
        )
        for name in positive_ints:
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"CPQConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("update_steps", "vae_steps"):
            if int(getattr(self, name)) < 0:
                raise ConfigError(f"CPQConfig.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("actor_hidden", "critic_hidden"):
            sizes = getattr(self, name)
            if not sizes or any(int(h) < 1 for h in sizes):
                raise ConfigError(f"CPQConfig.{name} must be non-empty positive sizes: {sizes}")
        if self.vae_latent is not None and self.vae_latent < 1:
            raise ConfigError(f"CPQConfig.vae_latent must be >= 1, got {self.vae_latent}")
        if not 0.0 < self.gamma < 1.0:
            raise ConfigError(f"CPQConfig.gamma must be in (0, 1), got {self.gamma}")
        if not 0.0 < self.tau <= 1.0:
            raise ConfigError(f"CPQConfig.tau must be in (0, 1], got {self.tau}")
        for name in (
            "actor_lr",
            "critic_lr",
            "vae_lr",
            "reward_scale",
            "cost_scale",
            "max_action",
            "qc_scalar",
        ):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"CPQConfig.{name} must be finite and > 0, got {v}")
        for name in ("ood_quantile", "osrl_ood_quantile"):
            q = float(getattr(self, name))
            if not 0.0 < q < 1.0:
                raise ConfigError(f"CPQConfig.{name} must be in (0, 1), got {q}")
        if self.cost_ensemble not in ("min", "max"):
            raise ConfigError(
                f"CPQConfig.cost_ensemble must be min or max, got {self.cost_ensemble!r}"
            )
        if self.cost_head not in ("linear", "softplus"):
            raise ConfigError(
                f"CPQConfig.cost_head must be linear or softplus, got {self.cost_head!r}"
            )
        if not (math.isfinite(self.actor_bc) and self.actor_bc >= 0):
            raise ConfigError(f"CPQConfig.actor_bc must be finite and >= 0, got {self.actor_bc}")
        if self.actor_unsafe not in ("zero", "cost"):
            raise ConfigError(
                f"CPQConfig.actor_unsafe must be zero or cost, got {self.actor_unsafe!r}"
            )
        if self.log_alpha_min > self.log_alpha_max:
            raise ConfigError("CPQConfig.log_alpha_min must be <= log_alpha_max")
        if self.penalty not in ("paper", "osrl"):
            raise ConfigError(f"CPQConfig.penalty must be 'paper' or 'osrl', got {self.penalty!r}")
        if self.amp not in ("off", "bf16", "auto"):
            raise ConfigError(f"CPQConfig.amp must be off, bf16 or auto, got {self.amp!r}")


def validate_kappas(kappas: Sequence[float]) -> tuple[float, ...]:
    """Cost limits as a tuple of floats; empty, negative or non-finite lists are errors."""
    values = tuple(float(k) for k in kappas)
    if not values:
        raise ConfigError("the cost-limit list (kappas) is empty; give at least one limit")
    for i, k in enumerate(values):
        if not math.isfinite(k) or k < 0:
            raise ConfigError(f"kappas[{i}] = {k} is invalid; cost limits must be finite and >= 0")
    return values


def discounted_threshold(kappa: float, gamma: float, episode_len: int) -> float:
    """OSRL's per-step-average budget in discounted units: κ(1−γ^T)/((1−γ)T)."""
    return kappa * (1.0 - gamma**episode_len) / ((1.0 - gamma) * episode_len)


def config_from_dict(data: Mapping[str, Any]) -> CPQConfig:
    """Rebuild a CPQConfig from its JSON form (lists back to tuples); unknown keys are errors."""
    fields = {f.name: f for f in dataclasses.fields(CPQConfig)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"unknown CPQConfig keys {unknown}")
    values: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
    return CPQConfig(**values)


#: CPQ's presets, as data: field values over those of the preset named by `base`
#: (`cqdt.config.resolve_preset`); `paper` is the dataclass defaults.
CPQ_PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    # A run that fits a laptop CPU in minutes.
    "cpu-small": {
        "actor_hidden": (128, 128),
        "critic_hidden": (128, 128),
        "vae_hidden": 200,
        "batch_size": 256,
        "update_steps": 20_000,
        "vae_steps": 5_000,
        "sample_action_num": 4,
        "tau": 0.01,
        "amp": "auto",
        "checkpoint_every": 2000,
        "log_every": 500,
    },
    # The toy: 5-step horizon, 15-dim one-hot states; a few thousand updates suffice. The
    # episode truly ends at H, so no bootstrapping through the timeout; OSRL's constant
    # penalty gave far better toy critics than the paper's (checked by hand). CPQ's own
    # actor loss collapsed the κ = 10 critic on 4 of 6 seeds (Q_c over κ everywhere, so the
    # gate is shut and the actor gets no gradient); descending Q_c where the gate is shut
    # gave 6 of 6 good critics (docs/toy.md).
    "toy": {
        "base": "cpu-small",
        "actor_hidden": (64, 64),
        "critic_hidden": (64, 64),
        "vae_hidden": 64,
        "batch_size": 256,
        "update_steps": 3000,
        "vae_steps": 500,
        "amp": "off",
        "penalty": "osrl",
        "actor_unsafe": "cost",
        "bootstrap_timeouts": False,
        "checkpoint_every": 500,
        "log_every": 500,
    },
    # CarCircle on 2 cores within the quickstart's budget.
    "quickstart": {
        "base": "cpu-small",
        "batch_size": 256,
        "update_steps": 1500,
        "vae_steps": 500,
        "checkpoint_every": 500,
        "log_every": 500,
    },
    # Targets that move 5x faster, so DroneRun's costs (first at step 110, median) reach
    # s_0 within the budget: 1500 updates at tau = 0.01 propagate a cost about 15 target
    # time constants back, 4000 at tau = 0.05 about 200. The softplus cost head (a
    # deviation) keeps Q_c >= 0. Measured on DroneRun: docs/RESULTS.md, "Critics whose
    # costs reach s_0".
    "fast-targets": {
        "base": "quickstart",
        "update_steps": 4000,
        "tau": 0.05,
        "cost_head": "softplus",
        "checkpoint_every": 1000,
        "log_every": 500,
    },
    # The `cpu` TrainConfig preset's relabeling critics (and its CPQ baseline): cpu-small's
    # 20k updates with four named deviations, each measured on full-size CarCircle
    # (docs/RESULTS.md, "Critics that relabel on CarCircle"): OSRL's plain-TD cost critic,
    # cost descent where the actor's gate is shut (CRPO), the pessimistic ensemble maximum
    # for Q_c and a softplus head (Q_c >= 0). Its policies beat the data's safe returns at
    # cost 0, Q_c(s_0, a_0) rises with kappa on every trajectory, and Algorithm 2 relabels
    # 29% of the trajectories, where the faithful CPQ at this budget relabels none.
    "cpu": {
        "base": "cpu-small",
        "penalty": "osrl",
        "actor_unsafe": "cost",
        "cost_ensemble": "max",
        "cost_head": "softplus",
    },
    # A few hundred updates: exercises the pipeline, learns little (tests, fault injection).
    "smoke": {
        "base": "cpu-small",
        "actor_hidden": (32, 32),
        "critic_hidden": (32, 32),
        "vae_hidden": 32,
        "batch_size": 128,
        "update_steps": 200,
        "vae_steps": 50,
        "checkpoint_every": 100,
        "log_every": 100,
    },
}


_FIELD_NAMES = frozenset(f.name for f in dataclasses.fields(CPQConfig))
_BOOL_FIELDS = frozenset(
    f.name for f in dataclasses.fields(CPQConfig) if isinstance(f.default, bool)
)
