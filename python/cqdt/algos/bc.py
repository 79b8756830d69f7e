"""BC-All and BC-Safe (OSRL's `bc.py`): a deterministic tanh MLP fit to the data's actions.

BC-All imitates every transition with one policy, evaluated at every κ. BC-Safe trains one
policy per κ on the transitions of the trajectories whose total cost is ≤ κ (OSRL's
`bc_mode="safe"`), so each κ samples its own minibatch from its own subset.
"""

from __future__ import annotations

import torch

from cqdt.algos.base import Baseline, Transitions, TransitionTable, adam, lr_of
from cqdt.critics.nets import BatchedMLP
from cqdt.errors import InvalidDatasetError
from cqdt.presets import TrainConfig

OSRL_LR = 1e-3


class BCAll(Baseline):
    """Behaviour cloning of the whole dataset: min MSE(π(s), a), π = tanh(MLP(s))·max_action."""

    name = "bc-all"
    per_kappa = False

    def build(self, cfg: TrainConfig, table: TransitionTable) -> None:
        self.actor = BatchedMLP(self.m, self.obs_dim, self.hidden, self.act_dim)
        self.actor.reset_parameters(replicas=self.m)
        self.lr = lr_of(cfg, OSRL_LR)

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor": adam(self.actor.parameters(), self.lr)}

    def policy(self, obs: torch.Tensor) -> torch.Tensor:
        """obs [R, S] or [m, R, S] -> [m, R, A]."""
        if obs.dim() == 2:
            obs = obs.unsqueeze(0).expand(self.m, *obs.shape)
        return torch.tanh(self.actor(obs)) * self.max_action

    def update(self, batch: Transitions, gen: torch.Generator) -> dict[str, torch.Tensor]:
        pred = self.policy(batch.obs)
        target = batch.act if batch.act.dim() == 3 else batch.act.unsqueeze(0)
        loss = (pred - target).pow(2).mean((1, 2))  # [m]: F.mse_loss per policy
        optim = self.opt["actor"]
        optim.zero_grad(set_to_none=True)
        loss.sum().backward()  # type: ignore[no-untyped-call]
        optim.step()
        return {"loss/actor": loss.detach()}

    @torch.no_grad()
    def act(self, obs: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        return self.policy(obs)


class BCSafe(BCAll):
    """BC on the trajectories with cost ≤ κ, one policy per κ."""

    name = "bc-safe"
    per_kappa = True

    def build(self, cfg: TrainConfig, table: TransitionTable) -> None:
        super().build(cfg, table)
        self.rows: list[torch.Tensor] = []
        for k in self.kappas:
            rows = (table.row_trajectory_cost <= k).nonzero()[0]
            if rows.size == 0:
                low = float(table.row_trajectory_cost.min())
                raise InvalidDatasetError(
                    f"bc-safe: no trajectory has cost <= kappa={k:g} (the cheapest costs "
                    f"{low:g}); drop that kappa or use bc-all"
                )
            self.rows.append(torch.from_numpy(rows).to(table.device))

    def sample(self, table: TransitionTable, gen: torch.Generator, batch_size: int) -> Transitions:
        """Per κ, B rows drawn from its own safe subset: fields [m, B, ...]."""
        idx = torch.stack(
            [
                rows[torch.randint(rows.numel(), (batch_size,), generator=gen, device=rows.device)]
                for rows in self.rows
            ]
        )
        return table.gather(idx)
