"""BCQ-L's and BEAR-L's critics as CQDT's value functions (the paper's BCQL-CDT and BEARL-CDT).

`LagrangianCritics` gives what `CriticBank` gives for CPQ, so the relabeling takes either:
`kappas`, `evaluate(dataset, units)` (Q_r, Q_c [m, N] in undiscounted RTG/CTG units) and
`policy(i)`. The values are the double ensembles' min, as the algorithms bootstrap their
actors with. Unit conversion follows each critic's own targets (`cqdt.critics.units`):
the reward critic stops at every trajectory end (OSRL counts timeouts as done), the cost
critic never stops (OSRL's y_c = c + γ·Q_c' has no done mask), so its value covers the
infinite discounted horizon 1/(1 − γ) everywhere.

`CQLValues` is QDT's V(s) from a CQL run (`cqdt.algos.cql`). `load_value_functions(dir)`
opens any of them: a `train_cpq` folder (run.json) or a `cqdt train --algo
bcq-lag|bear-lag|cql` folder (config.json).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np
import torch

from cqdt.algos.base import Baseline, double_q_min, repeat_kappas
from cqdt.critics.transitions import check_arrays, check_dims
from cqdt.critics.units import Units, check_units, horizon_factor, timed_factor, to_rtg_units
from cqdt.data.trajectories import Trajectories
from cqdt.errors import ConfigError
from cqdt.presets import TrainConfig

CRITIC_ALGOS = ("bcq-lag", "bear-lag")


class ValueFunctions(Protocol):
    """What CQDT's relabeling reads from a critic run, whichever algorithm trained it."""

    kappas: tuple[float, ...]

    def evaluate(
        self, dataset: Mapping[str, Any], units: Units = "horizon"
    ) -> tuple[np.ndarray, np.ndarray]: ...

    def policy(self, kappa_index: int) -> Callable[[np.ndarray], np.ndarray]: ...


def _arrays_and_steps_left(
    dataset: Mapping[str, Any], algo: Baseline, units: Units, tail: Literal["error", "open"]
) -> tuple[dict[str, np.ndarray], np.ndarray | None, Trajectories | None]:
    """The validated arrays the critics read (with the costs for `timed`), and (for
    `horizon`, `timed`) the steps left per row and the trajectory index."""
    check_units(units)
    keys = ("observations", "actions", "terminals", "timeouts")
    arrays = check_arrays(dataset, keys + (("costs",) if units == "timed" else ()))
    check_dims(arrays, algo.obs_dim, algo.act_dim, "the critic checkpoint")
    if units == "literal":
        return arrays, None, None
    index = Trajectories.of(arrays, tail=tail)
    _, remaining, _ = index.positions()
    return arrays, remaining, index


def _factor(remaining: np.ndarray | None, gamma: float, *, runs_past_end: bool) -> Any:
    """n / W per row (None for literal units): W finite for a critic that stops at every
    trajectory end, 1/(1 − γ) for one that never stops."""
    if remaining is None:
        return None
    no_terminal = np.zeros(remaining.shape, bool)
    return horizon_factor(remaining, no_terminal, gamma, bootstrap_timeouts=runs_past_end)


class LagrangianCritics:
    """The m (Q_r, Q_c) pairs of a BCQ-L or BEAR-L run (one per κ)."""

    def __init__(self, algo: Baseline, cfg: TrainConfig) -> None:
        if cfg.algo not in CRITIC_ALGOS:
            raise ConfigError(f"{cfg.algo} has no critics to relabel with; use {CRITIC_ALGOS}")
        self.algo, self.cfg = algo.eval().requires_grad_(False), cfg
        self.kappas: tuple[float, ...] = algo.kappas
        self.device = next(algo.parameters()).device

    @classmethod
    def load(cls, run_dir: str | Path, device: str = "cpu") -> LagrangianCritics:
        from cqdt.algos.trainer import load_baseline

        return cls(*load_baseline(run_dir, device))

    @torch.no_grad()
    def raw_q(
        self, obs: np.ndarray, act: np.ndarray, batch_size: int = 16384
    ) -> tuple[np.ndarray, np.ndarray]:
        """Critic-unit (scaled, discounted) min Q_r, Q_c: float32 [m, N] each."""
        m, n = len(self.kappas), obs.shape[0]
        q_r = np.empty((m, n), dtype=np.float32)
        q_c = np.empty((m, n), dtype=np.float32)
        critic_r, critic_c = self.algo.critic_r, self.algo.critic_c
        for lo in range(0, n, batch_size):
            o = torch.from_numpy(obs[lo : lo + batch_size]).to(self.device)
            a = repeat_kappas(torch.from_numpy(act[lo : lo + batch_size]).to(self.device), m)
            q_r[:, lo : lo + batch_size] = double_q_min(critic_r(o, a)).cpu().numpy()
            q_c[:, lo : lo + batch_size] = double_q_min(critic_c(o, a)).cpu().numpy()
        return q_r, q_c

    def evaluate(
        self,
        dataset: Mapping[str, Any],
        units: Units = "horizon",
        *,
        tail: Literal["error", "open"] = "error",
    ) -> tuple[np.ndarray, np.ndarray]:
        """Q_r(s_t, a_t), Q_c(s_t, a_t) for every step and κ in RTG/CTG units, [m, N]."""
        arrays, remaining, index = _arrays_and_steps_left(dataset, self.algo, units, tail)
        f_r = _factor(remaining, self.cfg.baselines.gamma, runs_past_end=False)
        f_c = _factor(remaining, self.cfg.baselines.gamma, runs_past_end=True)
        if units == "timed" and index is not None:  # the cost critic by its trajectory's timing
            f_c = timed_factor(arrays["costs"], index.offsets, self.cfg.baselines.gamma, f_c)
        q_r, q_c = self.raw_q(arrays["observations"], arrays["actions"])
        return (
            to_rtg_units(q_r, scale=self.cfg.baselines.mlp_reward_scale, units=units, factor=f_r),
            to_rtg_units(q_c, scale=self.cfg.baselines.mlp_cost_scale, units=units, factor=f_c),
        )

    def policy(self, kappa_index: int) -> Callable[[np.ndarray], np.ndarray]:
        """κ_i's evaluation policy, obs f32 [B, S] -> [B, A] (BCQ-L's draws its own z)."""
        m = len(self.kappas)
        if not -m <= kappa_index < m:
            raise IndexError(f"kappa_index {kappa_index} out of range for {m} cost limits")
        from cqdt.algos.trainer import policy_of

        gen = torch.Generator(device=self.device).manual_seed(0)
        return policy_of(self.algo, kappa_index % m, gen)


class CQLValues:
    """QDT's value function from a CQL run: V(s_t) for every step as one "critic" row.

    `evaluate` gives q_r[t] = V(s_t) = the mean over 10 CQL policy actions of the ensemble
    mean Q, in RTG units (the reward critic stops at every trajectory end), and q_c = 0:
    the reward-only relabel never reads it. The policy samples are seeded, so a resumed run
    relabels identically.
    """

    def __init__(self, algo: Baseline, cfg: TrainConfig, seed: int = 0) -> None:
        if cfg.algo != "cql":
            raise ConfigError(f"{cfg.algo} is not a CQL run")
        self.algo, self.cfg, self.seed = algo.eval().requires_grad_(False), cfg, seed
        self.kappas: tuple[float, ...] = (float("inf"),)  # unconstrained
        self.device = next(algo.parameters()).device

    @classmethod
    def load(cls, run_dir: str | Path, device: str = "cpu") -> CQLValues:
        from cqdt.algos.trainer import load_baseline

        return cls(*load_baseline(run_dir, device))

    @torch.no_grad()
    def raw_v(self, obs: np.ndarray, batch_size: int = 16384) -> np.ndarray:
        """Critic-unit V(s) [N]."""
        gen = torch.Generator(device=self.device).manual_seed(self.seed)
        out = np.empty(obs.shape[0], dtype=np.float32)
        for lo in range(0, obs.shape[0], batch_size):
            o = torch.from_numpy(obs[lo : lo + batch_size]).to(self.device)
            out[lo : lo + batch_size] = self.algo.state_value(o, gen).cpu().numpy()  # type: ignore[operator]
        return out

    def evaluate(
        self,
        dataset: Mapping[str, Any],
        units: Units = "horizon",
        *,
        tail: Literal["error", "open"] = "error",
    ) -> tuple[np.ndarray, np.ndarray]:
        """(V(s_t) [1, N] in RTG units, zeros [1, N])."""
        arrays, remaining, _ = _arrays_and_steps_left(dataset, self.algo, units, tail)
        factor = _factor(remaining, self.cfg.baselines.gamma, runs_past_end=False)
        v = self.raw_v(arrays["observations"])[None]
        q_r = to_rtg_units(v, scale=self.cfg.baselines.mlp_reward_scale, units=units, factor=factor)
        return q_r, np.zeros_like(q_r)

    def policy(self, kappa_index: int) -> Callable[[np.ndarray], np.ndarray]:
        """CQL's deterministic policy (one, whatever the index)."""
        from cqdt.algos.trainer import policy_of

        return policy_of(self.algo, 0, torch.Generator(device=self.device))


def load_value_functions(run_dir: str | Path, device: str = "cpu") -> ValueFunctions:
    """A CPQ bank (`train_cpq` folder), a BCQ-L / BEAR-L run's critics or a CQL run's V."""
    import json

    from cqdt.critics import CriticBank

    run = Path(run_dir)
    if (run / "run.json").exists():
        return CriticBank.load(run, device)
    if (run / "config.json").exists():
        algo = json.loads((run / "config.json").read_text()).get("algo")
        if algo == "cql":
            return CQLValues.load(run, device)
        return LagrangianCritics.load(run, device)
    raise ConfigError(f"{run} holds no critics (neither a train_cpq run.json nor a config.json)")
