"""The Table 1 baselines' pieces against slow references, and their runs' guarantees.

Known answers: OSRL's PID Lagrangian replayed as scalar Python, the double-Q reductions and
the MMD as explicit loops, the soft-χ² pair by hand, the transition table on a hand-built
dataset. Vectorisation: κ-member i of an m-κ run follows the 1-κ run with the same seed.
Runs: resumable bit-identically after an interruption, bad input refused by name.
(Faithfulness to OSRL's own code is `benchmarks/osrl_baselines.py`; learning is
`test_baselines_toy.py`.)
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

import cqdt.algos.trainer as trainer_mod
from cqdt.algos import MLP_BASELINES
from cqdt.algos.base import (
    PIDLagrangian,
    TransitionTable,
    double_q_min,
    soft_double_q,
)
from cqdt.algos.bear_lag import mmd_gaussian
from cqdt.algos.coptidice import soft_chi, soft_chi_prime_inv
from cqdt.checkpoint import load_checkpoint
from cqdt.data.tasks import TaskSpec
from cqdt.errors import ConfigError, InvalidDatasetError
from cqdt.presets import preset
from cqdt.train import CHECKPOINT, train

TINY = {
    "mlp_hidden": (16, 16),
    "mlp_vae_hidden": 16,
    "mlp_batch_size": 32,
    "num_threads": 1,
    "device": "cpu",
}


def _dataset() -> dict[str, np.ndarray]:
    """3 trajectories of lengths 2, 3, 1 with costs 1, 0, 2 (a timeout, a terminal, a timeout)."""
    n = 6
    rng = np.random.default_rng(0)
    return {
        "observations": rng.normal(size=(n, 4)).astype(np.float32),
        "next_observations": rng.normal(size=(n, 4)).astype(np.float32),
        "actions": rng.uniform(-1, 1, size=(n, 2)).astype(np.float32),
        "rewards": np.arange(n, dtype=np.float32),
        "costs": np.array([1, 0, 0, 0, 0, 2], np.float32),
        "terminals": np.array([0, 0, 0, 0, 1, 0], bool),
        "timeouts": np.array([0, 1, 0, 0, 0, 1], bool),
    }


def test_transition_table_by_hand() -> None:
    t = TransitionTable(_dataset(), reward_scale=0.5, cost_scale=2.0, device=torch.device("cpu"))
    assert t.data.done.tolist() == [0, 1, 0, 0, 1, 1]  # timeouts count as done (OSRL)
    assert t.data.is_init.tolist() == [1, 0, 1, 0, 0, 1]
    assert t.row_trajectory_cost.tolist() == [1, 1, 0, 0, 0, 2]
    assert t.init_share == pytest.approx(0.5)
    assert t.data.reward.tolist() == [0.0, 0.5, 1.0, 1.5, 2.0, 2.5]
    assert t.data.cost.tolist() == [2, 0, 0, 0, 0, 4]
    batch = t.gather(torch.tensor([[5, 0], [1, 1]]))
    assert batch.obs.shape == (2, 2, 4) and batch.is_init.tolist() == [[1, 1], [0, 0]]


def test_pid_matches_osrl_formula_step_by_step() -> None:
    kp, ki, kd, thres = 0.1, 0.003, 0.001, 0.5
    pid = PIDLagrangian(1, (kp, ki, kd))
    rng = np.random.default_rng(1)
    e_old, integral = 0.0, 0.0
    for _ in range(50):
        qc = rng.normal(0.5, 0.4, size=8)
        e = float(np.mean(qc - thres))  # OSRL's LagrangianPIDController, as scalars
        d = max(e - e_old, 0.0)
        integral = max(integral + e, 0.0)
        e_old = e
        want = max(kp * max(e, 0.0) + ki * integral + kd * d, 0.0)
        got = pid(torch.tensor(qc, dtype=torch.float32)[None], torch.tensor([thres]))
        assert float(got[0]) == pytest.approx(want, abs=1e-6)


def test_pid_kappas_are_independent() -> None:
    pid2, pid1 = PIDLagrangian(2, (0.1, 0.01, 0.01)), PIDLagrangian(1, (0.1, 0.01, 0.01))
    qc = torch.rand(2, 16)
    thres = torch.tensor([0.2, 0.7])
    for _ in range(5):
        both = pid2(qc, thres)
        one = pid1(qc[1:], thres[1:])
        assert torch.allclose(both[1:], one)
        qc = qc + 0.1


def test_double_q_reductions_against_loops() -> None:
    q = torch.randn(2, 4, 5)  # m = 2, heads of n = 2 members each
    lo, hi = soft_double_q(q, 0.75), double_q_min(q)
    for k, r in itertools.product(range(2), range(5)):
        q1 = min(q[k, 0, r], q[k, 1, r])
        q2 = min(q[k, 2, r], q[k, 3, r])
        assert float(lo[k, r]) == pytest.approx(
            float(0.75 * min(q1, q2) + 0.25 * max(q1, q2)), abs=1e-6
        )
        assert float(hi[k, r]) == pytest.approx(float(min(q1, q2)), abs=1e-6)


def test_mmd_against_loops() -> None:
    x, y, sigma = torch.randn(3, 4, 2), torch.randn(3, 4, 2), 0.7

    def k(a: torch.Tensor, b: torch.Tensor) -> float:
        vals = [
            math.exp(-float(((a[i] - b[j]) ** 2).sum()) / (2 * sigma))
            for i in range(len(a))
            for j in range(len(b))
        ]
        return sum(vals) / len(vals)

    got = mmd_gaussian(x, y, sigma)
    for b in range(3):
        want = math.sqrt(k(x[b], x[b]) + k(y[b], y[b]) - 2 * k(x[b], y[b]) + 1e-6)
        assert float(got[b]) == pytest.approx(want, rel=1e-5)


def test_soft_chi_by_hand() -> None:
    x = torch.tensor([0.5, 1.0, 3.0])
    want = [0.5 * (math.log(0.5) - 1) + 1, 0.0, 2.0]
    assert soft_chi(x).tolist() == pytest.approx(want, abs=1e-6)
    y = torch.tensor([-1.0, 0.0, 2.0])
    assert soft_chi_prime_inv(y).tolist() == pytest.approx([math.exp(-1), 1.0, 3.0])
    # (f')⁻¹ inverts f'(x) = log x (x < 1) and x − 1 (x ≥ 1)
    for v in (0.2, 0.9, 1.5, 4.0):
        fp = math.log(v) if v < 1 else v - 1
        assert float(soft_chi_prime_inv(torch.tensor(fp))) == pytest.approx(v, rel=1e-6)


def _build(algo: str, kappas: tuple[float, ...], seed: int) -> Any:
    torch.manual_seed(seed)
    cfg = preset("toy", **TINY)
    table = TransitionTable(
        _dataset(), reward_scale=0.1, cost_scale=1.0, device=torch.device("cpu")
    )
    return MLP_BASELINES[algo](kappas, 4, 2, 3, cfg, table), table


@pytest.mark.parametrize("algo", ["bcq-lag", "coptidice"])
def test_baseline_units_are_osrls_whatever_the_dt_tokens(algo: str) -> None:
    """The cpu preset shrinks the DT's tokens (R x 0.002, C x 0.02). The baselines must still
    train in OSRL's units (R x 0.1, C x 1) with a threshold in the same units: fed the DT's
    scales, a Lagrangian actor's penalty would weigh 50x less against Q_r."""
    task = TaskSpec("tiny", "", 3, 4, 2, 10.0, 0.0, 5.0, (10.0,))
    cpu = preset("cpu", algo=algo, **TINY)
    assert (cpu.model.reward_scale, cpu.model.cost_scale) == (0.002, 0.02)  # the trap
    built = {
        name: trainer_mod._instantiate(
            preset(name, algo=algo, **TINY), task, _dataset(), (10.0, 40.0), torch.device("cpu")
        )
        for name in ("cpu", "cpu-small")
    }
    for algo_obj, table in built.values():
        assert table.data.reward.tolist() == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
        assert table.data.cost.tolist() == [1, 0, 0, 0, 0, 2]
        # κ(1 − γ^T)/((1 − γ)T) at T = 3, γ = 0.99, in cost units x 1
        want = [k * (1 - 0.99**3) / (0.01 * 3) for k in (10.0, 40.0)]
        assert algo_obj.qc_thres.tolist() == pytest.approx(want, rel=1e-6)
    scaled = preset("cpu", algo=algo, **TINY, mlp_reward_scale=0.5, mlp_cost_scale=2.0)
    algo_obj, table = trainer_mod._instantiate(
        scaled, task, _dataset(), (10.0,), torch.device("cpu")
    )
    assert table.data.cost.tolist() == [2, 0, 0, 0, 0, 4]
    assert float(algo_obj.qc_thres[0]) == pytest.approx(2 * 10 * (1 - 0.99**3) / 0.03, rel=1e-6)


@pytest.mark.parametrize("algo", ["bcq-lag", "bear-lag", "coptidice"])
def test_each_kappa_of_a_stacked_run_follows_its_own_run(algo: str) -> None:
    both, table = _build(algo, (10.0, 40.0), seed=3)
    one, _ = _build(algo, (40.0,), seed=3)
    g2, g1 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    for _ in range(4):
        m2 = both.update(both.sample(table, g2, 8), g2)
        m1 = one.update(one.sample(table, g1, 8), g1)
        assert torch.allclose(m2["loss/actor"][1:], m1["loss/actor"], atol=1e-5)
    s1 = one.state_dict()
    for name, value in both.state_dict().items():
        if value.dim() and value.shape[0] == 2 and s1[name].shape[0] == 1:  # κ-stacked
            assert torch.allclose(value[1:], s1[name], atol=1e-5), name
        elif name.startswith("vae."):  # shared by every κ
            assert torch.allclose(value, s1[name], atol=1e-5), name


def test_bc_safe_samples_only_safe_trajectories() -> None:
    algo, table = _build("bc-safe", (0.0, 1.0), seed=0)
    batch = algo.sample(table, torch.Generator().manual_seed(0), 200)
    obs = table.data.obs
    rows = [[int((obs == o).all(1).nonzero()[0]) for o in batch.obs[k]] for k in range(2)]
    assert set(rows[0]) == {2, 3, 4}  # cost 0: the middle trajectory only
    assert set(rows[1]) == {0, 1, 2, 3, 4}  # cost <= 1


def test_bc_safe_without_a_safe_trajectory_names_kappa() -> None:
    with pytest.raises(InvalidDatasetError, match=r"kappa=-1.*cheapest costs 0"):
        _build("bc-safe", (-1.0,), seed=0)


@pytest.mark.parametrize("algo", sorted(MLP_BASELINES))
def test_interrupted_run_resumes_bit_identically(
    algo: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    opts = {**TINY, "task": "toy", "algo": algo, "update_steps": 40, "checkpoint_every": 10}
    ref = train(preset("toy", out=str(tmp_path / "ref"), **opts), quiet=True, final_eval=False)
    real = trainer_mod.save_checkpoint
    calls = {"n": 0}

    def save_then_die(*args: Any, **kwargs: Any) -> None:
        real(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] == 2:  # as if killed right after the checkpoint at step 20
            raise KeyboardInterrupt

    monkeypatch.setattr(trainer_mod, "save_checkpoint", save_then_die)
    cfg = preset("toy", out=str(tmp_path / "cut"), **opts)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, quiet=True, final_eval=False)
    assert load_checkpoint(tmp_path / "cut" / CHECKPOINT)["trainer"]["step"] == 20
    monkeypatch.setattr(trainer_mod, "save_checkpoint", real)
    train(cfg, quiet=True, final_eval=False)
    want = load_checkpoint(ref / CHECKPOINT)["trainer"]
    got = load_checkpoint(tmp_path / "cut" / CHECKPOINT)["trainer"]
    assert got["step"] == 40
    for key, tensor in want["model"].items():
        assert torch.equal(tensor, got["model"][key]), key


def test_baselines_refuse_target_sweeps(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="only --eval-targets kappas"):
        train(
            preset("toy", task="toy", algo="bcq-lag", eval_targets="zeroshot", out=str(tmp_path)),
            quiet=True,
        )


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("mlp_batch_size", 0),
        ("mlp_hidden", ()),
        ("gamma", 1.0),
        ("pid", (0.1, 0.1)),
        ("mlp_lr", -1.0),
        ("mlp_reward_scale", 0.0),
        ("mlp_cost_scale", float("nan")),
    ],
)
def test_bad_baseline_config_is_named(field: str, value: Any, tmp_path: Path) -> None:
    cfg = preset("toy", task="toy", algo="bc-all", out=str(tmp_path), **{field: value})
    with pytest.raises(ConfigError, match=field):
        train(cfg, quiet=True)
    assert not (tmp_path / "config.json").exists()


@pytest.fixture(scope="module")
def bcq_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("bcq") / "run"
    opts = {
        **TINY,
        "task": "toy",
        "algo": "bcq-lag",
        "update_steps": 30,
        "eval_kappas": (10.0, 60.0),
    }
    return train(preset("toy", out=str(out), **opts), quiet=True, final_eval=False)


def test_lagrangian_critics_units_by_hand(bcq_run: Path) -> None:
    from cqdt.algos.critics import LagrangianCritics, load_value_functions
    from cqdt.data.toy import generate_toy_dataset

    data = generate_toy_dataset()
    bank = load_value_functions(bcq_run)
    assert isinstance(bank, LagrangianCritics) and bank.kappas == (10.0, 60.0)
    q_r, q_c = bank.raw_q(data["observations"], data["actions"])
    lit_r, lit_c = bank.evaluate(data, units="literal")
    assert np.allclose(lit_r, q_r / 0.05) and np.allclose(lit_c, q_c / 0.05)  # toy scales
    hor_r, hor_c = bank.evaluate(data, units="horizon")
    gamma = 0.99
    n = np.tile(np.arange(5, 0, -1), len(q_r[0]) // 5).astype(np.float64)  # 5-step episodes
    w_r = (1 - gamma**n) / (1 - gamma)  # the reward critic stops at every end
    assert np.allclose(hor_r, q_r / 0.05 * n / w_r, rtol=1e-5)
    assert np.allclose(hor_c, q_c / 0.05 * n * (1 - gamma), rtol=1e-5)  # the cost one never does
    # timed: rewards as horizon; costs by C_t / C_t^γ of the row's own trajectory, by hand.
    tim_r, tim_c = bank.evaluate(data, units="timed")
    assert np.allclose(tim_r, hor_r)
    c = data["costs"].reshape(-1, 5).astype(np.float64)
    plain = np.cumsum(c[:, ::-1], axis=1)[:, ::-1]
    disc = np.zeros_like(c)
    for t in range(4, -1, -1):
        disc[:, t] = c[:, t] + gamma * (disc[:, t + 1] if t < 4 else 0.0)
    horizon = n.reshape(-1, 5) * (1 - gamma)
    ratio = np.where(disc > 0, plain / np.where(disc > 0, disc, 1.0), horizon)
    assert np.allclose(tim_c, q_c / 0.05 * ratio.ravel(), rtol=1e-5)
    act = bank.policy(1)(data["observations"][:4])
    assert act.shape == (4, 3) and np.abs(act).max() <= 1.0


def test_value_functions_of_an_empty_folder_are_refused(tmp_path: Path) -> None:
    from cqdt.algos.critics import load_value_functions

    with pytest.raises(ConfigError, match="holds no critics"):
        load_value_functions(tmp_path)


@pytest.mark.parametrize("critics", ["bcq-lag", "bear-lag"])
def test_cqdt_relabels_with_lagrangian_critics(critics: str, tmp_path: Path) -> None:
    """BCQL-CDT / BEARL-CDT: the critics are a baseline run under the run's critics/."""
    import json

    cfg = preset(
        "toy",
        **TINY,
        task="toy",
        algo="cqdt",
        critics=critics,
        update_steps=20,
        kappas=(10.0, 60.0),
        out=str(tmp_path / "run"),
    )
    run = train(cfg, quiet=True, final_eval=False)
    saved = json.loads((run / "critics" / "config.json").read_text())
    assert saved["algo"] == critics and saved["eval"]["eval_kappas"] == [10.0, 60.0]
    stats = json.loads((run / "relabel_stats.json").read_text())
    assert stats["mode"] == "joint" and sum(stats["kappa_histogram"]) == stats["trajectories_in"]


def test_qdt_rule_by_hand() -> None:
    """R̂_{T-1} = r_{T-1}; R̂_t = r_t + max(R̂_{t+1}, V(s_{t+1})), with q_r[t] = V(s_t)."""
    from cqdt.relabel import joint_relabel

    rewards = np.array([1, 2, 3, 1, 1], np.float32)
    v = np.array([10, 0, 5, 0, 9], np.float32)  # two trajectories: steps 0-2 and 3-4
    offsets = np.array([0, 3, 5], np.int64)
    zeros = np.zeros(5, np.float32)
    rtg, ctg = joint_relabel(rewards, zeros, v, zeros, offsets, reward_only=True)
    # first: R̂2 = 3, R̂1 = 2 + max(3, 5) = 7, R̂0 = 1 + max(7, 0) = 8; second: 1, 1 + max(1, 9)
    assert rtg.tolist() == [8, 7, 3, 10, 1]
    assert ctg.tolist() == [0, 0, 0, 0, 0]  # CTG untouched (all costs are 0 here)


def test_qdt_relabels_with_cql_state_values(tmp_path: Path) -> None:
    """Faithful QDT: a CQL run under critics/, its V(s) as the one critic row."""
    import json

    from cqdt.algos.critics import CQLValues, load_value_functions
    from cqdt.data.toy import generate_toy_dataset

    cfg = preset("toy", **TINY, task="toy", algo="qdt", update_steps=20, out=str(tmp_path / "q"))
    run = train(cfg, quiet=True, final_eval=False)
    assert json.loads((run / "critics" / "config.json").read_text())["algo"] == "cql"
    stats = json.loads((run / "relabel_stats.json").read_text())
    assert stats["mode"] == "reward_only" and stats["pf_method"] == "none"
    values = load_value_functions(run / "critics")
    assert isinstance(values, CQLValues)
    data = generate_toy_dataset()
    first, _ = values.evaluate(data, units="literal")
    again, zeros = values.evaluate(data, units="literal")
    assert first.shape == (1, 1500) and np.array_equal(first, again) and not zeros.any()
    algo = values.algo
    obs = torch.from_numpy(data["observations"])
    v = algo.state_value(obs, torch.Generator().manual_seed(0))  # type: ignore[operator]
    assert np.allclose(first[0] * 0.05, v.numpy(), atol=1e-6)  # toy reward scale


def test_a_failed_baseline_start_does_not_claim_the_folder(tmp_path: Path) -> None:
    cfg = preset("toy", **TINY, task="toy", algo="bc-safe", eval_kappas=(1.0,))  # min cost 2
    with pytest.raises(InvalidDatasetError, match="kappa=1 "):
        train(cfg.replace(out=str(tmp_path)), quiet=True)
    assert not (tmp_path / "config.json").exists()
    # the corrected retry into the same folder starts cleanly
    fixed = cfg.replace(out=str(tmp_path), eval_kappas=(10.0,), update_steps=2)
    train(fixed, quiet=True, final_eval=False)
    assert (tmp_path / "config.json").exists()
