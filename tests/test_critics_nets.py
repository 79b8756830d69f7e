"""Batched networks against per-network references."""

from __future__ import annotations

import pytest
import torch
from test_critics_cmdp import single_thread  # noqa: F401

from cqdt.critics.nets import BatchedLinear, BatchedMLP, EnsembleCritic, SquashedGaussianActor


def test_batched_linear_matches_a_loop_of_linear_maps() -> None:
    torch.manual_seed(0)
    layer = BatchedLinear(4, 5, 3)
    layer.reset_parameters()
    x = torch.randn(4, 7, 5)
    want = torch.stack([x[g] @ layer.weight[g] + layer.bias[g, 0] for g in range(4)])
    torch.testing.assert_close(layer(x), want)


def test_replicated_init_matches_a_single_run() -> None:
    gen = torch.Generator().manual_seed(1)
    one = EnsembleCritic(1, 2, 3, 2, (8, 8))
    one.reset_parameters(gen)
    gen = torch.Generator().manual_seed(1)
    three = EnsembleCritic(3, 2, 3, 2, (8, 8))
    three.reset_parameters(gen)
    for a, b in zip(one.parameters(), three.parameters(), strict=True):
        for k in range(3):
            torch.testing.assert_close(b[2 * k : 2 * k + 2], a)
    # The two ensemble members themselves differ.
    assert not torch.equal(one.net.layers[0].weight[0], one.net.layers[0].weight[1])


def test_ensemble_critic_is_per_kappa_and_member() -> None:
    torch.manual_seed(0)
    critic = EnsembleCritic(2, 3, 4, 1, (6,))
    critic.reset_parameters()
    obs, act = torch.randn(5, 4), torch.randn(2, 5, 1)
    q = critic(obs, act)
    assert q.shape == (2, 3, 5)
    layers = critic.net.layers
    for k in range(2):
        for j in range(3):
            g = k * 3 + j
            x = torch.cat([obs, act[k]], -1)
            h = torch.relu(x @ layers[0].weight[g] + layers[0].bias[g, 0])
            torch.testing.assert_close(
                q[k, j], (h @ layers[1].weight[g] + layers[1].bias[g, 0])[:, 0]
            )
    torch.testing.assert_close(critic.value(obs, act), q.amin(1))
    critic.reduce = "max"
    torch.testing.assert_close(critic.value(obs, act), q.amax(1))


def test_actor_samples_are_squashed_and_share_noise() -> None:
    torch.manual_seed(0)
    actor = SquashedGaussianActor(3, 4, 2, (8,), max_action=2.0)
    actor.reset_parameters()
    obs, noise = torch.randn(6, 4), torch.randn(6, 2)
    a = actor.sample(obs, noise)
    mu, std = actor.dist_params(obs)
    torch.testing.assert_close(a, torch.tanh(mu + std * noise) * 2.0)
    assert a.abs().max() <= 2.0
    torch.testing.assert_close(actor.deterministic(obs), torch.tanh(mu) * 2.0)


def test_bf16_hidden_layers_stay_close_to_fp32() -> None:
    torch.manual_seed(0)
    net = BatchedMLP(4, 10, (256, 256), 1)
    net.reset_parameters()
    x = torch.randn(4, 512, 10)
    ref = net(x)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        low = net(x)
    assert low.dtype == torch.float32  # the head runs in fp32
    err = (low - ref).abs().max() / ref.abs().max()
    assert err < 0.03, err


def test_per_group_forward_matches_the_stacked_one(monkeypatch: pytest.MonkeyPatch) -> None:
    """The many-row path (one addmm chain per group) computes the same network and the same
    gradients as the stacked one: equal to float32 rounding, each group independent."""
    from cqdt.critics import nets

    torch.manual_seed(0)
    x = torch.randn(3, nets.LOOP_ROWS, 5)
    for activation in ("relu", "tanh"):
        net = BatchedMLP(3, 5, (16, 16), 2, activation=activation)
        net.reset_parameters()
        assert net._per_group(x) and not net._per_group(x[:, :-1])
        with torch.autocast("cpu", dtype=torch.bfloat16):
            assert not net._per_group(x)

        def forward_backward(net: BatchedMLP = net) -> tuple[torch.Tensor, list[torch.Tensor]]:
            net.zero_grad()
            out = net(x)
            (out * torch.linspace(-1, 1, out.numel()).view_as(out)).sum().backward()
            return out.detach(), [p.grad.clone() for p in net.parameters() if p.grad is not None]

        got, got_grads = forward_backward()
        with monkeypatch.context() as patch:
            patch.setattr(nets, "LOOP_ROWS", 10**9)  # the stacked baddbmm path
            assert not net._per_group(x)
            want, want_grads = forward_backward()
        assert got.shape == (3, nets.LOOP_ROWS, 2) and len(got_grads) == 6
        torch.testing.assert_close(got, want)
        for a, b in zip(got_grads, want_grads, strict=True):
            torch.testing.assert_close(a, b)
        with torch.no_grad():  # group 1 alone gives bit-for-bit what it gives among 3
            alone = BatchedMLP(1, 5, (16, 16), 2, activation=activation)
            alone.load_state_dict({k: v[1:2] for k, v in net.state_dict().items()})
            torch.testing.assert_close(alone(x[1:2])[0], got[1], rtol=0, atol=0)


def test_softplus_head_is_softplus_of_the_linear_head() -> None:
    torch.manual_seed(0)
    lin = EnsembleCritic(2, 2, 3, 1, (8,))
    lin.reset_parameters()
    soft = EnsembleCritic(2, 2, 3, 1, (8,), head="softplus")
    soft.load_state_dict(lin.state_dict())
    obs, act = torch.randn(2, 5, 3) * 4, torch.rand(2, 5, 1)
    want = torch.nn.functional.softplus(lin(obs, act))
    torch.testing.assert_close(soft(obs, act), want)
    assert (soft(obs, act) >= 0).all() and (lin(obs, act) < 0).any()
    with pytest.raises(ValueError, match="head"):
        EnsembleCritic(1, 1, 3, 1, (8,), head="relu")
