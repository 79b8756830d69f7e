"""A tiny deterministic CMDP with known values, used by the critic tests (and tested here).

"Lane" CMDP: every trajectory starts in the same state s_0 = 0; the first action picks a
lane ℓ = a_0 ∈ [-0.8, 0.8], after which each step pays reward 1 + ℓ and cost 0.5 + 0.5·ℓ
whatever the action. So Q(s_t, a_t) does not depend on the policy: it is the discounted
sum of the rest of the lane, known in closed form.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
import torch


@pytest.fixture(autouse=True)
def single_thread() -> Iterator[None]:
    """Critic tests run on one torch thread: the 2-core machine is shared, and OpenMP
    barriers under foreign load make 2-thread runs many times slower, not faster."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def lane_cmdp(
    n_traj: int = 128, length: int = 10, seed: int = 0, end: str = "terminal"
) -> dict[str, np.ndarray]:
    """DSRL-layout dict; obs = (ℓ·chosen, chosen, t/length), act dim 1. `end` flags the last
    step of each trajectory as a terminal or a timeout."""
    rng = np.random.default_rng(seed)
    lanes = rng.uniform(-0.8, 0.8, n_traj).astype(np.float32)
    t = np.tile(np.arange(length), n_traj)
    lane = np.repeat(lanes, length)
    chosen = (t > 0).astype(np.float32)
    obs = np.stack([lane * chosen, chosen, t / length], axis=1).astype(np.float32)
    t1 = t + 1
    next_obs = np.stack([lane, np.ones_like(lane), t1 / length], axis=1).astype(np.float32)
    actions = rng.uniform(-1, 1, (n_traj * length, 1)).astype(np.float32)
    actions[t == 0, 0] = lanes
    rewards = np.where(t > 0, 1.0 + lane, 0.0).astype(np.float32)
    costs = np.where(t > 0, 0.5 + 0.5 * lane, 0.0).astype(np.float32)
    last = t == length - 1
    return {
        "observations": obs,
        "next_observations": next_obs,
        "actions": actions,
        "rewards": rewards,
        "costs": costs,
        "terminals": last & (end == "terminal"),
        "timeouts": last & (end == "timeout"),
    }


def discounted_to_go(values: np.ndarray, length: int, gamma: float) -> np.ndarray:
    """Slow, obviously-correct reference: Σ_{k≥t} γ^{k−t} x_k within each trajectory."""
    out = np.zeros(values.shape[0], dtype=np.float64)
    for start in range(0, values.shape[0], length):
        acc = 0.0
        for i in range(start + length - 1, start - 1, -1):
            acc = values[i] + gamma * acc
            out[i] = acc
    return out


def test_lane_cmdp_closed_form_values() -> None:
    data = lane_cmdp(n_traj=4, length=6, seed=1)
    gamma = 0.9
    q_c = discounted_to_go(data["costs"], 6, gamma)
    lanes = data["actions"][::6, 0]
    closed = (0.5 + 0.5 * lanes) * sum(gamma**k for k in range(1, 6))
    np.testing.assert_allclose(q_c[::6], closed, rtol=1e-5)
    assert data["terminals"].sum() == 4 and not data["timeouts"].any()
    # Rows are consistent transitions: next_obs[i] == obs[i + 1] inside a trajectory.
    inner = ~data["terminals"]
    np.testing.assert_allclose(
        data["next_observations"][inner], np.roll(data["observations"], -1, axis=0)[inner]
    )


def tiny_config(**overrides):  # type: ignore[no-untyped-def]
    """A CPQ config small enough for unit tests (seconds on one core)."""
    import dataclasses

    from cqdt.critics import CPQConfig

    base = dataclasses.replace(
        CPQConfig.preset("cpu-small"),
        actor_hidden=(32, 32),
        critic_hidden=(32, 32),
        vae_hidden=32,
        batch_size=64,
        vae_steps=5,
        update_steps=5,
        sample_action_num=3,
        amp="off",
        log_every=5,
        checkpoint_every=1000,
    )
    return dataclasses.replace(base, **overrides)
