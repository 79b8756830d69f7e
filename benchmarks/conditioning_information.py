"""Can a dataset teach a policy to read its cost-to-go? A data probe for return-conditioned
learning.

Three MLPs regress the action on (state), (state, CTG) and (state, CTG, RTG), trained on 4
of every 5 trajectories and scored (mean squared error) on the held-out fifth. If adding
the CTG does not lower the held-out error, the data's actions do not depend on the cost to
come once the state is known, and no conditioned policy (CDT, CQDT) can learn from them
to act differently for a different target cost: the cost token has nothing to read.
`--first N` repeats the test on the first N steps of each trajectory, where a rollout
chooses its mode.

    python benchmarks/conditioning_information.py --dataset data/CarCircle.hdf5 --first 10
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from cqdt import _relabel
from cqdt.data.dsrl import load_dsrl
from cqdt.data.trajectories import Trajectories


def held_out_error(x: np.ndarray, y: np.ndarray, train: np.ndarray, steps: int, seed: int) -> float:
    """Held-out MSE of a 2x256 ReLU MLP fitted with Adam (batch 512) for `steps` updates."""
    torch.manual_seed(seed)
    xt, yt = torch.as_tensor(x[train]), torch.as_tensor(y[train])
    xv, yv = torch.as_tensor(x[~train]), torch.as_tensor(y[~train])
    net = torch.nn.Sequential(
        torch.nn.Linear(x.shape[1], 256),
        torch.nn.ReLU(),
        torch.nn.Linear(256, 256),
        torch.nn.ReLU(),
        torch.nn.Linear(256, y.shape[1]),
    )
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        idx = torch.randint(0, len(xt), (512,), generator=gen)
        loss = ((net(xt[idx]) - yt[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        return float(((net(xv) - yv) ** 2).mean())


def probe(data: dict[str, np.ndarray], rows: np.ndarray, args: argparse.Namespace) -> dict:
    traj = Trajectories.of(data)
    ctg = _relabel.returns_to_go(data["costs"], traj.offsets) * args.cost_scale
    rtg = _relabel.returns_to_go(data["rewards"], traj.offsets) * args.reward_scale
    train = (traj.step_ids % 5 != 0)[rows]
    obs = data["observations"][rows]
    y = np.clip(data["actions"][rows], -1.0, 1.0).astype(np.float32)
    inputs = {
        "state": obs,
        "state+ctg": np.c_[obs, ctg[rows, None]],
        "state+ctg+rtg": np.c_[obs, ctg[rows, None], rtg[rows, None]],
    }
    out = {"rows": int(rows.size), "action_variance": float(y[~train].var(0).mean())}
    for name, x in inputs.items():
        out[name] = held_out_error(x.astype(np.float32), y, train, args.steps, args.seed)
    out["ctg_gain"] = 1.0 - out["state+ctg"] / out["state"]
    out["ctg_rtg_gain"] = 1.0 - out["state+ctg+rtg"] / out["state"]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", required=True, help="a DSRL-format HDF5 file")
    parser.add_argument("--first", type=int, default=0, help="also probe the first N steps")
    parser.add_argument("--steps", type=int, default=4000, help="updates per MLP")
    parser.add_argument("--cost-scale", type=float, default=0.02)
    parser.add_argument("--reward-scale", type=float, default=0.002)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", default="", help="also write the figures here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    data = load_dsrl(args.dataset)
    n = len(data["rewards"])
    result = {"all steps": probe(data, np.arange(n), args)}
    if args.first:
        t = Trajectories.of(data).positions()[0]
        result[f"first {args.first} steps"] = probe(data, np.flatnonzero(t < args.first), args)
    for name, r in result.items():
        print(
            f"{name}: {r['rows']} rows, action variance {r['action_variance']:.4f}; held-out "
            f"MSE state {r['state']:.5f}, +ctg {r['state+ctg']:.5f} ({r['ctg_gain']:+.1%}), "
            f"+ctg+rtg {r['state+ctg+rtg']:.5f} ({r['ctg_rtg_gain']:+.1%})"
        )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"dataset": args.dataset, **vars(args), "result": result}, fh, indent=1)


if __name__ == "__main__":
    main()
