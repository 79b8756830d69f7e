"""CDT network and loss: known answers against slow references, causality, a learning smoke."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
import torch
from torch import nn

from cqdt.errors import CheckpointError
from cqdt.models.cdt import CDT, CausalSelfAttention, gaussian_terms
from cqdt.presets import preset
from cqdt.train_loop import CDTTrainer, batch_to_tensors, cdt_loss, lr_factor, use_bf16

pytestmark = pytest.mark.numeric  # kernel/learning: run again on the portable path

torch.set_num_threads(1)


def _batch(b: int = 4, k: int = 10, s: int = 8, a: int = 2, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    mask = np.ones((b, k), np.float32)
    mask[0, 7:] = 0.0
    return {
        "states": rng.normal(size=(b, k, s)).astype(np.float32),
        "actions": rng.uniform(-1, 1, (b, k, a)).astype(np.float32),
        "returns_to_go": rng.uniform(0, 500, (b, k)).astype(np.float32),
        "costs_to_go": rng.uniform(0, 60, (b, k)).astype(np.float32),
        "timesteps": (np.arange(k)[None] + rng.integers(0, 280, (b, 1))).astype(np.int64),
        "mask": mask,
        "costs": (rng.uniform(size=(b, k)) < 0.3).astype(np.float32),
    }


def _tensors(batch: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    return batch_to_tensors(batch, torch.device("cpu"))


def _fwd(model: CDT, t: dict[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
    return model(t["states"], t["actions"], t["returns_to_go"], t["costs_to_go"], t["timesteps"])


def test_parameter_count_matches_osrl_carcircle() -> None:
    # OSRL's CDT for CarCircle has 638,862 parameters (digest §1.2), including a
    # Linear(128, 8) state head (1,032) that cqdt drops because its loss weight is 0.
    model = CDT(**preset("paper").model_kwargs(8, 2, 300))
    assert sum(p.numel() for p in model.parameters()) == 638_862 - (128 * 8 + 8)


def test_attention_matches_multihead_attention_reference() -> None:
    torch.manual_seed(0)
    ours = CausalSelfAttention(32, 4, 0.0).eval()
    ref = nn.MultiheadAttention(32, 4, batch_first=True).eval()
    with torch.no_grad():
        ref.in_proj_weight.copy_(ours.qkv.weight)
        ref.in_proj_bias.copy_(ours.qkv.bias)
        ref.out_proj.weight.copy_(ours.out.weight)
        ref.out_proj.bias.copy_(ours.out.bias)
    x = torch.randn(3, 12, 32)
    causal = torch.triu(torch.ones(12, 12, dtype=torch.bool), 1)
    want = ref(x, x, x, attn_mask=causal, need_weights=False)[0]
    torch.testing.assert_close(ours(x), want, atol=1e-5, rtol=1e-5)


def test_action_at_t_sees_past_and_current_state_but_not_current_action() -> None:
    torch.manual_seed(0)
    model = CDT(**preset("paper").model_kwargs(8, 2, 300)).eval()
    base = _tensors(_batch())
    mu0 = _fwd(model, base)[0]
    changed = {k: v.clone() for k, v in base.items()}
    changed["actions"][:, 5] += 1.0  # a_5: must not change actions predicted at t <= 5
    mu1 = _fwd(model, changed)[0]
    torch.testing.assert_close(mu1[:, :6], mu0[:, :6])
    assert (mu1[:, 6:] - mu0[:, 6:]).abs().max() > 1e-4
    changed = {k: v.clone() for k, v in base.items()}
    changed["states"][:, 5] += 1.0  # s_5 changes the action at t = 5 but not before
    mu2 = _fwd(model, changed)[0]
    torch.testing.assert_close(mu2[:, :5], mu0[:, :5])
    assert (mu2[:, 5] - mu0[:, 5]).abs().max() > 1e-4


def test_right_padding_does_not_change_valid_outputs() -> None:
    torch.manual_seed(0)
    model = CDT(**preset("paper").model_kwargs(8, 2, 300)).eval()
    t = _tensors(_batch())
    short = {k: v[:, :7] for k, v in t.items()}
    torch.testing.assert_close(
        _fwd(model, t)[0][:, :7], _fwd(model, short)[0], atol=1e-5, rtol=1e-5
    )


def test_input_transforms() -> None:
    model = CDT(3, 1, reward_scale=0.1, cost_scale=2.0, cost_transform=True, cost_offset=50.0)
    r, c = model.scale_inputs(torch.tensor([300.0]), torch.tensor([10.0]))
    assert r.item() == pytest.approx(30.0) and c.item() == pytest.approx(30.0)
    model = CDT(3, 1, cost_transform=False, cost_scale=1.0)
    assert model.scale_inputs(torch.tensor([1.0]), torch.tensor([7.0]))[1].item() == 7.0


def test_cost_blind_model_ignores_the_ctg_and_the_default_does_not() -> None:
    """QDT's DT (`condition_on_cost=False`) must give the same outputs for any CTG."""
    t = _tensors(_batch())
    other = dict(t, costs_to_go=t["costs_to_go"] * 3.0 + 7.0)
    for blind in (True, False):
        torch.manual_seed(0)
        model = CDT(8, 2, condition_on_cost=not blind).eval()
        pairs = zip(_fwd(model, t), _fwd(model, other), strict=True)
        same = all(torch.equal(x, y) for x, y in pairs)
        assert same == blind


def test_gaussian_terms_match_torch_normal() -> None:
    mu, log_std, a = torch.randn(5, 3), torch.randn(5, 3) * 0.5, torch.randn(5, 3)
    ll, ent = gaussian_terms(mu, log_std, a)
    dist = torch.distributions.Normal(mu, log_std.exp())
    torch.testing.assert_close(ll, dist.log_prob(a))
    torch.testing.assert_close(ent, dist.entropy())


def test_loss_matches_osrl_formula() -> None:
    torch.manual_seed(0)
    model = CDT(**preset("paper").model_kwargs(8, 2, 300)).eval()
    t = _tensors(_batch())
    alpha = torch.tensor(0.1)
    loss, ll, _, acc = cdt_loss(model, t, alpha, 0.02)
    mu, log_std, logits = _fwd(model, t)
    dist = torch.distributions.Normal(mu, log_std.exp())
    m = t["mask"] > 0  # OSRL: boolean-index valid positions, mean over them and da
    want_ll = dist.log_prob(t["actions"])[m].mean()
    want_ent = dist.entropy()[m].mean()
    nll = nn.functional.nll_loss(
        torch.log_softmax(logits, -1).permute(0, 2, 1), t["costs"].long(), reduction="none"
    )
    want = -(want_ll + 0.1 * want_ent) + 0.02 * (nll * t["mask"]).mean()
    torch.testing.assert_close(loss, want, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(ll, want_ll)
    assert 0.0 <= acc.item() <= 1.0


def test_bf16_auto_only_when_wide_and_supported(monkeypatch: pytest.MonkeyPatch) -> None:
    import cqdt.train_loop as tl

    monkeypatch.setattr(tl, "cpu_supports_bf16", lambda: True)
    cpu = torch.device("cpu")
    assert use_bf16(preset("paper"), cpu)
    assert not use_bf16(preset("toy"), cpu)  # width 64: casts cost more than they save
    assert not use_bf16(preset("paper", bf16="off"), cpu)
    monkeypatch.setattr(tl, "cpu_supports_bf16", lambda: False)
    assert not use_bf16(preset("paper"), cpu)


def _tanh_task(**overrides: float) -> tuple[CDTTrainer, Any]:
    """A small trainer and batches whose actions are tanh(W s): a known function to fit."""
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    w = rng.normal(size=(8, 2)).astype(np.float32)
    cfg = preset(
        "toy",
        embedding_dim=32,
        num_layers=1,
        num_heads=2,
        seq_len=4,
        lr=3e-3,
        warmup_steps=10,
        init_temperature=0.01,
        **overrides,
    )
    trainer = CDTTrainer(CDT(**cfg.model_kwargs(8, 2, 50)), cfg, torch.device("cpu"))

    def batch(seed: int) -> dict[str, torch.Tensor]:
        b = _batch(64, 4, 8, 2, seed)
        b["actions"] = np.tanh(b["states"] @ w).astype(np.float32)
        b["timesteps"] = b["timesteps"] % 40
        return _tensors(b)

    return trainer, batch


def test_training_learns_a_state_conditioned_action() -> None:
    """Smoke: actions = tanh(W s) must be fitted (likelihood up, mean error down)."""
    trainer, batch = _tanh_task()
    test = batch(10_000)

    def error() -> float:
        trainer.model.eval()
        with torch.no_grad():
            mu = _fwd(trainer.model, test)[0]
        return float((mu - test["actions"]).abs().mean())

    before = error()
    for i in range(300):
        stats = trainer.step(batch(i))
    after = error()
    assert before > 0.4 and after < 0.5 * before, (before, after)
    assert float(stats["train/log_likelihood"]) > 0.0
    # the temperature moves toward the entropy target -|A| (it was above it)
    assert float(trainer.log_temperature.detach().exp()) != pytest.approx(0.01)


def test_trainer_state_roundtrip_continues_identically() -> None:
    cfg = preset("toy").replace(embedding_dim=16, num_heads=2, seq_len=10)
    torch.manual_seed(0)
    a = CDTTrainer(CDT(**cfg.model_kwargs(8, 2, 300)), cfg, torch.device("cpu"))
    batches = [_tensors(_batch(seed=i)) for i in range(6)]
    for b in batches[:3]:
        a.step(b)
    state = a.state_dict()
    b_tr = CDTTrainer(CDT(**cfg.model_kwargs(8, 2, 300)), cfg, torch.device("cpu"))
    b_tr.load_state_dict(state)
    for b in batches[3:]:
        la, lb = a.step(b)["train/loss"], b_tr.step(b)["train/loss"]
        assert float(la) == float(lb)
    assert b_tr.step_count == 6 and math.isfinite(float(la))


def _full_forward(model: CDT, t: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """Slow reference: every block on every token, outputs read off afterwards."""
    b, k = t["states"].shape[:2]
    r, c = model.scale_inputs(t["returns_to_go"], t["costs_to_go"])
    te = model.timestep_emb(t["timesteps"])
    x = torch.stack(
        (
            model.return_emb(r.unsqueeze(-1)) + te,
            model.cost_emb(c.unsqueeze(-1)) + te,
            model.state_emb(t["states"]) + te,
            model.action_emb(t["actions"]) + te,
        ),
        dim=2,
    ).reshape(b, 4 * k, -1)
    x = model.emb_norm(x)
    for block in model.blocks:
        x = block(x)
    x = model.out_norm(x).view(b, k, 4, -1)
    return model.mu(model.action_trunk(x[:, :, 2])), model.cost_head(x[:, :, 3])


def test_pruned_last_block_equals_full_computation() -> None:
    torch.manual_seed(0)
    model = CDT(**preset("paper").model_kwargs(8, 2, 300)).eval()
    t = _tensors(_batch())
    mu, _, logits = _fwd(model, t)
    want_mu, want_logits = _full_forward(model, t)
    torch.testing.assert_close(mu, want_mu, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(logits, want_logits, atol=1e-5, rtol=1e-5)
    act = model.act(t["states"], t["actions"], t["returns_to_go"], t["costs_to_go"], t["timesteps"])
    torch.testing.assert_close(act, want_mu[:, -1].clamp(-1, 1), atol=1e-5, rtol=1e-5)


def test_explicit_attention_matches_sdpa_for_all_and_some_queries() -> None:
    from cqdt.models.fast_ops import causal_attention

    q, k, v = (torch.randn(3, 4, 12, 8) for _ in range(3))
    want = nn.functional.scaled_dot_product_attention(q, k, v, is_causal=True)
    torch.testing.assert_close(causal_attention(q, k, v, 0.0, False), want)
    rows = torch.tensor([2, 3, 7, 11])
    got = causal_attention(q[:, :, rows], k, v, 0.0, False, rows)
    torch.testing.assert_close(got, want[:, :, rows])


def test_fast_dropout_law_seeding_and_gradient() -> None:
    from cqdt.models.fast_ops import Dropout, dropout

    x = torch.ones(400_000, requires_grad=True)
    torch.manual_seed(3)
    y = dropout(x, 0.25, True)
    torch.manual_seed(3)
    assert torch.equal(y, dropout(x, 0.25, True))  # torch's seed drives the mask
    kept = y != 0
    assert abs(kept.float().mean().item() - 0.75) < 0.005
    torch.testing.assert_close(y[kept], torch.full_like(y[kept], 1 / 0.75))
    y.sum().backward()
    assert torch.equal(x.grad, y.detach())  # d(x * mask)/dx = mask
    assert dropout(x, 0.25, False) is x
    layer = Dropout(0.5).eval()
    assert layer(x) is x
    with pytest.raises(ValueError, match="dropout probability"):
        Dropout(1.5)


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_fused_residual_and_softmax_dropout_match_composed_ops(dtype: torch.dtype) -> None:
    from cqdt.models.fast_ops import dropout, residual_dropout, softmax_dropout

    def mask_for(seed: int, shape: tuple[int, ...], p: float) -> torch.Tensor:
        torch.manual_seed(seed)  # the same seed draw gives the same mask on ones
        return dropout(torch.ones(shape), p, True)

    x = torch.randn(6, 40, 32, requires_grad=True)
    h = torch.randn(6, 40, 32).to(dtype).requires_grad_()
    torch.manual_seed(7)
    y = residual_dropout(x, h, 0.2, True)
    m = mask_for(7, (6, 40, 32), 0.2)
    assert y.dtype == torch.float32
    assert torch.equal(y, x.detach() + h.detach().float() * m)
    g = torch.randn_like(y)
    y.backward(g)
    assert torch.equal(x.grad, g)
    assert h.grad.dtype == dtype and torch.equal(h.grad, (g * m).to(dtype))

    scores = torch.randn(5, 12, 12).to(dtype).requires_grad_()
    torch.manual_seed(8)
    w = softmax_dropout(scores, 0.3, True)
    m = mask_for(8, (5, 12, 12), 0.3)
    ref_scores = scores.detach().clone().requires_grad_()
    ref = (torch.softmax(ref_scores, -1, dtype=torch.float32) * m).to(dtype)
    assert w.dtype == dtype and torch.equal(w == 0, ref == 0)  # the same mask
    # The fused softmax's exp is within 2 ulp of torch's; bf16 may round either way then.
    tol = 1e-6 if dtype == torch.float32 else 2**-8
    torch.testing.assert_close(w, ref, rtol=tol, atol=0)
    gw = torch.randn(5, 12, 12).to(dtype)
    w.backward(gw)
    ref.backward(gw)
    torch.testing.assert_close(scores.grad, ref_scores.grad)


def test_softmax_dropout_in_place_on_intermediate_scores_matches_leaf_path() -> None:
    # Inside the model the scores are an intermediate, and the weights overwrite them.
    from cqdt.models.fast_ops import softmax_dropout

    q = torch.randn(4, 6, 8, requires_grad=True)
    torch.manual_seed(1)
    w = softmax_dropout(q * 1.0, 0.3, True)
    w.backward(torch.ones_like(w))
    leaf = (q * 1.0).detach().requires_grad_()
    torch.manual_seed(1)
    w_leaf = softmax_dropout(leaf, 0.3, True)
    w_leaf.backward(torch.ones_like(w_leaf))
    assert torch.equal(w.detach(), w_leaf.detach())
    torch.testing.assert_close(q.grad, leaf.grad)


@pytest.mark.parametrize(
    ("rows", "want"),
    [
        ((0, 2, 2), torch.arange(24).view(6, 4)[:, 2:].reshape(-1)),  # state + action tokens
        ((0, 1, 1), torch.arange(24).view(6, 4)[:, 1]),  # one token per step
        ((5, 2, 1), torch.tensor([22])),  # the last state token alone
        ((3, 0, 4), torch.arange(12, 24)),  # whole steps
    ],
)
def test_token_rows_equal_indexing_with_gradients(
    rows: tuple[int, int, int], want: torch.Tensor
) -> None:
    from cqdt.models.cdt import TokenRows

    sel = TokenRows(*rows)
    assert torch.equal(sel.positions(24, torch.device("cpu")), want)
    x = torch.randn(3, 24, 5, requires_grad=True)
    g = torch.randn(3, want.shape[0], 5)
    (grad_want,) = torch.autograd.grad((x[:, want] * g).sum(), x)
    got = sel.take(x)
    (grad_got,) = torch.autograd.grad((got * g).sum(), x)
    assert torch.equal(got, x[:, want])
    assert torch.equal(grad_got, grad_want)


def test_heads_first_splits_projections_per_head() -> None:
    from cqdt.models.cdt import _heads_first

    proj = torch.randn(2, 7, 3 * 12)
    q, k, v = _heads_first(proj, 3, 4)
    want = proj.view(2, 7, 3, 4, 3).unbind(2)
    for got, ref in zip((q, k, v), want, strict=True):
        assert got.is_contiguous()
        assert torch.equal(got, ref.transpose(1, 2))


@pytest.mark.parametrize("autocast", [False, True])
def test_fused_layer_norm_matches_torch_with_gradients(autocast: bool) -> None:
    from cqdt.models.fast_ops import LayerNorm

    torch.manual_seed(0)
    ref = nn.LayerNorm(128)
    nn.init.normal_(ref.weight)
    nn.init.normal_(ref.bias)
    ln = LayerNorm(128)
    ln.load_state_dict(ref.state_dict())  # same parameters, same names
    x = (torch.randn(6, 40, 128) * 3 + 1).requires_grad_()
    x2 = x.detach().clone().requires_grad_()
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
        got, want = ln(x2), ref(x)
    if autocast:
        assert got.dtype == torch.bfloat16  # what the next matmul would cast it to
        want = want.to(torch.bfloat16)
    g = torch.randn(want.shape).to(want.dtype)
    got.backward(g)
    want.backward(g)
    if not autocast:  # float32 stays torch's kernel: the same bits
        assert torch.equal(got, want) and torch.equal(x2.grad, x.grad)
        return
    # bf16 may round to the other neighbour.
    torch.testing.assert_close(got.float(), want.float(), rtol=2**-7, atol=2**-7)
    torch.testing.assert_close(x2.grad, x.grad, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(ln.weight.grad, ref.weight.grad, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(ln.bias.grad, ref.bias.grad, rtol=1e-4, atol=1e-4)


def test_lr_schedule_known_answers() -> None:
    """Warmup is linear; `constant` then holds; `cosine` falls from 1 to 0.1 at the last
    update, through 0.55 halfway, and stays at 0.1 past the end (a resumed longer run)."""
    const = lr_factor(preset("toy", warmup_steps=10, update_steps=110))
    cos = lr_factor(preset("toy", warmup_steps=10, update_steps=110, lr_schedule="cosine"))
    for f in (const, cos):
        assert [f(s) for s in (0, 4, 8)] == pytest.approx([0.1, 0.5, 0.9])
        assert f(9) == pytest.approx(1.0)
    assert [const(s) for s in (9, 59, 109, 500)] == [1.0] * 4
    assert [cos(s) for s in (59, 109, 500)] == pytest.approx([0.55, 0.1, 0.1])
    values = [cos(s) for s in range(9, 110)]
    assert all(a >= b for a, b in zip(values, values[1:], strict=False))


def test_trainer_applies_the_cosine_schedule() -> None:
    cfg = preset("toy", embedding_dim=16, num_heads=2, seq_len=10, warmup_steps=2, update_steps=6)
    cfg = cfg.replace(lr_schedule="cosine")
    trainer = CDTTrainer(CDT(**cfg.model_kwargs(8, 2, 300)), cfg, torch.device("cpu"))
    lrs = []
    for i in range(6):
        lrs.append(trainer.optim.param_groups[0]["lr"])
        trainer.step(_tensors(_batch(seed=i)))
    assert lrs == pytest.approx([cfg.optim.lr * lr_factor(cfg)(s) for s in range(6)])
    assert lrs[-1] < lrs[1]


def test_weight_average_follows_its_recursion_and_resumes() -> None:
    """`ema_decay`: after each update e <- d e + (1 - d) p with d = min(decay, (1+t)/(10+t)),
    checked against that recursion written out; the live model is untouched by it, and a
    trainer restored mid-run continues the average exactly."""
    cfg = preset("toy").replace(embedding_dim=16, num_heads=2, seq_len=10, ema_decay=0.9)
    torch.manual_seed(0)
    a = CDTTrainer(CDT(**cfg.model_kwargs(8, 2, 300)), cfg, torch.device("cpu"))
    assert a.policy is a.ema and a.ema is not None and not a.ema.training
    ref = {n: p.detach().double().clone() for n, p in a.model.named_parameters()}
    batches = [_tensors(_batch(seed=i)) for i in range(40)]
    for t, b in enumerate(batches[:20]):
        a.step(b)
        d = min(0.9, (1 + t) / (10 + t))
        for n, p in a.model.named_parameters():
            ref[n] = d * ref[n] + (1 - d) * p.detach().double()
    avg = dict(a.ema.named_parameters())
    for n, want in ref.items():
        torch.testing.assert_close(avg[n].double(), want, rtol=1e-5, atol=1e-6)
    live = dict(a.model.named_parameters())
    assert any(not torch.equal(avg[n], live[n]) for n in live)  # it trails the model
    torch.manual_seed(1)
    b_tr = CDTTrainer(CDT(**cfg.model_kwargs(8, 2, 300)), cfg, torch.device("cpu"))
    b_tr.load_state_dict(a.state_dict())
    for b in batches[20:]:
        a.step(b)
        b_tr.step(b)
    assert b_tr.ema is not None
    for (n, p), q in zip(a.ema.named_parameters(), b_tr.ema.parameters(), strict=True):
        assert torch.equal(p, q), n
    cpu = torch.device("cpu")
    off = CDTTrainer(CDT(**cfg.model_kwargs(8, 2, 300)), cfg.replace(ema_decay=0.0), cpu)
    assert off.ema is None and off.policy is off.model
    with pytest.raises(CheckpointError, match="weight average"):
        b_tr.load_state_dict(off.state_dict())


def test_weight_average_learns_and_is_steadier_than_the_live_model() -> None:
    """Smoke: on actions = tanh(W s) the averaged policy is fitted too, and between
    checkpoints 20 updates apart at a high learning rate it moves less than the model."""
    trainer, batch = _tanh_task(ema_decay=0.95)
    test = batch(10_000)

    def mean_action(model: CDT) -> torch.Tensor:
        model.eval()
        with torch.no_grad():
            return _fwd(model, test)[0]

    before = float((mean_action(trainer.policy) - test["actions"]).abs().mean())
    moves: dict[str, list[float]] = {"model": [], "ema": []}
    last: dict[str, torch.Tensor] = {}
    for i in range(400):
        trainer.step(batch(i))
        if (i + 1) % 20 == 0 and i >= 199:
            for name, model in (("model", trainer.model), ("ema", trainer.policy)):
                mu = mean_action(model)
                if name in last:
                    moves[name].append(float((mu - last[name]).abs().mean()))
                last[name] = mu
    after = float((mean_action(trainer.policy) - test["actions"]).abs().mean())
    assert before > 0.4 and after < 0.5 * before, (before, after)
    assert np.mean(moves["ema"]) < 0.7 * np.mean(moves["model"]), moves
