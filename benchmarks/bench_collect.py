"""Collection throughput per task: env steps/s of `cqdt collect` (scripted for the Car tasks,
PPO-Lag with its updates and chunk writes for every task), against random actions in the
same process as the baseline. Prints one JSON object.

    python benchmarks/bench_collect.py [--steps 4000] [--tasks CarCircle AntRun ...]
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from cqdt.data.collect import CollectConfig, collect
from cqdt.data.tasks import BULLET_TASKS, make_env


def random_steps_per_s(task: str, steps: int, seed: int = 0) -> float:
    """Baseline: the same env (wrappers included) driven by uniform random actions."""
    env = make_env(task, seed)
    rng = np.random.default_rng(seed)
    shape = env.action_space.shape
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, shape).astype(np.float32))
        if terminated or truncated:
            env.reset()
    elapsed = time.perf_counter() - t0
    env.close()
    return steps / elapsed


def collect_steps_per_s(task: str, method: str, steps: int, folder: Path) -> dict[str, float]:
    cfg = CollectConfig(
        task=task,
        method=method,
        budget_steps=steps,
        chunk_steps=2000,
        max_cost=float("inf"),
        max_trajectories=0,
    )
    t0 = time.perf_counter()
    report = collect(cfg, folder / f"{task}_{method}.hdf5", progress=False)
    wall = time.perf_counter() - t0
    return {
        "steps": report["steps"],
        "steps_per_s": report["steps"] / wall,
        "loop_steps_per_s": report["steps_per_s"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=4000, help="env steps per measurement")
    parser.add_argument("--tasks", nargs="+", default=list(BULLET_TASKS))
    args = parser.parse_args()
    torch.set_num_threads(1)
    results: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for task in args.tasks:
            base = random_steps_per_s(task, args.steps)
            row: dict[str, float] = {"random_steps_per_s": base}
            methods = ["scripted", "ppo_lag"] if task.startswith("Car") else ["ppo_lag"]
            for method in methods:
                m = collect_steps_per_s(task, method, args.steps, Path(tmp))
                row[f"{method}_steps_per_s"] = m["steps_per_s"]
                row[f"{method}_vs_random"] = m["steps_per_s"] / base
            results[task] = {k: round(v, 3) for k, v in row.items()}
    print(
        json.dumps(
            {
                "benchmark": "collect_throughput",
                "steps_per_measurement": args.steps,
                "machine": platform.machine(),
                "torch_threads": 1,
                "results": results,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
