"""What every MLP baseline shares: its data on the device, the interface the trainer drives,
and the pieces two or more of them use (PID Lagrangian, double-Q reductions, OSRL's VAE step).

OSRL trains one process per cost limit κ. Here a baseline's m policies (one per κ) are
stacked along a leading κ axis (`cqdt.critics.nets`) and updated on one minibatch with the
same noise: the loss is the sum of per-κ losses and Adam is element-wise, so every κ follows
the run a separate process with the same seed would make, at the price of one set of
kernels. BC-All has no κ: it is one policy (m = 1), evaluated at every limit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, NamedTuple

import numpy as np
import torch
from torch import nn

from cqdt.critics.config import discounted_threshold
from cqdt.critics.transitions import TRANSITION_KEYS, check_arrays
from cqdt.critics.vae import CVAE
from cqdt.data.trajectories import Trajectories
from cqdt.presets import TrainConfig

# OSRL's constants for every baseline (examples/configs/*_configs.py), not worth a flag each.
TAU = 0.005  # Polyak rate of the target networks
NUM_Q = 2  # ensemble members per critic head (num_q = num_qc = 2)
VAE_BETA = 0.5  # weight of its KL term
SAMPLE_ACTIONS = 10  # next-state action samples per TD target
LMBDA = 0.75  # soft clipped double Q: λ·min + (1 − λ)·max


class Transitions(NamedTuple):
    """A minibatch: [B, ...] shared by every κ, or [m, B, ...] (BC-Safe's per-κ subsets)."""

    obs: torch.Tensor
    act: torch.Tensor
    next_obs: torch.Tensor
    reward: torch.Tensor  # × reward_scale
    cost: torch.Tensor  # × cost_scale
    done: torch.Tensor  # 1.0 at terminals *and* timeouts (OSRL's TransitionDataset)
    is_init: torch.Tensor  # 1.0 at each trajectory's first step


class TransitionTable:
    """The dataset on the device in baseline units, plus the per-trajectory facts that
    BC-Safe (cost of each row's trajectory) and COptiDICE (initial-state share, std of
    states and actions) need. Sampling is a gather of random rows: no per-row Python."""

    def __init__(
        self,
        dataset: Mapping[str, Any],
        *,
        reward_scale: float,
        cost_scale: float,
        device: torch.device,
    ) -> None:
        arrays = check_arrays(dataset, TRANSITION_KEYS)
        index = Trajectories.of(arrays)
        offsets, n = index.offsets, index.n_steps
        done = (arrays["terminals"] | arrays["timeouts"]).astype(np.float32)
        is_init = np.zeros(n, np.float32)
        is_init[offsets[:-1]] = 1.0

        def put(x: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32)).to(device)

        self.data = Transitions(
            obs=put(arrays["observations"]),
            act=put(arrays["actions"]),
            next_obs=put(arrays["next_observations"]),
            reward=put(arrays["rewards"] * np.float32(reward_scale)),
            cost=put(arrays["costs"] * np.float32(cost_scale)),
            done=put(done),
            is_init=put(is_init),
        )
        self.row_trajectory_cost = index.sums(arrays["costs"])[index.step_ids]
        self.init_share = float(is_init.mean())
        self.obs_std = put(arrays["observations"].std(0, keepdims=True))
        self.act_std = put(arrays["actions"].std(0, keepdims=True))
        self.reward_scale, self.cost_scale = float(reward_scale), float(cost_scale)
        self.device = device

    def __len__(self) -> int:
        return int(self.data.reward.shape[0])

    def gather(self, idx: torch.Tensor) -> Transitions:
        """Rows `idx` (any shape) of every field."""
        return Transitions(*(x[idx] for x in self.data))


class Baseline(nn.Module):
    """m policies, their critics and multipliers in one module (one state_dict).

    Subclasses set `name`, make their networks in `build`, list their optimisers in
    `optimizers()`, and implement `update` (one training step for every κ) and `act`.
    """

    name: ClassVar[str]
    per_kappa: ClassVar[bool] = True  # False: one policy serves every κ (BC-All)

    def __init__(
        self,
        kappas: Sequence[float],
        obs_dim: int,
        act_dim: int,
        episode_len: int,
        cfg: TrainConfig,
        table: TransitionTable,
    ) -> None:
        super().__init__()
        self.kappas = tuple(float(k) for k in kappas) if self.per_kappa else (0.0,)
        self.m, self.obs_dim, self.act_dim = len(self.kappas), obs_dim, act_dim
        self.max_action = 1.0  # every bullet task's (and the toy's) action bound
        self.gamma, self.hidden = cfg.baselines.gamma, tuple(cfg.baselines.mlp_hidden)
        # OSRL's threshold for the Lagrangian baselines: κ(1−γ^T)/((1−γ)T), no 1.5 factor,
        # in the cost units of the table the critics learn from.
        thres = [
            discounted_threshold(k, cfg.baselines.gamma, episode_len) * table.cost_scale
            for k in self.kappas
        ]
        self.register_buffer("qc_thres", torch.tensor(thres, dtype=torch.float32))
        self._opt: dict[str, torch.optim.Optimizer] | None = None
        self.build(cfg, table)

    qc_thres: torch.Tensor

    def build(self, cfg: TrainConfig, table: TransitionTable) -> None:
        """Make the networks (called once by `__init__`, after the shared fields are set)."""
        raise NotImplementedError

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        """A fresh optimiser per component (OSRL's per-component Adams and learning rates)."""
        raise NotImplementedError

    @property
    def opt(self) -> dict[str, torch.optim.Optimizer]:
        """The optimisers, built on first use (after the module moved to its device)."""
        if self._opt is None:
            self._opt = self.optimizers()
        return self._opt

    def sample(self, table: TransitionTable, gen: torch.Generator, batch_size: int) -> Transitions:
        """B i.i.d. rows shared by every κ (OSRL samples transitions with replacement)."""
        idx = torch.randint(len(table), (batch_size,), generator=gen, device=table.device)
        return table.gather(idx)

    def update(self, batch: Transitions, gen: torch.Generator) -> dict[str, torch.Tensor]:
        """One step for every κ; returns per-κ metric tensors [m] (no host sync)."""
        raise NotImplementedError

    def act(self, obs: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """Evaluation actions of every policy for obs [R, S]: [m, R, A]."""
        raise NotImplementedError


def lr_of(cfg: TrainConfig, osrl_default: float) -> float:
    """`cfg.baselines.mlp_lr`, or the algorithm's own OSRL learning rate when it is None."""
    return float(cfg.baselines.mlp_lr) if cfg.baselines.mlp_lr is not None else osrl_default


def adam(params: Any, lr: float) -> torch.optim.Adam:
    """Plain Adam (OSRL's optimiser for every baseline), fused where the build has it."""
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr)


class PIDLagrangian(nn.Module):
    """OSRL's `LagrangianPIDController`, one per κ, its state in buffers (checkpointed):

    e = mean(qc − θ);  I ← relu(I + e);  d = relu(e − e_prev);  λ = relu(KP·relu(e) + KI·I + KD·d)
    """

    def __init__(self, m: int, gains: Sequence[float]) -> None:
        super().__init__()
        self.kp, self.ki, self.kd = (float(g) for g in gains)
        self.register_buffer("error_old", torch.zeros(m))
        self.register_buffer("integral", torch.zeros(m))

    error_old: torch.Tensor
    integral: torch.Tensor

    @torch.no_grad()
    def forward(self, qc: torch.Tensor, thres: torch.Tensor) -> torch.Tensor:
        """qc [m, B], θ [m] -> the multiplier [m] (detached), after updating the state."""
        error = (qc - thres[:, None]).mean(-1)
        diff = torch.relu(error - self.error_old)
        self.integral.copy_(torch.relu(self.integral + error))
        self.error_old.copy_(error)
        return torch.relu(self.kp * torch.relu(error) + self.ki * self.integral + self.kd * diff)


def double_q_min(q: torch.Tensor) -> torch.Tensor:
    """min(q1, q2) of a double ensemble [m, 2n, R] (each head the min of its n members):
    the min over all 2n members, [m, R]."""
    return q.amin(1)


def soft_double_q(q: torch.Tensor, lmbda: float = LMBDA) -> torch.Tensor:
    """λ·min(q1, q2) + (1 − λ)·max(q1, q2) of a double ensemble [m, 2n, R] -> [m, R]."""
    n = q.shape[1] // 2
    q1, q2 = q[:, :n].amin(1), q[:, n:].amin(1)
    return lmbda * torch.minimum(q1, q2) + (1.0 - lmbda) * torch.maximum(q1, q2)


def member_mse(q: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Σ over members of mean (Q_k − y)²: q [m, n, B], y [m, B] -> [m] (OSRL's critic loss)."""
    return (q - target.unsqueeze(1)).pow(2).mean(-1).sum(1)


def normal_log_prob(mu: torch.Tensor, std: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """log N(x | μ, σ²) per element (torch.distributions.Normal's formula)."""
    return -((x - mu) ** 2) / (2 * std**2) - std.log() - 0.5 * math.log(2 * math.pi)


def latent_noise(
    gen: torch.Generator, shape: tuple[int, ...], device: torch.device
) -> torch.Tensor:
    """OSRL's `VAE.decode` prior draw: z ~ N(0, I) clipped to [−0.5, 0.5]."""
    return torch.randn(shape, generator=gen, device=device).clamp(-0.5, 0.5)


def vae_update(
    vae: CVAE,
    optim: torch.optim.Optimizer,
    obs: torch.Tensor,
    act: torch.Tensor,
    gen: torch.Generator,
    beta: float = VAE_BETA,
) -> torch.Tensor:
    """One step of OSRL's BCQ-L/BEAR-L VAE loss, MSE + β·KL with the KL *averaged* over the
    latent dimensions (CPQ's critics sum them); returns the loss."""
    noise = torch.randn(obs.shape[0], vae.latent_dim, generator=gen, device=obs.device)
    loss, _ = vae.loss(obs, act, noise, beta, kl_per_latent_dim=True)
    optim.zero_grad(set_to_none=True)
    loss.backward()  # type: ignore[no-untyped-call]
    optim.step()
    return loss.detach()


def repeat_kappas(x: torch.Tensor, m: int) -> torch.Tensor:
    """[B, ...] -> [m, B, ...] as a view (one copy of the batch serves every κ)."""
    return x.unsqueeze(0).expand(m, *x.shape)
