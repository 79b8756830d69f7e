"""How much does a trained CDT read its cost and return tokens? A probe, not a score.

For each run folder, one-step contexts are taken from the dataset: its trajectory starts
(the states a rollout begins in), or random steps (`--where any`, at their time step). The
action means are computed at target costs C* = 10 and 40 (R* fixed), and at target returns
R* low and high (C* fixed). Each effect is compared with the spread across states: the mean
|mu(s_i) - mu(s_j)| over random pairs of those states at one (R*, C*). A ratio near 0 means
the token is ignored there, so the target cannot steer the policy.

    python benchmarks/token_sensitivity.py runs/a runs/b --dataset data/CarCircle.hdf5 \
        --costs 10 40 --returns 300 500
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from cqdt.data.dsrl import load_dsrl
from cqdt.data.trajectories import Trajectories
from cqdt.train import load_policy


def first_step_means(
    model, states: np.ndarray, steps: np.ndarray, target_return: float, target_cost: float
):
    """Action means of `model` from a one-step context per state (at its time step), one
    (R*, C*) for all."""
    n = states.shape[0]
    s = torch.as_tensor(states, dtype=torch.float32)[:, None]
    a = torch.zeros(n, 1, model.action_dim)
    r = torch.full((n, 1), float(target_return))
    c = torch.full((n, 1), float(target_cost))
    t = torch.as_tensor(steps, dtype=torch.long)[:, None]
    with torch.no_grad():
        mu = model(s, a, r, c, t)[0][:, -1]
    return torch.tanh(mu).numpy()


def probe(
    run: str, starts: np.ndarray, steps: np.ndarray, costs, returns, seed: int
) -> dict[str, float]:
    model, cfg = load_policy(run)
    r_mid, c_mid = float(np.mean(returns)), float(np.mean(costs))
    base = first_step_means(model, starts, steps, r_mid, c_mid)
    rng = np.random.default_rng(seed)
    pairs = rng.integers(0, len(starts), size=(4096, 2))
    spread = float(np.abs(base[pairs[:, 0]] - base[pairs[:, 1]]).mean())
    lo_c, hi_c = (first_step_means(model, starts, steps, r_mid, c) for c in costs)
    lo_r, hi_r = (first_step_means(model, starts, steps, r, c_mid) for r in returns)
    cost_effect = float(np.abs(hi_c - lo_c).mean())
    return_effect = float(np.abs(hi_r - lo_r).mean())
    return {
        "state_spread": spread,
        "cost_effect": cost_effect,
        "return_effect": return_effect,
        "cost_ratio": cost_effect / spread,
        "return_ratio": return_effect / spread,
        "seq_len": cfg.model.seq_len,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="cqdt train run folders")
    parser.add_argument("--dataset", required=True, help="the DSRL file the runs trained on")
    parser.add_argument("--costs", type=float, nargs=2, default=(10.0, 40.0))
    parser.add_argument("--returns", type=float, nargs=2, default=(300.0, 500.0))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--where",
        choices=("starts", "any"),
        default="starts",
        help="starts: every trajectory's first state; any: 4096 random dataset steps",
    )
    parser.add_argument("--json", default="", help="also write the figures here")
    args = parser.parse_args()
    data = load_dsrl(args.dataset)
    traj = Trajectories.from_flags(data["terminals"], data["timeouts"])
    if args.where == "starts":
        rows = traj.starts
    else:
        rows = np.random.default_rng(args.seed).integers(0, len(data["rewards"]), 4096)
    starts, steps = data["observations"][rows], traj.positions()[0][rows]
    out = {}
    for run in args.runs:
        out[run] = probe(run, starts, steps, args.costs, args.returns, args.seed)
        f = out[run]
        print(
            f"{run}: K={f['seq_len']} state spread {f['state_spread']:.4f}  cost effect "
            f"{f['cost_effect']:.4f} ({f['cost_ratio']:.2f})  return effect "
            f"{f['return_effect']:.4f} ({f['return_ratio']:.2f})"
        )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
