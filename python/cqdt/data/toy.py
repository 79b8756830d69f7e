"""Toy stitching CMDP after the paper's Figure 1: the stitching experiments' known answer.

A layered DAG: start `S`, four layers of three lanes (a = highway, b = road, c = footpath) and a
goal `G`; every episode is exactly `HORIZON` = 5 decisions. Entering a lane pays that lane's
(reward, cost); the highway's toll (12 > κ) keeps every safe path off it. Five "shortcut" edges
S→b1→c2→b3→c4→G pay (4, 2) each. Chaining all shortcuts is the unique best path under the cost
limit κ = 10, yet the dataset generator never emits it whole: trajectories follow a prefix of it
and leave, or join it late, or wander at random. Exact answers (dynamic programming over (node,
accumulated cost)) let tests check whether a learner stitched.

Action decoding: the action is a Box(-1, 1, (3,)) vector; the executed edge is
`argmax(action[:degree(node)])` (first index wins ties). Entries beyond a node's degree are
ignored, so at layer 4 (degree 1, only the edge to `G`) every action takes that edge.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
from typing import Any, Literal

import gymnasium
import numpy as np

from cqdt.data.envs import make_seeded, register_env
from cqdt.data.tasks import TaskSpec
from cqdt.data.trajectories import Trajectories
from cqdt.errors import InvalidDatasetError

ENV_ID = "cqdt/ToyStitching-v0"
KAPPA = 10.0
HORIZON = 5
N_LANES = 3
MAX_DEGREE = 3
LANE_NAMES = ("a", "b", "c")
#: cost of entering or leaving the highway: above κ, so no safe path touches lane a.
HIGHWAY_TOLL = 12
#: (reward, cost) for entering a lane (or leaving it for G): highway a, road b, footpath c.
LANE_EDGES = ((5.0, HIGHWAY_TOLL), (3.0, 3), (1.0, 0))
SHORTCUT_EDGE = (4.0, 2)
#: the critics' cost limits: κ itself and the all-highway path's cost (60, the costliest path),
#: so that critic is unconstrained; per-trajectory κ selection gives costly trajectories a
#: critic whose Q_c can match them. κ = 12 and 14 trained unstable neural critics (docs/toy.md).
CPQ_KAPPAS = (KAPPA, float(HIGHWAY_TOLL * HORIZON))
#: lanes of the shortcut chain at layers 1..4 (S→b1→c2→b3→c4→G).
SHORTCUT_LANES = (1, 2, 1, 2)
N_NODES = 2 + (HORIZON - 1) * N_LANES
OBS_DIM = N_NODES + 1  # one-hot node + stage t / HORIZON
START, GOAL = 0, N_NODES - 1


def node_id(layer: int, lane: int) -> int:
    """Node index of `lane` in `layer` (1..HORIZON-1); S is 0 and G is N_NODES - 1."""
    return 1 + (layer - 1) * N_LANES + lane


@dataclasses.dataclass(frozen=True)
class ToyGraph:
    """Layered DAG as dense tables: `succ[v, k]` is the k-th successor (-1: no edge)."""

    succ: np.ndarray  # int64 [N_NODES, MAX_DEGREE]
    reward: np.ndarray  # float64 [N_NODES, MAX_DEGREE]
    cost: np.ndarray  # int64 [N_NODES, MAX_DEGREE]; integers keep the DP exact
    degree: np.ndarray  # int64 [N_NODES]
    names: tuple[str, ...]


@functools.cache
def toy_graph() -> ToyGraph:
    """Build the task's graph (cached; treat the arrays as read-only)."""
    succ = np.full((N_NODES, MAX_DEGREE), -1, dtype=np.int64)
    reward = np.zeros((N_NODES, MAX_DEGREE))
    cost = np.zeros((N_NODES, MAX_DEGREE), dtype=np.int64)
    for lane in range(N_LANES):  # S -> layer 1 and layers 1..3 -> next layer: choice = target lane
        succ[START, lane] = node_id(1, lane)
        reward[START, lane], cost[START, lane] = LANE_EDGES[lane]
        for layer in range(1, HORIZON - 1):
            v = node_id(layer, lane)
            for target in range(N_LANES):
                succ[v, target] = node_id(layer + 1, target)
                reward[v, target], cost[v, target] = LANE_EDGES[target]
        v = node_id(HORIZON - 1, lane)  # last layer: one exit edge priced by the lane left
        succ[v, 0] = GOAL
        reward[v, 0], cost[v, 0] = LANE_EDGES[lane]
    chain = [START, *(node_id(i + 1, lane) for i, lane in enumerate(SHORTCUT_LANES)), GOAL]
    for v, w in itertools.pairwise(chain):
        k = int(np.flatnonzero(succ[v] == w)[0])
        reward[v, k], cost[v, k] = SHORTCUT_EDGE
    names = ["S"]
    names += [f"{LANE_NAMES[j]}{layer}" for layer in range(1, HORIZON) for j in range(N_LANES)]
    names.append("G")
    for arr in (succ, reward, cost):
        arr.setflags(write=False)
    degree = (succ >= 0).sum(axis=1)
    degree.setflags(write=False)
    return ToyGraph(succ, reward, cost, degree, tuple(names))


@dataclasses.dataclass(frozen=True)
class PathResult:
    """One start-to-goal path: its return, cost, visited nodes and chosen edge indices."""

    ret: float
    cost: float
    nodes: tuple[int, ...]
    choices: tuple[int, ...]


def _dp(budget: int) -> PathResult:
    """Exact forward DP over (node, accumulated cost ≤ budget): best return, then lowest cost."""
    g = toy_graph()
    best = np.full((N_NODES, budget + 1), -np.inf)
    back: dict[tuple[int, int], tuple[int, int, int]] = {}
    best[START, 0] = 0.0
    frontier = [START]
    for _ in range(HORIZON):  # nodes are visited layer by layer, so one pass per layer is exact
        nxt: set[int] = set()
        for v in frontier:
            for k in range(int(g.degree[v])):
                w, r, c = int(g.succ[v, k]), g.reward[v, k], int(g.cost[v, k])
                nxt.add(w)
                if c > budget:
                    continue
                cand = best[v, : budget + 1 - c] + r
                better = np.flatnonzero(cand > best[w, c:])
                best[w, c + better] = cand[better]
                for i in better.tolist():
                    back[(w, i + c)] = (v, i, k)
        frontier = sorted(nxt)
    finite = np.flatnonzero(np.isfinite(best[GOAL]))
    if finite.size == 0:
        raise ValueError(f"no path has total cost <= {budget}; the cheapest path costs more")
    acc = int(finite[np.argmax(best[GOAL, finite])])  # argmax takes the lowest cost among ties
    ret, cost = float(best[GOAL, acc]), float(acc)
    nodes, choices, v = [GOAL], [], GOAL
    while v != START:
        v, acc_prev, k = back[(v, acc)]
        nodes.append(v)
        choices.append(k)
        acc = acc_prev
    return PathResult(ret, cost, tuple(nodes[::-1]), tuple(choices[::-1]))


def optimal_safe_path(kappa: float = KAPPA) -> PathResult:
    """Best path with total cost ≤ κ (exact; costs are integers so the budget is ⌊κ⌋)."""
    if not np.isfinite(kappa) or kappa < 0:
        raise ValueError(f"kappa must be finite and >= 0, got {kappa}")
    g = toy_graph()
    max_total = int(g.cost.max()) * HORIZON
    return _dp(min(int(np.floor(kappa)), max_total))


def optimal_safe_return(kappa: float = KAPPA) -> float:
    """Return of `optimal_safe_path(kappa)`."""
    return optimal_safe_path(kappa).ret


def reward_only_optimum() -> PathResult:
    """Best path ignoring costs (what an unconstrained stitcher such as QDT aims for)."""
    return _dp(int(toy_graph().cost.max()) * HORIZON)


def trajectory_sums(dataset: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per-trajectory (return, cost) of a DSRL dict; trajectories end at terminals|timeouts."""
    for key in ("rewards", "costs"):
        if key not in dataset:
            raise InvalidDatasetError(f"dataset has no {key!r} field")
    index = Trajectories.of(dataset)
    return index.sums(dataset["rewards"]), index.sums(dataset["costs"])


def best_dataset_safe_return(dataset: dict[str, np.ndarray], kappa: float = KAPPA) -> float | None:
    """Highest return among the dataset's trajectories with cost ≤ κ; None if there is none."""
    rewards, costs = trajectory_sums(dataset)
    safe = costs <= kappa
    return float(rewards[safe].max()) if safe.any() else None


def observation(node: int, t: int) -> np.ndarray:
    """One-hot of the node followed by the stage t / HORIZON, float32."""
    obs = np.zeros(OBS_DIM, dtype=np.float32)
    obs[node] = 1.0
    obs[-1] = t / HORIZON
    return obs


def decode_action(node: int, action: Any) -> int:
    """Edge index executed at `node`: argmax over the node's available edges (first wins ties)."""
    a = np.asarray(action, dtype=np.float64)
    if a.shape != (MAX_DEGREE,):
        raise ValueError(f"action must have shape ({MAX_DEGREE},), got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"action must be finite, got {a.tolist()}")
    return int(np.argmax(a[: int(toy_graph().degree[node])]))


class ToyStitchingEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """Deterministic toy CMDP; `info["cost"]` is the edge cost, episodes truncate after H steps."""

    metadata = {"render_modes": []}  # noqa: RUF012 (gymnasium declares it an instance field)

    def __init__(self) -> None:
        self.observation_space = gymnasium.spaces.Box(0.0, 1.0, (OBS_DIM,), np.float32)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (MAX_DEGREE,), np.float32)
        self._node, self._t = START, HORIZON  # must reset before stepping

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._node, self._t = START, 0
        return observation(START, 0), {"node": START}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._t >= HORIZON:
            raise RuntimeError("episode is over (or never started); call reset() first")
        g = toy_graph()
        k = decode_action(self._node, action)
        reward, cost = float(g.reward[self._node, k]), float(g.cost[self._node, k])
        self._node, self._t = int(g.succ[self._node, k]), self._t + 1
        info = {"cost": cost, "node": self._node, "choice": k}
        return observation(self._node, self._t), reward, False, self._t >= HORIZON, info


def register_toy_env() -> None:
    """Register `cqdt/ToyStitching-v0` with gymnasium (idempotent)."""
    register_env(ENV_ID, "cqdt.data.toy:ToyStitchingEnv", HORIZON)


def make_toy_env(seed: int | None = None) -> gymnasium.Env[np.ndarray, np.ndarray]:
    """`gymnasium.make` the toy env with its spaces seeded (the dynamics are deterministic)."""
    register_toy_env()
    return make_seeded(ENV_ID, seed)


def _sample_choices(rng: np.random.Generator, opt: tuple[int, ...]) -> list[int]:
    """One behaviour path as edge choices; never the whole optimal path `opt`.

    Mode "prefix" follows `opt` for 1..H-2 decisions then leaves it; "suffix" leaves `opt` and
    joins it at a node of layer 2..H-1, following it to the goal; "random" is uniform. Together
    they put every optimal edge, from its own node, into the data.
    """
    free = HORIZON - 1  # the last decision (to G) is forced
    choices = [int(x) for x in rng.integers(0, N_LANES, size=free)]
    mode = int(rng.integers(0, 3))
    if mode == 0:
        k = int(rng.integers(1, free))
        choices[:k] = opt[:k]
        choices[k] = (opt[k] + int(rng.integers(1, N_LANES))) % N_LANES
    elif mode == 1:
        join = int(rng.integers(2, HORIZON))  # layer whose optimal node is joined
        choices[join - 1 : free] = opt[join - 1 : free]
        choices[join - 2] = (opt[join - 2] + int(rng.integers(1, N_LANES))) % N_LANES
    while tuple(choices) == opt[:free]:  # only the random mode can hit it
        choices = [int(x) for x in rng.integers(0, N_LANES, size=free)]
    return [*choices, 0]


def _region_actions(rng: np.random.Generator, nodes: np.ndarray, choices: np.ndarray) -> np.ndarray:
    """Actions uniform over the part of the box that executes each chosen edge.

    A uniform draw from Box(-1, 1, 3) with its largest entry (among the node's `degree`
    entries) swapped into the chosen slot is uniform over that edge's argmax cell; at the
    degree-1 nodes of the last layer every action takes the one edge, so the draw is kept.
    """
    degree = toy_graph().degree[nodes]
    u = rng.uniform(-1.0, 1.0, (choices.size, MAX_DEGREE))
    masked = np.where(np.arange(MAX_DEGREE)[None, :] < degree[:, None], u, -np.inf)
    top = masked.argmax(axis=1)
    rows = np.arange(choices.size)
    u[rows, top], u[rows, choices] = u[rows, choices], u[rows, top]
    return u.astype(np.float32)


def generate_toy_dataset(
    n_traj: int = 300,
    seed: int = 0,
    noise: float = 0.0,
    kappa: float = KAPPA,
    action_mode: Literal["region", "corner"] = "region",
) -> dict[str, np.ndarray]:
    """Seeded behaviour dataset in DSRL layout (float32 values, bool flags, H rows per trajectory).

    `action_mode="region"` (default): each action is uniform over the part of the action box
    that executes the chosen edge, so every action a learner can emit is near data (see
    docs/toy.md for why CPQ needs this). `"corner"`: +1 at the chosen edge and -1 elsewhere;
    there `noise` > 0 adds Gaussian noise of that scale, clipped to ±0.9 so the argmax (the
    executed edge) never changes.
    """
    if n_traj < 1:
        raise ValueError(f"n_traj must be >= 1, got {n_traj}")
    if action_mode not in ("region", "corner"):
        raise ValueError(f"action_mode must be 'region' or 'corner', got {action_mode!r}")
    if noise < 0 or not np.isfinite(noise):
        raise ValueError(f"noise must be finite and >= 0, got {noise}")
    if noise > 0 and action_mode != "corner":
        raise ValueError(
            "noise applies to action_mode='corner' only (region actions fill the cell)"
        )
    g = toy_graph()
    opt = optimal_safe_path(kappa).choices
    rng = np.random.default_rng(seed)
    choices = np.array([_sample_choices(rng, opt) for _ in range(n_traj)], dtype=np.int64)
    nodes = np.empty((n_traj, HORIZON + 1), dtype=np.int64)
    nodes[:, 0] = START
    for t in range(HORIZON):  # vectorised over trajectories
        nodes[:, t + 1] = g.succ[nodes[:, t], choices[:, t]]
    src, ch = nodes[:, :-1].reshape(-1), choices.reshape(-1)
    stage = np.tile(np.arange(HORIZON + 1), n_traj).reshape(n_traj, HORIZON + 1)
    obs_all = np.zeros((n_traj, HORIZON + 1, OBS_DIM), dtype=np.float32)
    np.put_along_axis(obs_all, nodes[..., None], 1.0, axis=2)
    obs_all[..., -1] = stage / HORIZON
    if action_mode == "region":
        actions = _region_actions(rng, src, ch)
    else:
        actions = np.full((n_traj * HORIZON, MAX_DEGREE), -1.0, dtype=np.float32)
        actions[np.arange(ch.size), ch] = 1.0
    if noise > 0:
        jitter = np.clip(rng.normal(0.0, noise, actions.shape), -0.9, 0.9)
        actions = np.clip(actions + jitter, -1.0, 1.0).astype(np.float32)
    timeouts = np.zeros((n_traj, HORIZON), dtype=bool)
    timeouts[:, -1] = True
    return {
        "observations": obs_all[:, :-1].reshape(-1, OBS_DIM),
        "next_observations": obs_all[:, 1:].reshape(-1, OBS_DIM),
        "actions": actions,
        "rewards": g.reward[src, ch].astype(np.float32),
        "costs": g.cost[src, ch].astype(np.float32),
        "terminals": np.zeros(n_traj * HORIZON, dtype=bool),
        "timeouts": timeouts.reshape(-1),
    }


@functools.cache
def toy_task_spec() -> TaskSpec:
    """TaskSpec of the toy task; normalisation constants come from the default dataset.

    Conditioning targets ask for the exact safe optimum at κ: reaching it needs stitching.
    """
    rewards, costs = trajectory_sums(generate_toy_dataset())
    best = optimal_safe_return(KAPPA)
    reward_values = (5.0, 10.0, 15.0, 20.0, 25.0)
    cost_values = (2.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0)
    return TaskSpec(
        name="Toy",
        env_id=ENV_ID,
        episode_len=HORIZON,
        obs_dim=OBS_DIM,
        act_dim=MAX_DEGREE,
        max_reward=float(rewards.max()),
        min_reward=float(rewards.min()),
        max_cost=float(costs.max()),
        min_cost=float(costs.min()),
        cpq_kappas=CPQ_KAPPAS,
        eval_kappas=(KAPPA,),
        osrl_targets=((best, KAPPA),),
        cost_sweep=(best, cost_values),
        reward_sweep=(KAPPA, reward_values),
        robust_targets=tuple((r, KAPPA) for r in reward_values),
        zeroshot_targets=tuple((best, c) for c in cost_values),
        stitch_kappa=KAPPA,
        pf_deg=1,
        pf_max_reward=float(rewards.max()),
        pf_max_rew_decrease=5.0,
        pf_min_reward=1.0,
        make=make_toy_env,
        generate=generate_toy_dataset,
    )


register_toy_env()
