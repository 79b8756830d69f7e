"""CriticBank: a trained CPQ run as Q_r/Q_c arrays for relabeling, and as CPQ policies."""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np
import torch

from cqdt.critics.checkpoint import RUN_META, load_checkpoint, read_run_meta
from cqdt.critics.config import CPQConfig, config_from_dict
from cqdt.critics.cpq import CPQModel
from cqdt.critics.nets import BatchedLinear
from cqdt.critics.transitions import check_arrays, check_dims
from cqdt.critics.units import Units, check_units, horizon_factor, timed_factor, to_rtg_units
from cqdt.data.trajectories import Trajectories
from cqdt.errors import CheckpointError, ConfigError, InvalidDatasetError
from cqdt.runtime import resolve_device

log = logging.getLogger(__name__)


class CriticBank:
    """The m (Q_r, Q_c) pairs of one vectorised CPQ run, evaluated in batches.

    Q values are ensemble-reduced as CPQ gates and bootstraps with them: min for Q_r, and
    for Q_c the run's `cost_ensemble` (min, OSRL's choice, unless set to max).
    """

    def __init__(self, model: CPQModel, meta: Mapping[str, Any], cfg: CPQConfig) -> None:
        self.model = model.eval().requires_grad_(False)
        self.meta = dict(meta)
        self.config = cfg
        self.kappas: tuple[float, ...] = tuple(float(k) for k in meta["kappas"])
        self.obs_dim, self.act_dim = int(meta["obs_dim"]), int(meta["act_dim"])
        self.episode_len = int(meta["episode_len"])
        self.device = next(model.parameters()).device

    @classmethod
    def load(
        cls, run_dir: str | Path, device: str = "cpu", *, allow_incomplete: bool = False
    ) -> CriticBank:
        """Load `train_cpq`'s output. An unfinished run is a CheckpointError unless
        `allow_incomplete` (then its latest checkpoint is used and a warning logged)."""
        run_dir = Path(run_dir)
        meta = read_run_meta(run_dir)
        try:
            cfg = config_from_dict(meta["config"])
        except (ConfigError, KeyError, TypeError) as err:
            raise CheckpointError(f"{run_dir / RUN_META}: unreadable config: {err}") from err
        state = load_checkpoint(run_dir)
        step, total = int(state["step"]), int(state["total_steps"])
        if step < total:
            if not allow_incomplete:
                raise CheckpointError(
                    f"{run_dir} is unfinished ({step}/{total} steps); resume it with the same "
                    "command, or load with allow_incomplete=True"
                )
            log.warning("%s is unfinished (%d/%d steps)", run_dir, step, total)
        model = CPQModel(meta["kappas"], meta["obs_dim"], meta["act_dim"], meta["episode_len"], cfg)
        try:
            model.load_state_dict(state["model"])
        except RuntimeError as err:
            raise CheckpointError(f"{run_dir}: checkpoint does not match run.json: {err}") from err
        return cls(model.to(resolve_device(device)), meta, cfg)

    @torch.no_grad()
    def raw_q(
        self, obs: np.ndarray, act: np.ndarray, batch_size: int = 65536
    ) -> tuple[np.ndarray, np.ndarray]:
        """Critic-unit (scaled, discounted) min-ensemble Q_r, Q_c: float32 [m, N] each."""
        n, m = obs.shape[0], len(self.kappas)
        # Memory guard: hidden activations are [m·members, rows, width] floats; keep them
        # under ~256 MiB whatever batch_size says (the result does not depend on it).
        width = max(*self.config.critic_hidden, 1)
        groups = m * max(self.config.num_q, self.config.num_qc)
        batch_size = max(1, min(batch_size, (1 << 26) // (groups * width)))
        q_r = np.empty((m, n), dtype=np.float32)
        q_c = np.empty((m, n), dtype=np.float32)
        for lo in range(0, n, batch_size):
            o = torch.from_numpy(obs[lo : lo + batch_size]).to(self.device)
            a = torch.from_numpy(act[lo : lo + batch_size]).to(self.device)
            a = a.unsqueeze(0).expand(m, *a.shape)
            q_r[:, lo : lo + batch_size] = self.model.critic_r.value(o, a).cpu().numpy()
            q_c[:, lo : lo + batch_size] = self.model.critic_c.value(o, a).cpu().numpy()
        return q_r, q_c

    def evaluate(
        self,
        dataset: Mapping[str, Any],
        units: Units = "horizon",
        batch_size: int = 65536,
        *,
        tail: Literal["error", "open"] = "error",
    ) -> tuple[np.ndarray, np.ndarray]:
        """Q_r(s_t, a_t), Q_c(s_t, a_t) for every step and κ, float32 [m, N], in undiscounted
        RTG/CTG units ready for `cqdt.relabel_dataset` (see `cqdt.critics.units`; `timed`
        also reads the dataset's `costs`)."""
        check_units(units)
        if batch_size < 1:
            raise ConfigError(f"batch_size must be >= 1, got {batch_size}")
        keys = ("observations", "actions", "terminals", "timeouts")
        arrays = check_arrays(dataset, keys + (("costs",) if units == "timed" else ()))
        check_dims(arrays, self.obs_dim, self.act_dim, "the critic checkpoint")
        factor_r = factor_c = None
        if units != "literal":
            index = Trajectories.of(arrays, tail=tail)
            _, remaining, ends_terminal = index.positions()
            factor_r = factor_c = horizon_factor(
                remaining, ends_terminal, self.config.gamma, self.config.bootstrap_timeouts
            )
            if units == "timed":
                factor_c = timed_factor(arrays["costs"], index.offsets, self.config.gamma, factor_r)
        q_r, q_c = self.raw_q(arrays["observations"], arrays["actions"], batch_size)
        return (
            to_rtg_units(q_r, scale=self.config.reward_scale, units=units, factor=factor_r),
            to_rtg_units(q_c, scale=self.config.cost_scale, units=units, factor=factor_c),
        )

    def policy(self, kappa_index: int) -> Callable[[np.ndarray], np.ndarray]:
        """CPQ's deterministic policy tanh(μ(s))·max_action for κ_i: obs f32 [B, S] → [B, A]."""
        m = len(self.kappas)
        if not -m <= kappa_index < m:
            raise IndexError(f"kappa_index {kappa_index} out of range for {m} cost limits")
        i = kappa_index % m
        linears = [cast(BatchedLinear, lay) for lay in self.model.actor.net.layers]
        layers = [(lay.weight[i : i + 1], lay.bias[i : i + 1]) for lay in linears]
        max_action, act_dim, obs_dim, device = (
            self.config.max_action,
            self.act_dim,
            self.obs_dim,
            self.device,
        )

        @torch.no_grad()
        def act(obs: np.ndarray) -> np.ndarray:
            x = np.asarray(obs, dtype=np.float32)
            if x.ndim != 2 or x.shape[1] != obs_dim:
                raise InvalidDatasetError(f"policy expects obs [B, {obs_dim}], got {x.shape}")
            h = torch.from_numpy(np.ascontiguousarray(x)).to(device).unsqueeze(0)
            for j, (w, b) in enumerate(layers):
                h = torch.baddbmm(b, h, w)
                if j < len(layers) - 1:
                    h = torch.relu(h)
            return (torch.tanh(h[0, :, :act_dim]) * max_action).cpu().numpy()

        return act
