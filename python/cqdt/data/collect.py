"""`cqdt collect`: generate a DSRL-format dataset on pybullet, resumably.

Car tasks use the scripted controllers (random parameters and action noise per episode);
Ant and Drone tasks train the project's PPO-Lagrangian while its cost limit moves as in the
paper's Table 2 and record every training episode. Finished episodes go to chunk files in a
work folder beside the output, with a JSON state file as the commit point (and, for PPO, the
policy and multiplier saved with each chunk), so an interrupted run continues where it
stopped. At the end the episodes are cut at DSRL's max cost, thinned to an even spread over
the reward-cost plane and written atomically.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import shutil
import time
from pathlib import Path
from typing import Any, Literal

import numpy as np

from cqdt.config import field, to_dict
from cqdt.data.dsrl import DSRL_KEYS, load_dsrl, save_dsrl
from cqdt.data.filters import shape_like_dsrl
from cqdt.data.tasks import TaskSpec, get_task, make_env
from cqdt.data.trajectories import Dataset, concatenate
from cqdt.errors import ConfigError, CQDTError
from cqdt.io import atomic_path, atomic_write_text, file_lock, remove_orphan_temps

log = logging.getLogger(__name__)

_STATE = "state.json"


@dataclasses.dataclass(frozen=True)
class CollectConfig:
    """What to collect; everything but `budget_steps` must match to resume a run."""

    task: str = field("CarCircle", "task name (CarCircle, CarRun, AntRun, DroneCircle, DroneRun)")
    method: Literal["auto", "scripted", "ppo_lag"] = field(
        "auto", "behaviour policy: scripted (Car only), ppo_lag, or auto (scripted for Car)"
    )
    budget_steps: int = field(200_000, "environment steps to collect (whole episodes)")
    seed: int = field(0, "seed of everything: controller parameters, resets, PPO")
    chunk_steps: int = field(4000, "steps per chunk file (= one PPO-Lag epoch)")
    max_cost: float | None = field(
        None, "drop trajectories above this cost (unset: the task's DSRL max; inf: keep all)"
    )
    max_trajectories: int | None = field(
        None, "thin to this many, evenly spread (unset: Table 2 capacity; 0: keep all)"
    )


def resolved_method(cfg: CollectConfig, spec: TaskSpec) -> str:
    """`auto` means scripted for the Car tasks and PPO-Lag otherwise."""
    if cfg.method != "auto":
        return cfg.method
    return "scripted" if spec.name in ("CarCircle", "CarRun") else "ppo_lag"


def episode_seed(seed: int, index: int) -> int:
    """The reset seed of episode `index` of a run (independent of chunking and resumes)."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1, dtype=np.uint32)[0])


class _Episode:
    """Rows of one episode in DSRL layout, plus what PPO needs (raw sample, log-prob)."""

    def __init__(self) -> None:
        self.rows: dict[str, list[Any]] = {
            k: []
            for k in (
                *DSRL_KEYS,
                "raw",
                "logp",
            )
        }

    def add(
        self,
        obs: Any,
        nxt: Any,
        action: Any,
        reward: float,
        cost: float,
        terminated: bool,
        truncated: bool,
        raw: Any = None,
        logp: float = 0.0,
    ) -> None:
        r = self.rows
        r["observations"].append(obs)
        r["next_observations"].append(nxt)
        r["actions"].append(action)
        r["rewards"].append(reward)
        r["costs"].append(cost)
        r["terminals"].append(terminated)
        r["timeouts"].append(truncated)
        r["raw"].append(action if raw is None else raw)
        r["logp"].append(logp)

    def arrays(self) -> dict[str, np.ndarray]:
        r = self.rows
        out = {
            k: np.asarray(r[k], dtype=np.float32)
            for k in ("observations", "next_observations", "actions", "rewards", "costs")
        }
        out["terminals"] = np.asarray(r["terminals"], dtype=bool)
        out["timeouts"] = np.asarray(r["timeouts"], dtype=bool)
        if not (out["terminals"][-1] or out["timeouts"][-1]):
            out["timeouts"][-1] = True  # a cut-off episode is closed, as DSRL's writer must
        out["raw"] = np.asarray(r["raw"], dtype=np.float64)
        out["logp"] = np.asarray(r["logp"], dtype=np.float64)
        return out

    def __len__(self) -> int:
        return len(self.rows["rewards"])


def _dsrl_part(episodes: list[dict[str, np.ndarray]]) -> Dataset:
    return concatenate([{k: e[k] for k in DSRL_KEYS} for e in episodes])


class _Run:
    """The work folder: chunk files, the JSON state (commit point), PPO checkpoints."""

    def __init__(self, work: Path, cfg: CollectConfig, method: str, fresh: bool) -> None:
        self.work = work
        identity = {**to_dict(cfg), "method": method}
        identity.pop("budget_steps")
        identity.pop("max_cost")
        identity.pop("max_trajectories")
        if fresh and work.exists():
            shutil.rmtree(work)
        state_path = work / _STATE
        if state_path.is_file():
            try:
                self.state = json.loads(state_path.read_text())
                self.state["identity"], self.state["chunks"], self.state["steps"]
            except (json.JSONDecodeError, KeyError, TypeError) as err:
                raise ConfigError(
                    f"{work} is a broken work folder ({state_path.name}: {err!r}); pass --fresh "
                    "to start the collection over"
                ) from None
            if self.state["identity"] != identity:
                raise ConfigError(
                    f"{work} holds a run started with {self.state['identity']}, not {identity}; "
                    "remove it or pass --fresh"
                )
            log.info(
                "resuming %s: %d steps, %d episodes",
                work,
                self.state["steps"],
                self.state["episodes"],
            )
        else:
            work.mkdir(parents=True, exist_ok=True)
            self.state = {
                "identity": identity,
                "chunks": 0,
                "steps": 0,
                "episodes": 0,
                "policy": None,
            }
        for stale in work.glob("chunk_*.hdf5"):  # written after the last commit
            if int(stale.stem.split("_")[1]) >= self.state["chunks"]:
                stale.unlink()

    def commit(self, episodes: list[dict[str, np.ndarray]], policy: dict[str, Any] | None) -> None:
        """Write a chunk (and policy), then the state that makes them count."""
        idx = self.state["chunks"]
        save_dsrl(self.work / f"chunk_{idx:06d}.hdf5", _dsrl_part(episodes))
        old_policy = self.state["policy"]
        if policy is not None:
            import torch

            name = f"policy_{idx:06d}.pt"
            with atomic_path(self.work / name) as tmp:
                torch.save(policy, tmp)
            self.state["policy"] = name
        self.state["chunks"] = idx + 1
        self.state["steps"] += int(sum(len(e["rewards"]) for e in episodes))
        self.state["episodes"] += len(episodes)
        atomic_write_text(self.work / _STATE, json.dumps(self.state, indent=1))
        if policy is not None and old_policy and old_policy != self.state["policy"]:
            (self.work / old_policy).unlink(missing_ok=True)

    def policy_state(self) -> dict[str, Any] | None:
        if not self.state["policy"]:
            return None
        import torch

        state: dict[str, Any] = torch.load(self.work / self.state["policy"], weights_only=True)
        return state

    def dataset(self) -> Dataset:
        try:
            parts = [
                load_dsrl(self.work / f"chunk_{i:06d}.hdf5") for i in range(self.state["chunks"])
            ]
        except (CQDTError, OSError) as err:
            raise ConfigError(
                f"{self.work} is a broken work folder ({err}); pass --fresh to start over"
            ) from None
        return concatenate(parts)


def _scripted_episode(env: Any, spec: TaskSpec, seed: int, index: int) -> dict[str, np.ndarray]:
    from cqdt.data.controllers import make_controller, sample_car_params

    rng = np.random.default_rng([seed, index])
    params = sample_car_params(spec.name, rng, spec.episode_len)
    controller = make_controller(spec.name, params, rng, spec.episode_len)
    obs, _ = env.reset(seed=episode_seed(seed, index))
    ep = _Episode()
    for t in range(spec.episode_len):
        action = controller.act(obs, t)
        nxt, reward, terminated, truncated, info = env.step(action)
        ep.add(obs, nxt, action, float(reward), float(info["cost"]), terminated, truncated)
        obs = nxt
        if terminated or truncated:
            break
    return ep.arrays()


def ppo_episode(env: Any, agent: Any, max_steps: int, reset_seed: int) -> dict[str, np.ndarray]:
    """Run one episode with the PPO-Lag policy; rows in DSRL layout plus `raw`/`logp`."""
    obs, _ = env.reset(seed=reset_seed)
    ep = _Episode()
    for _ in range(max_steps):
        action, raw, logp = agent.act(obs)
        nxt, reward, terminated, truncated, info = env.step(action)
        ep.add(
            obs, nxt, action, float(reward), float(info["cost"]), terminated, truncated, raw, logp
        )
        obs = nxt
        if terminated or truncated:
            break
    return ep.arrays()


def ppo_batch(episodes: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Concatenate recorded episodes into the batch `PPOLag.update` expects."""
    cat = {k: np.concatenate([e[k] for e in episodes]) for k in episodes[0]}
    ends = np.zeros(cat["rewards"].size, dtype=bool)
    ends[np.cumsum([len(e["rewards"]) for e in episodes]) - 1] = True
    return {
        "obs": cat["observations"].astype(np.float64),
        "next_obs": cat["next_observations"].astype(np.float64),
        "raw": cat["raw"],
        "logp": cat["logp"],
        "rewards": cat["rewards"].astype(np.float64),
        "costs": cat["costs"].astype(np.float64),
        "ends": ends,
        "terminals": cat["terminals"],
        "episode_costs": np.array([e["costs"].sum() for e in episodes], dtype=np.float64),
    }


def collect(
    cfg: CollectConfig,
    out: str | Path,
    *,
    fresh: bool = False,
    keep_work: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Collect `cfg.budget_steps` steps of `cfg.task` into the DSRL file `out`.

    Resumes from `<out>.work/` when it exists (unless `fresh`). Returns a report with step
    counts, throughput and the filter's counts.
    """
    spec = get_task(cfg.task)
    if spec.schedule is None:
        raise ConfigError(f"task {spec.name} has no data-collection settings")
    method = resolved_method(cfg, spec)
    if method == "scripted" and spec.name not in ("CarCircle", "CarRun"):
        raise ConfigError(f"no scripted controller for {spec.name}; use --method ppo_lag")
    if cfg.budget_steps < 1 or cfg.chunk_steps < 1:
        raise ConfigError("budget_steps and chunk_steps must be >= 1")
    out = Path(out)
    # `<out>.lock` stays: deleting a lock file lets a waiting process lock the old inode
    # while a new one locks a fresh file.
    with file_lock(out.with_name(out.name + ".lock"), str(out)):
        remove_orphan_temps(out.parent, out.name)  # a save of `out` killed mid-write
        return _collect(cfg, spec, method, out, fresh=fresh, keep_work=keep_work, progress=progress)


def _collect(
    cfg: CollectConfig,
    spec: TaskSpec,
    method: str,
    out: Path,
    *,
    fresh: bool,
    keep_work: bool,
    progress: bool,
) -> dict[str, Any]:
    from tqdm.auto import tqdm

    schedule = spec.schedule
    if schedule is None:  # checked by collect(); says so to the type checker
        raise ConfigError(f"task {spec.name} has no data-collection settings")
    run = _Run(out.with_name(out.name + ".work"), cfg, method, fresh)
    env = make_env(spec, cfg.seed)
    agent = None
    if method == "ppo_lag":
        import torch

        from cqdt.data.ppo_lag import PPOLag, PPOLagConfig

        torch.set_num_threads(1)
        agent = PPOLag(spec.obs_dim, spec.act_dim, PPOLagConfig(), cfg.seed)
        saved = run.policy_state()
        if saved is not None:
            agent.load_state_dict(saved)
    start_steps, t0 = run.state["steps"], time.perf_counter()
    bar = tqdm(
        total=cfg.budget_steps,
        initial=min(start_steps, cfg.budget_steps),
        disable=not progress,
        unit="step",
        desc=f"collect {spec.name}",
    )
    last_limit = None
    while run.state["steps"] < cfg.budget_steps:
        episodes: list[dict[str, np.ndarray]] = []
        steps = 0
        while steps < cfg.chunk_steps and run.state["steps"] + steps < cfg.budget_steps:
            index = run.state["episodes"] + len(episodes)
            if agent is None:
                ep = _scripted_episode(env, spec, cfg.seed, index)
            else:
                ep = ppo_episode(env, agent, spec.episode_len, episode_seed(cfg.seed, index))
            episodes.append(ep)
            steps += len(ep["rewards"])
            bar.update(len(ep["rewards"]))
        policy = None
        if agent is not None:
            last_limit = schedule.cost_limit(run.state["steps"] / cfg.budget_steps)
            stats = agent.update(ppo_batch(episodes), last_limit)
            bar.set_postfix(
                limit=f"{last_limit:.0f}",
                lam=f"{stats['lagrangian']:.2f}",
                cost=f"{np.mean([e['costs'].sum() for e in episodes]):.0f}",
            )
            policy = agent.state_dict()
        run.commit(episodes, policy)
    bar.close()
    env.close()
    elapsed = time.perf_counter() - t0
    data = run.dataset()
    max_cost = spec.max_cost if cfg.max_cost is None else cfg.max_cost
    capacity = schedule.capacity if cfg.max_trajectories is None else cfg.max_trajectories
    shaped, report = shape_like_dsrl(
        data, max_cost=max_cost, capacity=capacity or None, seed=cfg.seed
    )
    attrs: dict[str, str | int | float] = {
        "cqdt_task": spec.name,
        "env_id": spec.env_id,
        "method": method,
        "seed": cfg.seed,
        "budget_steps": cfg.budget_steps,
        "collected_steps": int(run.state["steps"]),
        "collected_episodes": int(run.state["episodes"]),
        "max_cost": float(max_cost),
    }
    save_dsrl(out, shaped, attrs=attrs)
    if not keep_work:
        shutil.rmtree(run.work)
    new_steps = run.state["steps"] - start_steps
    return {
        **report,
        "task": spec.name,
        "method": method,
        "out": str(out),
        "steps": int(run.state["steps"]),
        "episodes": int(run.state["episodes"]),
        "steps_per_s": new_steps / elapsed if elapsed > 0 and new_steps else None,
        "final_cost_limit": last_limit,
    }
