"""CPQ update rules: the gated target, done masks, vectorised κ = separate runs, resume."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from test_critics_cmdp import lane_cmdp, single_thread, tiny_config  # noqa: F401

from cqdt.critics import CriticBank, discounted_threshold
from cqdt.critics.checkpoint import load_checkpoint
from cqdt.critics.cpq import Batch, CPQModel, actor_objective, critic_targets
from cqdt.critics.train import _train


def _constant(critic: torch.nn.Module, value: float) -> None:
    """Make every member of a critic output `value` everywhere."""
    last = critic.net.layers[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.fill_(value)


def test_thresholds_are_in_the_cost_critics_units() -> None:
    # Q_c learns costs × cost_scale, so κ's discounted threshold must be scaled alike.
    gamma, horizon = 0.9, 10
    cfg = tiny_config(gamma=gamma, cost_scale=2.5)
    plain = CPQModel([10.0, 20.0], 3, 1, horizon, tiny_config(gamma=gamma))
    scaled = CPQModel([10.0, 20.0], 3, 1, horizon, cfg)
    want = torch.tensor([discounted_threshold(k, gamma, horizon) for k in (10.0, 20.0)])
    torch.testing.assert_close(plain.q_thres, want)
    torch.testing.assert_close(scaled.q_thres, 2.5 * want)
    torch.testing.assert_close(scaled.qc_thres, scaled.q_thres * cfg.qc_scalar)


def test_reward_target_is_gated_by_the_cost_threshold_and_masks_only_terminals() -> None:
    gamma, horizon = 0.9, 10
    unit = discounted_threshold(1.0, gamma, horizon)
    # Target Qc = 5: κ_a puts the threshold just below it (gate closed), κ_b just above.
    kappas = [4.9 / unit, 5.1 / unit]
    cfg = tiny_config(gamma=gamma)
    model = CPQModel(kappas, 3, 1, horizon, cfg)
    _constant(model.critic_c_targ, 5.0)
    _constant(model.critic_r_targ, 7.0)
    b = 4
    batch = Batch(
        obs=torch.zeros(b, 3),
        act=torch.zeros(b, 1),
        next_obs=torch.zeros(b, 3),
        reward=torch.tensor([1.0, 2.0, 3.0, 4.0]),
        cost=torch.tensor([0.5, 0.0, 1.0, 0.0]),
        # rows 0–1: ordinary / timeout (bootstrapped), rows 2–3: true terminals.
        not_done=torch.tensor([1.0, 1.0, 0.0, 0.0]),
    )
    y_r, y_c, gate = critic_targets(model, batch, torch.Generator().manual_seed(0), gamma)
    torch.testing.assert_close(gate, torch.tensor([[0.0] * 4, [1.0] * 4]))
    torch.testing.assert_close(y_r[0], batch.reward)  # gated: no bootstrapped reward
    torch.testing.assert_close(y_r[1], batch.reward + gamma * 7.0 * batch.not_done)
    torch.testing.assert_close(y_c[0], batch.cost + gamma * 5.0 * batch.not_done)
    torch.testing.assert_close(y_c[1], y_c[0])


def test_timeouts_bootstrap_and_terminals_do_not(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from cqdt.critics.train import _tensors
    from cqdt.critics.transitions import TRANSITION_KEYS, check_arrays

    data = check_arrays(lane_cmdp(4, 5, end="timeout"), TRANSITION_KEYS)
    data["terminals"][2] = True
    not_done = _tensors(data, tiny_config(), torch.device("cpu")).not_done
    assert not_done[2] == 0 and not_done[4] == 1 and not_done.sum() == len(not_done) - 1
    masked = _tensors(data, tiny_config(bootstrap_timeouts=False), torch.device("cpu")).not_done
    assert masked[4] == 0 and masked.sum() == len(masked) - 5


def _state(run_dir) -> dict[str, torch.Tensor]:  # type: ignore[no-untyped-def]
    return load_checkpoint(run_dir)["model"]


def _member(state: dict[str, torch.Tensor], key: str, k: int, m: int) -> torch.Tensor:
    t = state[key]
    if key.startswith(("actor.", "critic_")):
        per = t.shape[0] // m
        return t[k * per : (k + 1) * per]
    if key in ("kappas", "q_thres", "qc_thres", "log_alpha"):
        return t[k : k + 1]
    return t


@pytest.mark.parametrize("penalty", ["paper", "osrl"])
def test_vectorised_kappas_equal_separate_runs(tmp_path, penalty) -> None:  # type: ignore[no-untyped-def]
    data = lane_cmdp(16, 6)
    cfg = tiny_config(penalty=penalty, vae_steps=3, update_steps=6)
    kappas = [0.0, 3.0, 8.0]
    joint = _state(
        _train(
            data, kappas, cfg, tmp_path / "joint", episode_len=6, seed=5, device="cpu", quiet=True
        )
    )
    one = _state(
        _train(
            data, kappas[:1], cfg, tmp_path / "m1", episode_len=6, seed=5, device="cpu", quiet=True
        )
    )
    for k, kappa in enumerate(kappas):
        single = (
            one
            if k == 0
            else _state(
                _train(
                    data,
                    [kappa],
                    cfg,
                    tmp_path / f"s{k}",
                    episode_len=6,
                    seed=5,
                    device="cpu",
                    quiet=True,
                )
            )
        )
        for key, value in single.items():
            torch.testing.assert_close(
                _member(joint, key, k, 3),
                value,
                rtol=1e-4,
                atol=1e-5,
                msg=f"{penalty} κ={kappa} {key}",
            )
    # Not vacuous: the limits really differ inside the joint run (thresholds, multipliers).
    assert len(set(joint["log_alpha"].tolist())) == 3
    assert len(set(joint["q_thres"].tolist())) == 3


def test_resumed_run_equals_uninterrupted_run(tmp_path) -> None:  # type: ignore[no-untyped-def]
    data = lane_cmdp(16, 6)
    cfg = tiny_config(vae_steps=4, update_steps=8, checkpoint_every=3)
    full = _state(
        _train(data, [2.0, 5.0], cfg, tmp_path / "full", episode_len=6, device="cpu", quiet=True)
    )
    part = tmp_path / "part"
    _train(data, [2.0, 5.0], cfg, part, episode_len=6, device="cpu", quiet=True, stop_at=7)
    assert load_checkpoint(part)["step"] == 7
    with pytest.raises(Exception, match="unfinished"):
        CriticBank.load(part)
    resumed = _state(_train(data, [2.0, 5.0], cfg, part, episode_len=6, device="cpu", quiet=True))
    for key in full:
        torch.testing.assert_close(resumed[key], full[key], rtol=0, atol=0, msg=key)


def test_bf16_training_tracks_fp32(tmp_path) -> None:  # type: ignore[no-untyped-def]
    data = lane_cmdp(32, 6)
    cfg = tiny_config(vae_steps=20, update_steps=60, critic_hidden=(64, 64))
    runs = {}
    for amp in ("off", "bf16"):
        run = _train(
            data,
            [4.0],
            dataclasses.replace(cfg, amp=amp),
            tmp_path / amp,
            episode_len=6,
            device="cpu",
            quiet=True,
        )
        runs[amp] = CriticBank.load(run).raw_q(data["observations"], data["actions"])
    for q32, q16 in zip(runs["off"], runs["bf16"], strict=True):
        rel = float(abs(q16 - q32).mean() / abs(q32).mean())
        assert rel < 0.1, rel


def test_resume_accepts_tuple_config_fields(tmp_path) -> None:  # type: ignore[no-untyped-def]
    # Regression: tuples in memory were compared with their JSON lists on disk and refused.
    data = lane_cmdp(8, 6)
    cfg = tiny_config(vae_steps=2, update_steps=4, checkpoint_every=2)
    cfg = dataclasses.replace(cfg, actor_hidden=(16, 16), critic_hidden=(16, 16))
    part = tmp_path / "run"
    _train(data, [2.0], cfg, part, episode_len=6, device="cpu", quiet=True, stop_at=2)
    before = load_checkpoint(part)["step"]
    _train(data, [2.0], cfg, part, episode_len=6, device="cpu", quiet=True)
    assert load_checkpoint(part)["step"] > before
    CriticBank.load(part)  # finished, not "unfinished"


def test_actor_bc_keeps_the_policy_on_the_data(tmp_path) -> None:  # type: ignore[no-untyped-def]
    # Lane CMDP, κ unconstrained: CPQ's actor leaves the data for the best lane (reward 1 + ℓ
    # grows past the data's ℓ ≤ 0.8), while a BC-dominated actor stays at the data's mean.
    data = lane_cmdp(64, 6)
    start = data["observations"][:1]
    lanes_mean = float(data["actions"][::6].mean())
    first = {}
    for bc in (0.0, 0.01):
        cfg = tiny_config(vae_steps=50, update_steps=200, actor_lr=1e-3, actor_bc=bc)
        run = _train(
            data, [100.0], cfg, tmp_path / str(bc), episode_len=6, device="cpu", quiet=True
        )
        first[bc] = float(CriticBank.load(run).policy(0)(start)[0, 0])
    assert first[0.0] > 0.8, first
    assert abs(first[0.01] - lanes_mean) < 0.15, first


def test_actor_objective_descends_cost_only_where_the_gate_is_shut() -> None:
    # Two κ rows, three samples: the threshold lets samples with Q_c <= θ through.
    qr = torch.tensor([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]], requires_grad=True)
    qc = torch.tensor([[0.5, 5.0, 9.0], [0.5, 5.0, 9.0]], requires_grad=True)
    thres = torch.tensor([4.0, 10.0])
    obj, gate = actor_objective(qr, qc, thres, "zero")
    torch.testing.assert_close(gate, torch.tensor([[1.0, 0.0, 0.0], [1.0, 1.0, 1.0]]))
    torch.testing.assert_close(obj, torch.tensor([[1.0, 0.0, 0.0], [1.0, 2.0, 3.0]]))
    obj.sum().backward()
    assert qc.grad is None or not qc.grad.any()  # CPQ: no push away from the cost
    qr.grad = qc.grad = None
    obj, _ = actor_objective(qr, qc, thres, "cost")
    torch.testing.assert_close(obj, torch.tensor([[1.0, -5.0, -9.0], [1.0, 2.0, 3.0]]))
    obj.sum().backward()
    assert qc.grad is not None and qr.grad is not None
    torch.testing.assert_close(qc.grad, -(1.0 - gate))  # ascent on -Q_c where shut
    torch.testing.assert_close(qr.grad, gate)
