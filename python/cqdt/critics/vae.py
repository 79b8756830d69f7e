"""The CVAE behind CPQ's out-of-distribution detector ν (paper Eq. 4–5).

q(z | s, a) is a diagonal Gaussian encoder, p(a | s, z) a tanh decoder. The ELBO is the
usual reconstruction MSE plus β·KL(q ‖ N(0, I)). ν(s, a) = 1 when KL(q(s, a) ‖ N(0, I)) ≥ d:
pairs the encoder has to push far from the prior are pairs it did not see in the data.
The VAE is trained once and shared by every cost limit.
"""

from __future__ import annotations

import itertools

import torch
from torch import nn

LOG_STD_MIN, LOG_STD_MAX = -4.0, 15.0


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(itertools.pairwise(sizes)):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class CVAE(nn.Module):
    """Encoder (s, a) → 400 → 400 → (μ, log σ); decoder (s, z) → 400 → 400 → tanh·max_action."""

    def __init__(
        self, obs_dim: int, act_dim: int, hidden: int, latent_dim: int, max_action: float
    ) -> None:
        super().__init__()
        self.latent_dim, self.max_action = latent_dim, max_action
        self.encoder = _mlp([obs_dim + act_dim, hidden, hidden, 2 * latent_dim])
        self.decoder = _mlp([obs_dim + latent_dim, hidden, hidden, act_dim])

    def encode(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(μ, log σ) of q(z | s, a); log σ clamped to [-4, 15] as in OSRL."""
        x = torch.cat([obs, act], dim=-1)
        out = self.encoder(x.reshape(-1, x.shape[-1])).float().view(*x.shape[:-1], -1)
        mu, log_std = out.split(self.latent_dim, dim=-1)
        return mu, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def decode(self, obs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.decoder(torch.cat([obs, z], dim=-1)).float()) * self.max_action

    def kl(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """KL(q(s, a) ‖ N(0, I)) per pair, summed over latent dims: [...]."""
        mu, log_std = self.encode(obs, act)
        return gaussian_kl(mu, log_std)

    def loss(
        self,
        obs: torch.Tensor,
        act: torch.Tensor,
        noise: torch.Tensor,
        beta: float,
        *,
        kl_per_latent_dim: bool = False,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Negative ELBO (Eq. 4): MSE(decode(s, z), a) + β·mean KL, z = μ + σ·noise.

        The KL is summed over latent dimensions (CPQ's critics), or averaged over them
        with `kl_per_latent_dim` (OSRL's BCQ-L / BEAR-L VAE)."""
        mu, log_std = self.encode(obs, act)
        z = mu + log_std.exp() * noise
        recon = self.decode(obs, z)
        mse = (recon - act).pow(2).mean()
        kl = gaussian_kl(mu, log_std).mean()
        if kl_per_latent_dim:
            kl = kl / self.latent_dim
        return mse + beta * kl, {"vae/recon_mse": mse.detach(), "vae/kl": kl.detach()}


def gaussian_kl(mu: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """KL(N(μ, σ²) ‖ N(0, 1)) summed over the last axis."""
    return 0.5 * (mu.pow(2) + (2 * log_std).exp() - 1.0 - 2 * log_std).sum(dim=-1)


@torch.no_grad()
def calibrate_threshold(
    vae: CVAE,
    obs: torch.Tensor,
    act: torch.Tensor,
    quantile: float,
    *,
    batch_size: int = 65536,
    max_pairs: int = 1_000_000,
) -> float:
    """d = the `quantile` of KL over dataset pairs: a fixed share (1 − quantile) of in-data
    pairs is flagged, everything further from the data than those is flagged too."""
    stride = max(1, len(obs) // max_pairs)  # torch.quantile caps its input size
    obs, act = obs[::stride], act[::stride]
    kls = torch.cat(
        [
            vae.kl(obs[i : i + batch_size], act[i : i + batch_size])
            for i in range(0, len(obs), batch_size)
        ]
    )
    return float(torch.quantile(kls.float(), quantile))
