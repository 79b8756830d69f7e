"""The toy stitching claims over many seeds, with a per-run diagnosis, on this CPU's path.

For every seed: CPQ critics (trained with that seed, or one shared bank with
`--shared-critics`), then CQDT, CDT and QDT at the test's budget, each rolled out at
(R*, κ) = (20, 10). Prints one JSON line per run: (return, cost), the path taken, the
critics' (Q_r, Q_c) at the first step of the optimal path, κ selection counts and
relabeled steps, and which path each of the model's greedy choices picks. Runs go two at
a time (one torch thread each) on a 2-core machine.

    python benchmarks/toy_stitching.py --seeds 0 1 2 3 4 [--algos cqdt cdt qdt] \\
        [--steps 1000] [--jobs 2] [--out runs/toy_stitching]

`CQDT_KERNELS=portable ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2` in front runs
the portable path on an AVX-512 machine (README, "Numeric paths").
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time
from pathlib import Path
from typing import Any

parser = argparse.ArgumentParser(description="toy stitching claims per seed")
parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
parser.add_argument("--algos", nargs="+", default=["cqdt", "cdt", "qdt-cpq"])
parser.add_argument("--steps", type=int, default=1000, help="CDT updates per run")
parser.add_argument("--jobs", type=int, default=2, help="runs side by side")
parser.add_argument("--shared-critics", action="store_true", help="one bank (seed 0) for all")
parser.add_argument("--out", default="runs/toy_stitching")


def run_one(args: tuple[str, int, int, str, str]) -> dict[str, Any]:
    algo, seed, steps, out, critics = args
    import torch

    from cqdt.experiments.toy import toy_run

    torch.set_num_threads(1)
    t0 = time.time()
    row = toy_run(algo, seed, steps=steps, out=Path(out), critics_dir=critics)
    row["seconds"] = round(time.time() - t0, 1)
    return row


def critics_for(seed: int, out: str) -> str:
    import torch

    from cqdt.experiments.toy import toy_critics

    torch.set_num_threads(1)
    return str(toy_critics(seed, Path(out) / f"critics{seed}"))


def main() -> None:
    a = parser.parse_args()
    from cqdt.runtime import numeric_path

    print(json.dumps({"numeric_path": numeric_path()}), flush=True)
    ctx = mp.get_context("spawn")
    with ctx.Pool(a.jobs) as pool:
        needs = any(algo != "cdt" for algo in a.algos)
        critic_seeds = ([0] if a.shared_critics else a.seeds) if needs else []
        dirs = pool.starmap(critics_for, [(s, a.out) for s in critic_seeds])
        banks = dict(zip(critic_seeds, dirs, strict=True))
        jobs = [
            (algo, s, a.steps, a.out, "" if algo == "cdt" else banks[0 if a.shared_critics else s])
            for s in a.seeds
            for algo in a.algos
        ]
        for row in pool.imap(run_one, jobs):
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
