"""CDT vs CQDT (or any algorithm and augmentation) on the shipped CarCircle data, per seed.

Trains `preset("cpu-small")` runs for every algo:pf-method pair and seed, then rolls each
out in pybullet at the task's κ list and prints one JSON line per run (normalized reward
and cost per κ, and the relabel stats). `--critics-dir` reuses a finished `train_cpq` run
(κ = 10/20/40) for every CQDT/QDT run; without it each run trains its own critics.

    python benchmarks/compare_carcircle.py --steps 12000 --seeds 0 1 2 \\
        --runs cdt:auto cqdt:paper [--critics-dir DIR] [--threads 1] [--out DIR]
"""

import argparse
import json
import time
from pathlib import Path

import torch

from cqdt.data.tasks import get_task
from cqdt.evaluate import default_target_return, evaluate_targets
from cqdt.presets import preset
from cqdt.train import load_policy, train

parser = argparse.ArgumentParser(description="CarCircle: algorithms side by side, per seed")
parser.add_argument("--steps", type=int, default=4000, help="CDT updates per run")
parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
parser.add_argument(
    "--runs", nargs="+", default=["cdt:auto", "cqdt:paper"], help="ALGO:PF_METHOD pairs"
)
parser.add_argument("--critics-dir", default="", help="reuse these critics (cqdt, qdt)")
parser.add_argument("--episodes", type=int, default=5, help="episodes per κ")
parser.add_argument("--threads", type=int, default=2, help="torch threads")
parser.add_argument("--out", default="runs/compare_carcircle", help="run folders")
args = parser.parse_args()

torch.set_num_threads(args.threads)
task = get_task("CarCircle")
r_star = default_target_return(task)
for seed in args.seeds:
    for pair in args.runs:
        algo, pf_method = pair.split(":")
        cfg = preset(
            "cpu-small",
            task="CarCircle",
            algo=algo,
            pf_method=pf_method,
            seed=seed,
            device="cpu",
            update_steps=args.steps,
            critics_dir=args.critics_dir if algo != "cdt" else "",
            out=str(Path(args.out) / f"{algo}_{pf_method}_{args.steps}_{seed}"),
        )
        t0 = time.time()
        run = train(cfg, quiet=True, final_eval=False)
        model, _ = load_policy(run)
        rows = evaluate_targets(
            model,
            task,
            [(r_star, k) for k in task.eval_kappas],
            episodes=args.episodes,
            seed=seed + 20_000,
            num_envs=args.episodes,
        )
        stats = json.loads((run / "relabel_stats.json").read_text())
        print(
            json.dumps(
                {
                    "algo": algo,
                    "pf_method": pf_method,
                    "seed": seed,
                    "steps": args.steps,
                    "seconds": round(time.time() - t0),
                    "kappa": [r["kappa"] for r in rows],
                    "norm_reward": [round(r["norm_reward"], 3) for r in rows],
                    "norm_cost": [round(r["norm_cost"], 2) for r in rows],
                    "relabeled_steps": stats.get("relabeled_steps", 0),
                    "trajectories_out": stats.get("trajectories_out"),
                }
            ),
            flush=True,
        )
