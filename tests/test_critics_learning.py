"""Learning smoke runs on the lane CMDP: the critics must learn the known values."""

from __future__ import annotations

import numpy as np
import pytest
from test_critics_cmdp import discounted_to_go, lane_cmdp, single_thread, tiny_config  # noqa: F401

from cqdt.critics import CriticBank, train_cpq

pytestmark = pytest.mark.numeric  # kernel/learning: run again on the portable path

LENGTH, GAMMA = 10, 0.9


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1])


def _train(tmp_path, penalty: str, **extra):  # type: ignore[no-untyped-def]
    data = lane_cmdp(128, LENGTH, seed=0)
    cfg = tiny_config(
        actor_hidden=(64, 64),
        critic_hidden=(64, 64),
        vae_hidden=64,
        batch_size=256,
        vae_steps=500,
        update_steps=2500,
        sample_action_num=4,
        gamma=GAMMA,
        tau=0.05,
        reward_scale=1.0,
        penalty=penalty,
        log_every=500,
        **extra,
    )
    # κ = 10: every lane is feasible (threshold 6.5 > max Qc 5.5); κ = 3: lanes ℓ > −0.36 are not.
    train_cpq(data, [10.0, 3.0], cfg, tmp_path, episode_len=LENGTH, device="cpu", quiet=True)
    bank = CriticBank.load(tmp_path)
    q_r, q_c = bank.raw_q(data["observations"], data["actions"])
    s0 = slice(0, None, LENGTH)
    true_r = discounted_to_go(data["rewards"], LENGTH, GAMMA)[s0]
    true_c = discounted_to_go(data["costs"], LENGTH, GAMMA)[s0]
    return data["actions"][s0, 0], q_r[:, s0], q_c[:, s0], true_r, true_c


@pytest.mark.slow
def test_cpq_learns_true_values_and_gates_infeasible_lanes(tmp_path) -> None:  # type: ignore[no-untyped-def]
    lanes, q_r, q_c, true_r, true_c = _train(tmp_path, penalty="osrl")
    rel = np.abs(q_c[0] - true_c) / true_c
    assert rel.max() <= 0.15, rel.max()
    assert _spearman(q_r[0], true_r) >= 0.8
    # κ = 3 gates the bootstrapped reward of costly lanes, not of cheap ones.
    costly, cheap = lanes > 0.0, lanes < -0.6
    assert q_r[1][costly].mean() < 0.25 * q_r[0][costly].mean()
    np.testing.assert_allclose(q_r[1][cheap].mean(), q_r[0][cheap].mean(), rtol=0.25)


@pytest.mark.slow
def test_paper_penalty_makes_the_cost_critic_conservative(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """Eq. 2's −α E[Qc ν] with gradient pushes Qc up where ν flags policy actions; through
    generalisation it also lifts in-data values (CPQ's known conservatism). Measured, so the
    default's behaviour is pinned down (docs/critics.md discusses the trade-off). Off the
    data, Q_c is 123x and 1.94x the truth at lanes -0.95 / +0.95 on torch 2.16 (bit for bit
    the same on the AVX-512 and portable paths); the torch 2.15 environment of the last
    green CI gave over 2x at both."""
    _, q_r, q_c, true_r, true_c = _train(tmp_path, penalty="paper")
    bank = CriticBank.load(tmp_path)
    far = np.array([[-0.95], [0.95]], np.float32)  # lanes in the data: [-0.8, 0.8]
    _, q_far = bank.raw_q(np.zeros((2, 3), np.float32), far)
    true_far = (0.5 + 0.5 * far[:, 0]) * sum(GAMMA**k for k in range(1, LENGTH))
    assert (q_far[0] >= 1.5 * true_far).all(), (q_far[0], true_far)
    assert (q_c[0] >= 0.9 * true_c).mean() >= 0.9  # never optimistic on the data
    assert _spearman(q_r[0], true_r) >= 0.5  # rewards still ordered


@pytest.mark.slow
def test_softplus_cost_head_keeps_the_true_values(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """`cost_head="softplus"` (a deviation) bounds Q_c below by 0 off the data too, and must
    cost nothing where the linear head is right: the same 15% bound on every lane."""
    _, q_r, q_c, true_r, true_c = _train(tmp_path, penalty="osrl", cost_head="softplus")
    rel = np.abs(q_c[0] - true_c) / true_c
    assert rel.max() <= 0.15, rel.max()
    assert _spearman(q_r[0], true_r) >= 0.8
    bank = CriticBank.load(tmp_path)
    assert bank.config.cost_head == "softplus"
    rng = np.random.default_rng(3)
    obs = rng.normal(0, 3, (512, 3)).astype(np.float32)  # far off the data as well
    act = rng.uniform(-1, 1, (512, 1)).astype(np.float32)
    _, q_any = bank.raw_q(obs, act)
    assert (q_any >= 0).all()
