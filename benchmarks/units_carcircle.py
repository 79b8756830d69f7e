"""Which critic-unit conversion relabels better on a pybullet task (the shipped CarCircle).

Trains CPQ (cpu-small preset, OSRL penalty, 6000 updates by default, κ = 10/20/40) on the packaged
dataset, then relabels with `units="literal"` and `units="horizon"` and prints, as JSON, how
many steps each relabels, the mean Q_c(s_0, a_0) against the true C_0, and the mean RTG gain
and CTG drop on trajectories that are safe at their chosen κ.

    python benchmarks/units_carcircle.py [--out DIR] [--update-steps N] [--penalty osrl|paper]
        [--actor-bc A] [--cost-ensemble min|max]   # A > 0: TD3+BC behaviour term on the CPQ actor
"""

import argparse
import dataclasses
import json
import time

import numpy as np
import torch

import cqdt
from cqdt.critics import CPQConfig, CriticBank, train_cpq
from cqdt.data.dsrl import load_dsrl, shipped_dataset

parser = argparse.ArgumentParser(description="critic units on CarCircle")
parser.add_argument("--out", default="runs/units_carcircle", help="CPQ run folder")
parser.add_argument("--update-steps", type=int, default=6000, help="CPQ updates")
parser.add_argument("--penalty", choices=("osrl", "paper"), default="osrl", help="OOD penalty")
parser.add_argument("--cost-ensemble", choices=("min", "max"), default="min", help="Q_c reduction")
parser.add_argument("--actor-bc", type=float, default=0.0, help="TD3+BC actor weight (0: CPQ)")
args = parser.parse_args()

torch.set_num_threads(1)
data = load_dsrl(shipped_dataset())
t0 = time.time()
cfg = dataclasses.replace(
    CPQConfig.preset("cpu-small"),
    penalty=args.penalty,
    actor_bc=args.actor_bc,
    cost_ensemble=args.cost_ensemble,
    update_steps=args.update_steps,
)
run = train_cpq(
    data, (10.0, 20.0, 40.0), cfg, args.out + "/cpq", episode_len=300, seed=0, quiet=True
)
out = {
    "train_s": time.time() - t0,
    "update_steps": cfg.update_steps,
    "penalty": cfg.penalty,
    "actor_bc": cfg.actor_bc,
    "cost_ensemble": cfg.cost_ensemble,
}
bank = CriticBank.load(run)
off = cqdt.episode_offsets(data["terminals"], data["timeouts"])
ctg = cqdt.returns_to_go(data["costs"], off)
rtg = cqdt.returns_to_go(data["rewards"], off)
for units in ("literal", "horizon"):
    q_r, q_c = bank.evaluate(data, units=units)
    rel = cqdt.relabel_dataset(data, q_r, q_c, pf_method="none")
    r_idx = np.flatnonzero(rel.kind == 1)
    # Relabeled CTG vs the true CTG of the same steps, on trajectories safe at their chosen κ.
    kap = np.array(bank.kappas)[rel.kappa_index[r_idx]]
    safe = ctg[off[:-1]] <= kap
    lab_c = np.concatenate([rel.labels(j)[1] for j in r_idx[safe]])
    true_c = np.concatenate([ctg[off[s] : off[s + 1]] for s in rel.source[r_idx[safe]]])
    lab_r = np.concatenate([rel.labels(j)[0] for j in r_idx[safe]])
    true_r = np.concatenate([rtg[off[s] : off[s + 1]] for s in rel.source[r_idx[safe]]])
    out[units] = {
        "relabeled_steps": rel.stats["relabeled_steps"],
        "relabeled_trajectories": rel.stats["relabeled_trajectories"],
        "kappa_histogram": rel.stats["kappa_histogram"],
        "q_c_first_mean": float(q_c[:, off[:-1]].mean()),
        # Per κ: how well the critics rank trajectories by their true C_0 and R_0.
        "corr_q_c_first_vs_c0": [
            float(np.corrcoef(q_c[k, off[:-1]], ctg[off[:-1]])[0, 1]) for k in range(len(q_c))
        ],
        "corr_q_r_first_vs_r0": [
            float(np.corrcoef(q_r[k, off[:-1]], rtg[off[:-1]])[0, 1]) for k in range(len(q_r))
        ],
        "true_c0_mean": float(ctg[off[:-1]].mean()),
        "safe_traj_mean_rtg_gain": float((lab_r - true_r).mean()),
        "safe_traj_mean_ctg_drop": float((true_c - lab_c).mean()),
    }
print(json.dumps(out, indent=2))
