"""One CDT update: OSRL's loss, AdamW + warmup + clipping, and the learned temperature.

The batch arrives as the sampler's numpy dict and goes to tensors with `torch.from_numpy`
(no per-sample Python, no DataLoader collation). The speed comes from the model side:
scaled-dot-product attention (in the model), optional bf16 autocast on CPUs with native bf16,
optional `torch.compile` of forward + loss, and a fused AdamW where the build has one.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from typing import Any

import numpy as np
import torch
from torch import Tensor

from cqdt.errors import CheckpointError, NonFiniteError
from cqdt.models.cdt import CDT, gaussian_terms
from cqdt.presets import TrainConfig
from cqdt.runtime import cpu_supports_bf16

BATCH_KEYS = ("states", "actions", "returns_to_go", "costs_to_go", "timesteps", "mask", "costs")


def batch_to_tensors(batch: dict[str, np.ndarray], device: torch.device) -> dict[str, Tensor]:
    """Zero-copy numpy -> torch for the keys the loss reads."""
    missing = [k for k in BATCH_KEYS if k not in batch]
    if missing:
        raise KeyError(f"sampler batch lacks {missing}")
    return {k: torch.from_numpy(batch[k]).to(device, non_blocking=True) for k in BATCH_KEYS}


def cdt_loss(
    model: CDT, batch: dict[str, Tensor], alpha: Tensor, cost_weight: float
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """OSRL's CDT loss; returns (loss, mean log-lik, mean entropy, cost-head accuracy).

    Log-likelihood and entropy are means over valid (b, t) and action dimensions; the cost
    loss is a 2-class NLL of `c_t > 0` averaged over all B*K slots (pads count in the
    denominator, as in OSRL).
    """
    mask = batch["mask"]
    mu, log_std, cost_logits = model(
        batch["states"],
        batch["actions"],
        batch["returns_to_go"],
        batch["costs_to_go"],
        batch["timesteps"],
    )
    mu, log_std, cost_logits = mu.float(), log_std.float(), cost_logits.float()
    ll, ent = gaussian_terms(mu, log_std, batch["actions"])
    denom = mask.sum().clamp_min(1.0) * ll.shape[-1]
    ll_mean = (ll * mask.unsqueeze(-1)).sum() / denom
    ent_mean = (ent * mask.unsqueeze(-1)).sum() / denom
    target = (batch["costs"] > 0).long()
    logp = torch.log_softmax(cost_logits, dim=-1)
    nll = -logp.gather(-1, target.unsqueeze(-1)).squeeze(-1)
    cost_loss = (nll * mask).mean()
    acc = ((logp.argmax(-1) == target).float() * mask).sum() / mask.sum().clamp_min(1.0)
    loss = -(ll_mean + alpha * ent_mean) + cost_weight * cost_loss
    return loss, ll_mean.detach(), ent_mean.detach(), acc.detach()


def _adamw(params: Any, cfg: TrainConfig, device: torch.device) -> torch.optim.AdamW:
    opt = cfg.optim
    kwargs: dict[str, Any] = {"lr": opt.lr, "weight_decay": opt.weight_decay, "betas": (0.9, 0.999)}
    try:
        return torch.optim.AdamW(params, fused=True, **kwargs)
    except (RuntimeError, TypeError, ValueError):  # build or device without a fused kernel
        return torch.optim.AdamW(params, foreach=device.type != "cpu", **kwargs)


def use_bf16(cfg: TrainConfig, device: torch.device) -> bool:
    """Whether to autocast to bf16: `on`, `off`, or `auto`.

    `auto` is CUDA, or a CPU with native bf16 and a model at least 128 wide: below that the
    casts cost more than the matmuls save (measured 2x slower at width 64).
    """
    if cfg.runtime.bf16 == "auto":
        if device.type == "cuda":
            return True
        return device.type == "cpu" and cpu_supports_bf16() and cfg.model.embedding_dim >= 128
    return cfg.runtime.bf16 == "on"


def lr_factor(cfg: TrainConfig) -> Callable[[int], float]:
    """The learning rate of update `s + 1` over `optim.lr`: a linear warmup, then
    `optim.lr_schedule` (constant, or a cosine from 1 down to 0.1 at `optim.update_steps`)."""
    opt = cfg.optim
    warmup = max(1, opt.warmup_steps)
    decay_steps = max(1, opt.update_steps - warmup)

    def factor(s: int) -> float:
        if s + 1 < warmup:
            return (s + 1) / warmup
        if opt.lr_schedule == "constant":
            return 1.0
        progress = min(1.0, (s + 1 - warmup) / decay_steps)
        return 0.1 + 0.45 * (1.0 + math.cos(math.pi * progress))

    return factor


class CDTTrainer:
    """Model, optimisers, schedule and temperature of one run; `step` does one update."""

    def __init__(self, model: CDT, cfg: TrainConfig, device: torch.device) -> None:
        self.cfg = cfg
        self.device = device
        self.model = model.to(device)
        self.optim = _adamw(self.model.parameters(), cfg, device)
        self.sched = torch.optim.lr_scheduler.LambdaLR(self.optim, lr_factor(cfg))
        # The temperature is not a model parameter: OSRL keeps it (and its Adam) apart.
        self.log_temperature = torch.tensor(
            math.log(cfg.optim.init_temperature), device=device, requires_grad=True
        )
        self.temp_optim = torch.optim.Adam(
            [self.log_temperature], lr=cfg.optim.lr, betas=(0.9, 0.999)
        )
        self.target_entropy = -float(model.action_dim)
        self.bf16 = use_bf16(cfg, device)
        self._loss: Callable[..., tuple[Tensor, Tensor, Tensor, Tensor]] = cdt_loss
        if cfg.runtime.compile:
            self._loss = torch.compile(cdt_loss, dynamic=False)
        self.step_count = 0
        # The averaged policy (`ema_decay` > 0): a copy whose parameters trail the model's.
        self.ema: CDT | None = None
        if cfg.optim.ema_decay > 0:
            self.ema = copy.deepcopy(self.model).eval()
            self.ema.requires_grad_(False)

    @property
    def policy(self) -> CDT:
        """What is evaluated and deployed: the weight average when there is one."""
        return self.model if self.ema is None else self.ema

    def _update_ema(self) -> None:
        assert self.ema is not None
        t = self.step_count  # updates done before this one
        decay = min(self.cfg.optim.ema_decay, (1.0 + t) / (10.0 + t))
        with torch.no_grad():
            avg: list[Tensor] = list(self.ema.parameters())
            live: list[Tensor] = list(self.model.parameters())
            torch._foreach_lerp_(avg, live, 1.0 - decay)
            for b_avg, b in zip(self.ema.buffers(), self.model.buffers(), strict=True):
                b_avg.copy_(b)

    def _autocast(self) -> AbstractContextManager[Any]:
        if not self.bf16:
            return nullcontext()
        return torch.autocast(self.device.type, dtype=torch.bfloat16)

    def step(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """One update; returns detached scalar tensors (call `.item()` only when logging)."""
        self.model.train()
        alpha = self.log_temperature.detach().exp()
        with self._autocast():
            loss, ll, ent, acc = self._loss(
                self.model, batch, alpha, self.cfg.optim.loss_cost_weight
            )
        self.optim.zero_grad(set_to_none=True)
        loss.backward()  # type: ignore[no-untyped-call]
        grad_norm = torch.nn.utils.clip_grad_norm_(
            self.model.parameters(), self.cfg.optim.clip_grad
        )
        # One sync per step, before anything is updated: a NaN stops the run where it starts.
        if not bool(torch.isfinite(loss.detach()) & torch.isfinite(grad_norm)):
            loss_value = float(loss.detach())
            what = "train/loss" if not math.isfinite(loss_value) else "train/grad_norm"
            value = loss_value if what == "train/loss" else float(grad_norm)
            raise NonFiniteError(f"update {self.step_count + 1}: {what} is {value}")
        self.optim.step()
        if self.ema is not None:
            self._update_ema()
        temp_loss = self.log_temperature.exp() * (ent - self.target_entropy)
        self.temp_optim.zero_grad(set_to_none=True)
        temp_loss.backward()  # type: ignore[no-untyped-call]
        self.temp_optim.step()
        self.sched.step()
        self.step_count += 1
        return {
            "train/loss": loss.detach(),
            "train/log_likelihood": ll,
            "train/entropy": ent,
            "train/cost_acc": acc,
            "train/temperature": alpha,
            "train/grad_norm": grad_norm.detach(),
        }

    def state_dict(self) -> dict[str, Any]:
        """Everything `load_state_dict` needs to continue bit-for-bit (tensors and primitives).

        A deep copy: torch's own state dicts alias the live tensors, and `Optimizer.
        load_state_dict` may keep aliasing them, which would tie two trainers together.
        """
        state = {
            "model": self.model.state_dict(),
            "optim": self.optim.state_dict(),
            "sched": self.sched.state_dict(),
            "log_temperature": self.log_temperature.detach().clone(),
            "temp_optim": self.temp_optim.state_dict(),
            "step": self.step_count,
        }
        if self.ema is not None:
            state["ema_model"] = self.ema.state_dict()
        return copy.deepcopy(state)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a `state_dict` taken from a trainer built with the same config."""
        self.model.load_state_dict(state["model"])
        self.optim.load_state_dict(state["optim"])
        self.sched.load_state_dict(state["sched"])
        with torch.no_grad():
            self.log_temperature.copy_(state["log_temperature"])
        self.temp_optim.load_state_dict(state["temp_optim"])
        self.step_count = int(state["step"])
        if self.ema is not None:
            if "ema_model" not in state:
                raise CheckpointError("the checkpoint has no weight average (ema_decay was 0)")
            self.ema.load_state_dict(state["ema_model"])
