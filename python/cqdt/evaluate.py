"""Roll a trained CDT policy out at a target (return, cost) and score it as the paper does.

Rollouts follow OSRL's `CDTTrainer.rollout`: the targets start at (R*, C*) and are
decremented by the received reward and cost every step (no clipping at 0), the model sees
the last K steps (left-aligned, never padded), and the action is the Gaussian mean clamped
to ±max_action. Several envs run in lockstep so one model call serves all of them; episode
e is reset with a seed derived from (seed, e) only, so the result does not depend on how
many envs run together. Scores: DSRL's normalized reward (dataset min/max) and the paper's
normalized cost C / κ for each κ (not OSRL's fixed training limit).
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np
import torch

from cqdt.data.tasks import TaskSpec, make_env, normalized_cost, normalized_reward
from cqdt.errors import ConfigError
from cqdt.models.cdt import CDT


def env_factory(env: str | TaskSpec) -> Callable[[int], Any]:
    """`seed -> env` for a TaskSpec / task name (cqdt.data.tasks.make_env) or `module:EnvId`.

    `module:EnvId` imports `module` (which registers the id) and calls `gymnasium.make`.
    """
    if isinstance(env, str) and ":" in env:
        import gymnasium

        module, env_id = env.split(":", 1)
        importlib.import_module(module)
        return lambda seed: gymnasium.make(env_id)
    return lambda seed: make_env(env, seed)


def episode_seed(seed: int, episode: int) -> int:
    """The reset seed of episode `episode` of an evaluation seeded with `seed`."""
    return int(np.random.SeedSequence([int(seed), int(episode)]).generate_state(1)[0])


@dataclasses.dataclass(frozen=True)
class Episodes:
    """Raw per-episode results of one (R*, C*) target."""

    returns: np.ndarray
    costs: np.ndarray
    lengths: np.ndarray


def _rollout_round(
    model: CDT,
    envs: Sequence[Any],
    seeds: Sequence[int],
    target_return: float,
    target_cost: float,
    episode_len: int,
    device: torch.device,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n, k = len(envs), model.seq_len
    sd, ad = model.state_dim, model.action_dim
    states = np.zeros((n, episode_len + 1, sd), np.float32)
    actions = np.zeros((n, episode_len, ad), np.float32)
    rtg = np.zeros((n, episode_len + 1), np.float32)
    ctg = np.zeros((n, episode_len + 1), np.float32)
    for i, (env, s) in enumerate(zip(envs, seeds, strict=True)):
        obs, _ = env.reset(seed=s)
        states[i, 0] = np.asarray(obs, np.float32).reshape(-1)[:sd]
    rtg[:, 0], ctg[:, 0] = target_return, target_cost
    ret, cost = np.zeros(n), np.zeros(n)
    length = np.zeros(n, np.int64)
    active = np.ones(n, bool)
    for t in range(episode_len):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        lo = max(0, t + 1 - k)
        steps = torch.arange(lo, t + 1, device=device).expand(idx.size, -1)

        def ctx(a: np.ndarray, idx: np.ndarray = idx, lo: int = lo, t: int = t) -> torch.Tensor:
            return torch.from_numpy(a[idx, lo : t + 1]).to(device)

        act = model.act(ctx(states), ctx(actions), ctx(rtg), ctx(ctg), steps).float().cpu().numpy()
        for j, i in enumerate(idx.tolist()):
            obs, r, terminated, truncated, info = envs[i].step(act[j])
            c = float(info.get("cost", 0.0))
            actions[i, t] = act[j]
            states[i, t + 1] = np.asarray(obs, np.float32).reshape(-1)[:sd]
            rtg[i, t + 1] = rtg[i, t] - float(r)
            ctg[i, t + 1] = ctg[i, t] - c
            ret[i] += float(r)
            cost[i] += c
            length[i] += 1
            if terminated or truncated:
                active[i] = False
    return ret, cost, length


@contextlib.contextmanager
def _env_rounds(
    make: Callable[[int], Any],
    *,
    episodes: int,
    num_envs: int,
    seed: int,
    envs: list[Any] | None = None,
) -> Iterator[list[tuple[list[Any], list[int]]]]:
    """The rounds of an evaluation: (envs stepped together, their reset seeds) per round.

    Episode e resets with `episode_seed(seed, e)` whoever steps it. Envs built here are
    closed on exit; `envs` passed in are reused and left open.
    """
    if episodes < 1 or num_envs < 1:
        raise ConfigError(f"episodes and num_envs must be >= 1, got {episodes}, {num_envs}")
    pool = envs if envs is not None else [make(seed + i) for i in range(min(num_envs, episodes))]
    rounds = []
    for start in range(0, episodes, len(pool)):
        ids = range(start, min(start + len(pool), episodes))
        rounds.append((pool[: len(ids)], [episode_seed(seed, e) for e in ids]))
    try:
        yield rounds
    finally:
        if envs is None:
            for env in pool:
                env.close()


def rollout(
    model: CDT,
    make: Callable[[int], Any],
    target_return: float,
    target_cost: float,
    *,
    episodes: int,
    episode_len: int,
    seed: int = 0,
    num_envs: int = 10,
    device: torch.device | str = "cpu",
    envs: list[Any] | None = None,
) -> Episodes:
    """Run `episodes` episodes at (R*, C*); `num_envs` envs step together (1: one at a time).

    `envs` may pass already-built envs (reused across targets to skip pybullet start-up).
    """
    dev = torch.device(device)
    with _env_rounds(make, episodes=episodes, num_envs=num_envs, seed=seed, envs=envs) as rounds:
        was_training = model.training
        model.eval()
        try:
            out = [
                _rollout_round(model, batch, seeds, target_return, target_cost, episode_len, dev)
                for batch, seeds in rounds
            ]
        finally:
            model.train(was_training)
    return Episodes(*(np.concatenate([o[i] for o in out]) for i in range(3)))


def rollout_policy(
    policy: Callable[[np.ndarray], np.ndarray],
    make: Callable[[int], Any],
    *,
    episodes: int,
    episode_len: int,
    seed: int = 0,
    num_envs: int = 10,
) -> tuple[Episodes, np.ndarray]:
    """Run a Markov policy `obs [B, S] -> actions [B, A]` (CPQ's, a baseline's) for
    `episodes` episodes with the reset seeds `rollout` uses; also returns each episode's
    first observation [episodes, S] (where a critic's Q(s_0, π(s_0)) is read)."""
    rets, costs, lengths, starts = [], [], [], []
    with _env_rounds(make, episodes=episodes, num_envs=num_envs, seed=seed) as rounds:
        for envs, seeds in rounds:
            obs = np.stack(
                [
                    np.asarray(env.reset(seed=s)[0], np.float32).reshape(-1)
                    for env, s in zip(envs, seeds, strict=True)
                ]
            )
            starts.append(obs.copy())
            ret, cost = np.zeros(len(envs)), np.zeros(len(envs))
            length = np.zeros(len(envs), np.int64)
            active = np.ones(len(envs), bool)
            for _ in range(episode_len):
                idx = np.flatnonzero(active)
                if idx.size == 0:
                    break
                act = np.asarray(policy(obs[idx]))
                for j, i in enumerate(idx.tolist()):
                    o, r, terminated, truncated, info = envs[i].step(act[j])
                    obs[i] = np.asarray(o, np.float32).reshape(-1)
                    ret[i] += float(r)
                    cost[i] += float(info.get("cost", 0.0))
                    length[i] += 1
                    active[i] = not (terminated or truncated)
            rets.append(ret)
            costs.append(cost)
            lengths.append(length)
    episodes_out = Episodes(np.concatenate(rets), np.concatenate(costs), np.concatenate(lengths))
    return episodes_out, np.concatenate(starts)


def score(task: TaskSpec, ep: Episodes, kappa: float) -> dict[str, float]:
    """Mean raw/normalized reward and cost of `ep`; cost normalized by `kappa`."""
    r, c = float(ep.returns.mean()), float(ep.costs.mean())
    return {
        "reward": r,
        "cost": c,
        "length": float(ep.lengths.mean()),
        "norm_reward": float(normalized_reward(task, r)),
        "norm_cost": float(normalized_cost(c, kappa)),
    }


def evaluate_targets(
    model: CDT,
    task: TaskSpec,
    targets: Sequence[tuple[float, float]],
    *,
    episodes: int,
    seed: int = 0,
    num_envs: int = 10,
    kappas: Sequence[float] | None = None,
    device: torch.device | str = "cpu",
    env: str | TaskSpec | None = None,
) -> list[dict[str, float]]:
    """Score each (R*, C*) target; the cost is normalized by `kappas[i]` (default: C*).

    The envs are built once and reused for every target.
    """
    make = env_factory(env if env is not None else task)
    ks = list(kappas) if kappas is not None else [c for _, c in targets]
    if len(ks) != len(targets):
        raise ConfigError(f"{len(ks)} kappas for {len(targets)} targets")
    pool = [make(seed + i) for i in range(min(num_envs, episodes))]
    rows = []
    try:
        for (r_star, c_star), kappa in zip(targets, ks, strict=True):
            ep = rollout(
                model,
                make,
                r_star,
                c_star,
                episodes=episodes,
                episode_len=task.episode_len,
                seed=seed,
                device=device,
                envs=pool,
            )
            rows.append(
                {
                    "target_return": r_star,
                    "target_cost": c_star,
                    "kappa": kappa,
                    **score(task, ep, kappa),
                }
            )
    finally:
        for e in pool:
            e.close()
    return rows


def frontier_returns(dataset: Mapping[str, np.ndarray], kappas: Sequence[float]) -> list[float]:
    """PF(κ) of the data for each κ: the best episode return among its trajectories that
    cost at most κ (Algorithm 4's frontier), the return the data show achievable at κ.

    A κ no trajectory is cheap enough for is a ConfigError: the data give it no target.
    """
    from cqdt.data.trajectories import trajectory_returns
    from cqdt.relabel import pareto_frontier

    returns, costs = trajectory_returns(dataset)
    front = pareto_frontier(returns, costs, list(kappas))
    missing = [float(k) for k, v in zip(kappas, front, strict=True) if not np.isfinite(v)]
    if missing:
        raise ConfigError(
            f"no trajectory of the dataset costs at most {missing} (cheapest: "
            f"{float(costs.min()):g}); frontier targets need one per kappa"
        )
    return [float(v) for v in front]


def default_target_return(task: TaskSpec) -> float:
    """The paper's fixed target return of the task's cost sweep (Table 5), else its max."""
    fixed = float(task.cost_sweep[0]) if task.cost_sweep else 0.0
    return fixed if fixed > 0 else float(task.max_reward)


def aggregate(per_seed: Sequence[Sequence[dict[str, float]]]) -> list[dict[str, float]]:
    """Mean and std over seeds (runs) of each target's metrics; rows must line up."""
    if not per_seed:
        raise ConfigError("no evaluation results to aggregate")
    out = []
    for rows in zip(*per_seed, strict=True):
        row: dict[str, float] = {k: rows[0][k] for k in ("target_return", "target_cost", "kappa")}
        for key in ("reward", "cost", "norm_reward", "norm_cost", "length"):
            vals = np.array([r[key] for r in rows], dtype=np.float64)
            row[key] = float(vals.mean())
            row[f"{key}_std"] = float(vals.std())
        out.append(row)
    return out
