"""The CVAE's KL flag ν separates dataset actions from far-away ones."""

from __future__ import annotations

import torch
from test_critics_cmdp import single_thread  # noqa: F401

from cqdt.critics.vae import CVAE, calibrate_threshold


def test_kl_flag_separates_in_distribution_from_far_actions() -> None:
    torch.manual_seed(0)
    n = 2048
    obs = torch.rand(n, 2) * 2 - 1
    # Behaviour: a = 0.6·sign(s0)·(1, −1) + small noise, so each state has one action mode.
    mode = 0.6 * torch.sign(obs[:, :1]) * torch.tensor([1.0, -1.0])
    act = (mode + 0.1 * (torch.rand(n, 2) * 2 - 1)).clamp(-1, 1)
    vae = CVAE(2, 2, hidden=64, latent_dim=4, max_action=1.0)
    opt = torch.optim.Adam(vae.parameters(), lr=3e-3)
    gen = torch.Generator().manual_seed(0)
    for _ in range(1200):
        idx = torch.randint(n, (256,), generator=gen)
        loss, _ = vae.loss(obs[idx], act[idx], torch.randn(256, 4, generator=gen), beta=0.5)
        opt.zero_grad()
        loss.backward()
        opt.step()
    d = calibrate_threshold(vae, obs, act, quantile=0.9)
    with torch.no_grad():
        fresh_obs = torch.rand(512, 2) * 2 - 1
        fresh_mode = 0.6 * torch.sign(fresh_obs[:, :1]) * torch.tensor([1.0, -1.0])
        in_flag = (vae.kl(fresh_obs, fresh_mode) >= d).float().mean()
        far_flag = (vae.kl(fresh_obs, -fresh_mode) >= d).float().mean()  # the other mode
    assert in_flag <= 0.15, in_flag
    assert far_flag >= 0.9, far_flag
