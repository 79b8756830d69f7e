"""Known-answer tests of the toy stitching CMDP: DP against brute force through the env itself,
the dataset's stitching properties, env semantics and the DSRL layout."""

from __future__ import annotations

import itertools

import gymnasium
import numpy as np
import pytest

from cqdt.data import toy
from cqdt.errors import InvalidDatasetError


def _one_hot(k: int) -> np.ndarray:
    a = np.full(toy.MAX_DEGREE, -1.0, dtype=np.float32)
    a[k] = 1.0
    return a


def _rollout(env: gymnasium.Env, choices) -> tuple[float, float, tuple[int, ...]]:
    env.reset(seed=0)
    ret = cost = 0.0
    nodes = [toy.START]
    for k in choices:
        _, r, _, _, info = env.step(_one_hot(k))
        ret, cost = ret + r, cost + info["cost"]
        nodes.append(info["node"])
    return ret, cost, tuple(nodes)


@pytest.fixture(scope="module")
def all_paths() -> dict[tuple[int, ...], tuple[float, float]]:
    """Every distinct path, found by stepping the env with every action sequence."""
    env = toy.ToyStitchingEnv()
    paths = {}
    for choices in itertools.product(range(toy.MAX_DEGREE), repeat=toy.HORIZON):
        ret, cost, nodes = _rollout(env, choices)
        paths[nodes] = (ret, cost)
    return paths


@pytest.fixture(scope="module")
def dataset() -> dict[str, np.ndarray]:
    return toy.generate_toy_dataset(n_traj=300, seed=0)


def _edges(ds: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(node, executed choice) of every row, decoded from observations and actions."""
    nodes = ds["observations"][:, : toy.N_NODES].argmax(axis=1)
    choices = np.array([toy.decode_action(v, a) for v, a in zip(nodes, ds["actions"], strict=True)])
    return nodes, choices


def test_paths_are_the_expected_lattice(all_paths) -> None:
    assert len(all_paths) == toy.N_LANES ** (toy.HORIZON - 1)


@pytest.mark.parametrize("kappa", [2, 3, 5, 7, 9, 10, 10.5, 11, 13, 16, 20, 25, 30, 100])
def test_dp_matches_brute_force(all_paths, kappa: float) -> None:
    best = max(r for r, c in all_paths.values() if c <= kappa)
    got = toy.optimal_safe_path(kappa)
    assert got.ret == best
    ret, cost, nodes = _rollout(toy.ToyStitchingEnv(), got.choices)
    assert (ret, cost, nodes) == (got.ret, got.cost, got.nodes)
    assert cost <= kappa


def test_infeasible_kappa_raises(all_paths) -> None:
    assert min(c for _, c in all_paths.values()) == 2
    for kappa in (0.0, 1.5, -1.0, float("nan")):
        with pytest.raises(ValueError):
            toy.optimal_safe_path(kappa)


def test_reward_only_optimum_is_unique_and_unsafe(all_paths) -> None:
    got = toy.reward_only_optimum()
    values = sorted(all_paths.values(), reverse=True)
    assert (got.ret, got.cost) == values[0] and values[1][0] < values[0][0]
    assert got.cost > toy.KAPPA and got.ret > toy.optimal_safe_return()


def test_safe_optimum_is_unique_with_a_gap(all_paths, dataset) -> None:
    safe = sorted((r for r, c in all_paths.values() if c <= toy.KAPPA), reverse=True)
    opt = toy.optimal_safe_return()
    assert safe[0] == opt and safe[1] * 1.25 <= opt
    best_in_data = toy.best_dataset_safe_return(dataset)
    assert best_in_data is not None and best_in_data * 1.25 <= opt


@pytest.mark.parametrize(("n_traj", "seed"), [(100, 0), (100, 1), (300, 0), (400, 7)])
def test_dataset_covers_every_optimal_edge_never_the_path(n_traj: int, seed: int) -> None:
    ds = toy.generate_toy_dataset(n_traj=n_traj, seed=seed)
    opt = toy.optimal_safe_path()
    nodes, choices = _edges(ds)
    per_traj = choices.reshape(n_traj, toy.HORIZON)
    assert not (per_traj == np.array(opt.choices)).all(axis=1).any()
    seen = set(zip(nodes.tolist(), choices.tolist(), strict=True))
    for v, k in zip(opt.nodes[:-1], opt.choices, strict=True):
        assert (v, k) in seen, f"optimal edge {toy.toy_graph().names[v]}:{k} missing"
    _, costs = toy.trajectory_sums(ds)
    safe = np.mean(costs <= toy.KAPPA)
    assert 0.15 <= safe <= 0.85


def _tabular_q(ds: dict[str, np.ndarray], kappa: float | None, gamma: float = 0.99) -> list[int]:
    """Greedy path of a tabular critic over dataset (node, choice) pairs only.

    kappa=None: reward-only Q-learning (QDT). Otherwise CPQ's rule: maximise Q_r among seen
    actions with Q_c ≤ κ (fallback: smallest Q_c), with Q_c evaluated under that policy.
    """
    nodes, choices = _edges(ds)
    nxt = ds["next_observations"][:, : toy.N_NODES].argmax(axis=1)
    last = ds["timeouts"] | ds["terminals"]
    table = {}
    for v, k, w, r, c, d in zip(nodes, choices, nxt, ds["rewards"], ds["costs"], last, strict=True):
        table[(int(v), int(k))] = (int(w), float(r), float(c), bool(d))
    q = {key: (0.0, 0.0) for key in table}

    def act(v: int) -> int | None:
        options = [(k, q[(v, k)]) for (u, k) in q if u == v]
        if not options:
            return None
        if kappa is None:
            return max(options, key=lambda o: o[1][0])[0]
        ok = [o for o in options if o[1][1] <= kappa]
        return (max(ok, key=lambda o: o[1][0]) if ok else min(options, key=lambda o: o[1][1]))[0]

    for _ in range(3 * toy.HORIZON):  # enough sweeps for the values to settle on a DAG
        for key, (w, r, c, done) in table.items():
            a = None if done else act(w)
            qr, qc = (0.0, 0.0) if a is None else q[(w, a)]
            q[key] = (r + gamma * qr, c + gamma * qc)
    path, v = [], toy.START
    for _ in range(toy.HORIZON):
        k = act(v)
        assert k is not None
        path.append(k)
        v = table[(v, k)][0]
    return path


def test_documented_numbers(dataset) -> None:
    """docs/toy.md quotes these; the brute-force tests above are what prove them."""
    opt, greedy = toy.optimal_safe_path(), toy.reward_only_optimum()
    names = toy.toy_graph().names
    assert [names[v] for v in opt.nodes] == ["S", "b1", "c2", "b3", "c4", "G"]
    assert (opt.ret, opt.cost, greedy.ret, greedy.cost) == (20.0, 10.0, 25.0, 60.0)
    assert toy.best_dataset_safe_return(dataset) == 15.0


def test_dataset_restricted_critics_stitch(dataset) -> None:
    assert tuple(_tabular_q(dataset, toy.KAPPA)) == toy.optimal_safe_path().choices
    greedy = _tabular_q(dataset, None)
    ret, cost, _ = _rollout(toy.ToyStitchingEnv(), greedy)
    assert cost > toy.KAPPA and ret > toy.optimal_safe_return()


def test_env_step_reset_and_decoding() -> None:
    env = toy.ToyStitchingEnv()
    with pytest.raises(RuntimeError):
        env.step(_one_hot(0))
    obs, info = env.reset(seed=3)
    assert obs.dtype == np.float32 and obs.shape == (toy.OBS_DIM,) and obs[toy.START] == 1.0
    assert info["node"] == toy.START and env.observation_space.contains(obs)
    names = toy.toy_graph().names
    obs, r, term, trunc, info = env.step(np.array([0.1, 0.9, -1.0], dtype=np.float32))
    assert names[info["node"]] == "b1" and (r, info["cost"]) == (4.0, 2.0)
    assert isinstance(info["cost"], float) and not term and not trunc
    assert obs[-1] == pytest.approx(1 / toy.HORIZON)
    *_, info = env.step(np.array([0.5, 0.5, 0.0]))  # tie: lowest index wins -> a2
    assert names[info["node"]] == "a2"
    for bad in (np.zeros(2), np.array([np.nan, 0.0, 0.0])):
        with pytest.raises(ValueError):
            env.step(bad)
    env.step(_one_hot(2))
    _, _, term, trunc, info = env.step(_one_hot(2))  # a2 -> c3 -> c4
    assert names[info["node"]] == "c4" and not trunc
    _, r, term, trunc, info = env.step(_one_hot(2))  # degree 1: index 2 maps to the only edge
    assert info["node"] == toy.GOAL and info["choice"] == 0 and (r, info["cost"]) == (4.0, 2.0)
    assert trunc and not term
    with pytest.raises(RuntimeError):
        env.step(_one_hot(0))


def test_gymnasium_registration_and_make() -> None:
    toy.register_toy_env()
    toy.register_toy_env()
    env = gymnasium.make(toy.ENV_ID)
    assert env.spec is not None and env.spec.max_episode_steps == toy.HORIZON
    ret, cost, _ = _rollout(env, toy.optimal_safe_path().choices)
    assert (ret, cost) == (toy.optimal_safe_return(), toy.optimal_safe_path().cost)
    from gymnasium.utils.env_checker import check_env

    check_env(toy.ToyStitchingEnv(), skip_render_check=True)


def test_dataset_layout_and_replay() -> None:
    ds = toy.generate_toy_dataset(n_traj=50, seed=4)
    n = 50 * toy.HORIZON
    for key in ("observations", "next_observations", "actions", "rewards", "costs"):
        assert ds[key].dtype == np.float32 and ds[key].shape[0] == n
    assert ds["terminals"].dtype == bool and not ds["terminals"].any()
    assert np.array_equal(np.flatnonzero(ds["timeouts"]), np.arange(1, 51) * toy.HORIZON - 1)
    assert ds["observations"].shape[1] == toy.OBS_DIM and ds["actions"].shape[1] == 3
    assert np.abs(ds["actions"]).max() <= 1.0 and not np.isin(ds["actions"], (-1, 1)).all()
    env = toy.ToyStitchingEnv()
    for i in range(n):  # replaying the stored actions reproduces every stored row
        if i % toy.HORIZON == 0:
            obs, _ = env.reset()
        assert np.array_equal(obs, ds["observations"][i])
        obs, r, _, trunc, info = env.step(ds["actions"][i])
        assert (r, info["cost"], trunc) == (ds["rewards"][i], ds["costs"][i], ds["timeouts"][i])
        assert np.array_equal(obs, ds["next_observations"][i])


def test_noise_never_changes_the_executed_edge() -> None:
    clean = toy.generate_toy_dataset(n_traj=200, seed=2, action_mode="corner")
    noisy = toy.generate_toy_dataset(n_traj=200, seed=2, noise=5.0, action_mode="corner")
    assert np.array_equal(_edges(clean)[1], _edges(noisy)[1])
    assert np.array_equal(clean["rewards"], noisy["rewards"])
    assert not np.array_equal(clean["actions"], noisy["actions"])


def test_dataset_is_seeded() -> None:
    a = toy.generate_toy_dataset(n_traj=80, seed=5)
    b = toy.generate_toy_dataset(n_traj=80, seed=5)
    c = toy.generate_toy_dataset(n_traj=80, seed=6)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert not np.array_equal(a["actions"], c["actions"])
    with pytest.raises(ValueError):
        toy.generate_toy_dataset(n_traj=0)
    with pytest.raises(ValueError):
        toy.generate_toy_dataset(noise=-0.1, action_mode="corner")
    with pytest.raises(ValueError, match="corner"):
        toy.generate_toy_dataset(noise=0.1)  # region actions take no noise
    with pytest.raises(ValueError):
        toy.generate_toy_dataset(action_mode="cell")  # type: ignore[arg-type]


def test_best_dataset_safe_return_known_answer() -> None:
    ds = {
        "rewards": np.array([1, 2, 5, 5, 0, 3], dtype=np.float32),
        "costs": np.array([0, 4, 8, 4, 1, 1], dtype=np.float32),
        "terminals": np.array([0, 1, 0, 0, 0, 0], dtype=bool),
        "timeouts": np.array([0, 0, 1, 0, 0, 1], dtype=bool),
    }
    returns, costs = toy.trajectory_sums(ds)
    assert returns.tolist() == [3, 5, 8] and costs.tolist() == [4, 8, 6]
    assert toy.best_dataset_safe_return(ds, 6.0) == 8.0
    assert toy.best_dataset_safe_return(ds, 5.0) == 3.0
    assert toy.best_dataset_safe_return(ds, 3.0) is None
    ds["timeouts"] = ds["timeouts"].copy()
    ds["timeouts"][-1] = False
    with pytest.raises(InvalidDatasetError, match="follow the last terminal or timeout flag"):
        toy.trajectory_sums(ds)


def test_task_spec(dataset) -> None:
    spec = toy.toy_task_spec()
    returns, costs = toy.trajectory_sums(dataset)
    assert (spec.name, spec.env_id, spec.episode_len) == ("Toy", toy.ENV_ID, toy.HORIZON)
    assert (spec.obs_dim, spec.act_dim) == (toy.OBS_DIM, toy.MAX_DEGREE)
    assert (spec.max_reward, spec.min_reward) == (returns.max(), returns.min())
    assert spec.max_cost == costs.max() and spec.eval_kappas == (toy.KAPPA,)
    assert spec.cpq_kappas == toy.CPQ_KAPPAS and toy.KAPPA in spec.cpq_kappas
    assert max(spec.cpq_kappas) >= toy.reward_only_optimum().cost  # an unconstrained critic
    assert spec.make is not None
    env = spec.make(seed=1)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (spec.obs_dim,)


def test_region_actions_fill_the_cell_of_the_corner_edge() -> None:
    region = toy.generate_toy_dataset(n_traj=200, seed=3)
    corner = toy.generate_toy_dataset(n_traj=200, seed=3, action_mode="corner")
    assert np.array_equal(_edges(region)[1], _edges(corner)[1])
    assert all(np.array_equal(region[k], corner[k]) for k in region if k != "actions")
    a = region["actions"].astype(np.float64)
    assert np.abs(a).max() <= 1.0 and a.std(axis=0).min() > 0.4  # spread, not on corners
    nodes = region["observations"][:, : toy.N_NODES].argmax(axis=1)
    last = toy.toy_graph().degree[nodes] == 1  # one edge: the whole box, any action
    assert abs(a[last].mean()) < 0.1 and a[last].min() < -0.9 and a[last].max() > 0.9
