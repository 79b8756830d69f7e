"""CPQ (paper Algorithm 3) for m cost limits at once: the model and one update step.

Every κ has its own actor, 2 reward and 2 cost critics and their targets, all stacked along
a leading κ axis (see `nets.py`) and updated on the same minibatch with the same noise.
The loss is the *sum* of the per-κ losses, and Adam is element-wise, so each κ follows
exactly the trajectory of a separate run with the same seed; only the kernels are shared.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence
from typing import Any, NamedTuple

import torch
from torch import nn

from cqdt.critics.config import CPQConfig, discounted_threshold
from cqdt.critics.nets import EnsembleCritic, SquashedGaussianActor, soft_update
from cqdt.critics.vae import CVAE


class Batch(NamedTuple):
    """One minibatch in critic units: rewards/costs already scaled, `not_done` = 1 − mask."""

    obs: torch.Tensor  # [B, S]
    act: torch.Tensor  # [B, A]
    next_obs: torch.Tensor  # [B, S]
    reward: torch.Tensor  # [B]
    cost: torch.Tensor  # [B]
    not_done: torch.Tensor  # [B]


class CPQModel(nn.Module):
    """All networks and per-κ constants of one vectorised CPQ run (one state_dict)."""

    def __init__(
        self,
        kappas: Sequence[float],
        obs_dim: int,
        act_dim: int,
        episode_len: int,
        cfg: CPQConfig,
    ) -> None:
        super().__init__()
        m = len(kappas)
        self.m, self.obs_dim, self.act_dim = m, obs_dim, act_dim
        latent = cfg.vae_latent or 2 * act_dim
        self.vae = CVAE(obs_dim, act_dim, cfg.vae_hidden, latent, cfg.max_action)
        self.actor = SquashedGaussianActor(m, obs_dim, act_dim, cfg.actor_hidden, cfg.max_action)
        self.critic_r = EnsembleCritic(m, cfg.num_q, obs_dim, act_dim, cfg.critic_hidden)
        self.critic_c = EnsembleCritic(
            m,
            cfg.num_qc,
            obs_dim,
            act_dim,
            cfg.critic_hidden,
            reduce=cfg.cost_ensemble,
            head=cfg.cost_head,
        )
        # Replicated init: κ-member i starts exactly like a run with only κ_i (same seed).
        self.actor.reset_parameters()
        self.critic_r.reset_parameters()
        self.critic_c.reset_parameters()
        self.critic_r_targ = copy.deepcopy(self.critic_r).requires_grad_(False)
        self.critic_c_targ = copy.deepcopy(self.critic_c).requires_grad_(False)
        # The cost critic learns costs × cost_scale, so its thresholds are in those units.
        thres = [discounted_threshold(k, cfg.gamma, episode_len) * cfg.cost_scale for k in kappas]
        self.register_buffer("kappas", torch.tensor(list(kappas), dtype=torch.float32))
        self.register_buffer("q_thres", torch.tensor(thres, dtype=torch.float32))
        self.register_buffer("qc_thres", self.q_thres * cfg.qc_scalar)
        self.register_buffer("log_alpha", torch.full((m,), cfg.init_log_alpha))
        self.register_buffer("ood_threshold", torch.tensor(float("nan")))

    kappas: torch.Tensor
    q_thres: torch.Tensor
    qc_thres: torch.Tensor
    log_alpha: torch.Tensor
    ood_threshold: torch.Tensor


@dataclasses.dataclass
class CPQOptimizers:
    """One Adam per component, as in OSRL (so per-component learning rates apply)."""

    vae: torch.optim.Adam
    actor: torch.optim.Adam
    critic_r: torch.optim.Adam
    critic_c: torch.optim.Adam

    @classmethod
    def build(cls, model: CPQModel, cfg: CPQConfig) -> CPQOptimizers:
        fused = True  # one kernel per optimizer step on CPU and CUDA alike
        return cls(
            vae=torch.optim.Adam(model.vae.parameters(), lr=cfg.vae_lr, fused=fused),
            actor=torch.optim.Adam(model.actor.parameters(), lr=cfg.actor_lr, fused=fused),
            critic_r=torch.optim.Adam(model.critic_r.parameters(), lr=cfg.critic_lr, fused=fused),
            critic_c=torch.optim.Adam(model.critic_c.parameters(), lr=cfg.critic_lr, fused=fused),
        )

    def state_dict(self) -> dict[str, dict[str, Any]]:
        return {k: getattr(self, k).state_dict() for k in ("vae", "actor", "critic_r", "critic_c")}

    def load_state_dict(self, state: dict[str, dict[str, Any]]) -> None:
        for k, v in state.items():
            getattr(self, k).load_state_dict(v)


def vae_step(
    model: CPQModel,
    opt: CPQOptimizers,
    obs: torch.Tensor,
    act: torch.Tensor,
    gen: torch.Generator,
    cfg: CPQConfig,
    amp: bool,
) -> dict[str, torch.Tensor]:
    """One ELBO step (Algorithm 3, line 3)."""
    noise = torch.randn(obs.shape[0], model.vae.latent_dim, generator=gen, device=obs.device)
    with torch.autocast(obs.device.type, dtype=torch.bfloat16, enabled=amp):
        loss, metrics = model.vae.loss(obs, act, noise, cfg.vae_beta)
    opt.vae.zero_grad(set_to_none=True)
    loss.backward()  # type: ignore[no-untyped-call]
    opt.vae.step()
    return metrics


def critic_targets(
    model: CPQModel, batch: Batch, gen: torch.Generator, gamma: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """TD targets [m, B] for Q_r (cost-gated, Eq. 2) and Q_c, plus the gate itself.

    y_r = r + γ·(1−d)·𝟙[Qc'(s', a') ≤ q_thres]·min Qr'(s', a'),  a' ~ π(s')
    y_c = c + γ·(1−d)·Qc'(s', a'), with Qc' the ensemble min (OSRL) or max (`cost_ensemble`)
    """
    noise = torch.randn(batch.act.shape, generator=gen, device=batch.act.device)
    with torch.no_grad():
        a_next = model.actor.sample(batch.next_obs, noise)
        qr_next = model.critic_r_targ.value(batch.next_obs, a_next)
        qc_next = model.critic_c_targ.value(batch.next_obs, a_next)
        gate = (qc_next <= model.q_thres[:, None]).float()
        discount = gamma * batch.not_done
        y_r = batch.reward + discount * gate * qr_next
        y_c = batch.cost + discount * qc_next
    return y_r, y_c, gate


def ood_actions(
    model: CPQModel, obs: torch.Tensor, gen: torch.Generator, cfg: CPQConfig
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """k policy samples per state and their ν flags: obs_k [kB, S], a [m, kB, A], ν [m, kB].

    paper: squashed actions (what the policy really emits), ν = KL ≥ d with the calibrated d.
    osrl: pre-tanh samples and ν = KL ≥ the batch's 0.75-quantile (OSRL's exact quirks).
    """
    k, (b, s) = cfg.sample_action_num, obs.shape
    noise = torch.randn(k, b, model.act_dim, generator=gen, device=obs.device)
    with torch.no_grad():
        mu, std = model.actor.dist_params(obs)  # [m, B, A]
        pre = mu.unsqueeze(1) + std.unsqueeze(1) * noise  # [m, k, B, A]
        act = torch.tanh(pre) * cfg.max_action if cfg.penalty == "paper" else pre
        act = act.reshape(model.m, k * b, model.act_dim)
        obs_k = obs.unsqueeze(0).expand(k, b, s).reshape(k * b, s)
        kl = _chunked_kl(model, obs_k, act.to(obs_k.dtype))
        if cfg.penalty == "paper":
            flag = kl >= model.ood_threshold
        else:
            flag = kl >= torch.quantile(kl.float(), cfg.osrl_ood_quantile, dim=1, keepdim=True)
    return obs_k, act, flag.float()


def _flagged_rows(
    obs_k: torch.Tensor, act: torch.Tensor, flag: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per κ, the flagged samples first (stable order), cut to K = max flagged count ≥ 1:
    obs [m, K, S], act [m, K, A], flag [m, K]."""
    k = max(int(flag.sum(1).max().item()), 1)
    order = torch.argsort(flag, dim=1, descending=True, stable=True)[:, :k]
    act_f = act.gather(1, order.unsqueeze(-1).expand(*order.shape, act.shape[-1]))
    return obs_k[order], act_f, flag.gather(1, order)


def _chunked_kl(model: CPQModel, obs_k: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
    """KL of every (s, a) in [m, kB] in row blocks: m·k·B rows × 400 hidden would otherwise
    stream ~0.3 GB per layer through memory (no gradient is needed here)."""
    m, rows, _ = act.shape
    step = max(1, _KL_BLOCK_ROWS // m)
    parts = [
        model.vae.kl(obs_k[i : i + step].unsqueeze(0).expand(m, -1, -1), act[:, i : i + step])
        for i in range(0, rows, step)
    ]
    return torch.cat(parts, dim=1)


_KL_BLOCK_ROWS = 16384


def actor_objective(
    qr_pi: torch.Tensor, qc_pi: torch.Tensor, q_thres: torch.Tensor, unsafe: str
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-sample actor objective [m, B] to maximise, and the gate 𝟙[Q_c ≤ θ] [m, B].

    CPQ (Eq. 3, `unsafe="zero"`): gate·Q_r, so a sample over the threshold gives no
    gradient at all. `unsafe="cost"`: gate·Q_r − (1 − gate)·Q_c, so such a sample lowers
    its cost instead (CRPO's switch); with every gate shut CPQ's actor would never move.
    """
    gate = (qc_pi <= q_thres[:, None]).float().detach()
    objective = gate * qr_pi
    if unsafe == "cost":
        objective = objective - (1.0 - gate) * qc_pi
    return objective, gate


def cpq_step(
    model: CPQModel,
    opt: CPQOptimizers,
    batch: Batch,
    gen: torch.Generator,
    cfg: CPQConfig,
    amp: bool,
) -> dict[str, torch.Tensor]:
    """One CPQ update for every κ (Algorithm 3, lines 9–11) plus the α and target updates.

    Returns per-κ metric tensors [m] (no host sync; the caller converts when it logs).
    """
    m, device = model.m, batch.obs.device
    act_m = batch.act.unsqueeze(0).expand(m, *batch.act.shape)
    alpha = model.log_alpha.exp()
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp):
        y_r, y_c, gate_next = critic_targets(model, batch, gen, cfg.gamma)
        qr = model.critic_r(batch.obs, act_m)  # [m, n, B]
        qc = model.critic_c(batch.obs, act_m)
        loss_r = (qr - y_r.unsqueeze(1)).pow(2).mean(-1).sum(1)  # [m]
        td_c = (qc - y_c.unsqueeze(1)).pow(2).mean(-1).sum(1)
        obs_k, a_ood, flag = ood_actions(model, batch.obs, gen, cfg)
        if cfg.penalty == "paper":
            # −α E[Qc·ν]: mean Qc over flagged samples, per member, with gradient. Only
            # flagged rows are evaluated (padded to the largest count over κ with weight 0):
            # the same loss as over all k·B samples at a fraction of the cost.
            obs_f, act_f, flag_f = _flagged_rows(obs_k, a_ood, flag)
            qc_ood_all = model.critic_c(obs_f, act_f)  # [m, n, K]
            n_flag = flag_f.sum(-1).clamp(min=1.0)
            qc_ood_member = (qc_ood_all * flag_f.unsqueeze(1)).sum(-1) / n_flag.unsqueeze(1)
            penalty = alpha.unsqueeze(1) * qc_ood_member  # [m, n]
            loss_c = td_c - penalty.sum(1)
            qc_ood = qc_ood_member.detach().mean(1)  # [m]
            # No flagged sample: the constraint E[Qc | ν = 1] ≥ qc_thres is vacuous, α rests.
            alpha_grad = (model.qc_thres - qc_ood) * (flag_f.sum(-1) > 0)
        else:
            with torch.no_grad():
                q_t = model.critic_c_targ.value(obs_k, a_ood) * flag  # [m, kB]
                qc_ood = q_t.view(m, cfg.sample_action_num, -1).mean(1).mean(1)
            loss_c = td_c - alpha * (qc_ood - model.qc_thres)  # constant term: no gradient
            alpha_grad = model.qc_thres - qc_ood
    opt.critic_r.zero_grad(set_to_none=True)
    opt.critic_c.zero_grad(set_to_none=True)
    (loss_r.sum() + loss_c.sum()).backward()
    opt.critic_r.step()
    opt.critic_c.step()

    # Actor (Eq. 3): maximise 𝟙[Qc ≤ q_thres]·Qr with the critics frozen. Two documented
    # deviations from CPQ: `actor_bc` > 0 adds TD3+BC's behaviour term, and
    # `actor_unsafe="cost"` makes a sample whose gate is shut lower Q_c instead of giving
    # no gradient at all.
    model.critic_r.requires_grad_(False)
    model.critic_c.requires_grad_(False)
    noise = torch.randn(batch.act.shape, generator=gen, device=device)
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp):
        a_pi = model.actor.sample(batch.obs, noise)
        qr_pi = model.critic_r.value(batch.obs, a_pi)
        qc_pi = model.critic_c.value(batch.obs, a_pi)
        gated, gate_pi = actor_objective(qr_pi, qc_pi, model.q_thres, cfg.actor_unsafe)
        if cfg.actor_bc > 0:  # TD3+BC: keep π near the data, Q term normalised per κ
            scale = cfg.actor_bc / gated.detach().abs().mean(-1).clamp(min=1e-6)
            bc = (a_pi.float() - act_m).pow(2).sum(-1).mean(-1)
            loss_a = -scale * gated.mean(-1) + bc  # [m]
        else:
            loss_a = -gated.mean(-1)  # [m]
    opt.actor.zero_grad(set_to_none=True)
    loss_a.sum().backward()  # type: ignore[no-untyped-call]
    opt.actor.step()
    model.critic_r.requires_grad_(True)
    model.critic_c.requires_grad_(True)

    with torch.no_grad():
        model.log_alpha.add_(cfg.alpha_lr * alpha * alpha_grad)
        model.log_alpha.clamp_(cfg.log_alpha_min, cfg.log_alpha_max)
    soft_update(model.critic_r_targ, model.critic_r, cfg.tau)
    soft_update(model.critic_c_targ, model.critic_c, cfg.tau)
    return {
        "loss/critic_r": loss_r.detach(),
        "loss/critic_c_td": td_c.detach(),
        "loss/actor": loss_a.detach(),
        "q/reward_mean": qr.detach().mean((1, 2)),
        "q/cost_mean": qc.detach().mean((1, 2)),
        "q/cost_ood": qc_ood,
        "gate/actor_fraction": gate_pi.mean(-1),
        "gate/target_fraction": gate_next.mean(-1),
        "ood/flag_fraction": flag.mean(-1),
        "alpha": model.log_alpha.exp().clone(),
    }
