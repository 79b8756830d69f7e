"""CPQ update throughput: m cost limits vectorised vs m separate runs, fp32 vs bf16 (CPU).

Prints one JSON object. All figures come from this process on the same synthetic
CarCircle-shaped data (obs 8, act 2), so ratios are comparable even on a noisy machine:

    steps_per_s[preset/amp/batch/m]       vectorised CPQ updates per second
    vectorised_vs_sequential[...]         time(10 runs with m=1) / time(1 run with m=10)
    m10_cost_in_m1_runs[...]              time(m=10) / time(m=1)   (target ≤ 4)

Usage: python benchmarks/bench_critics.py [--threads 2] [--steps 2] [--repeats 3] [--quick]
       python benchmarks/bench_critics.py --toy-relabel 3000   (units study, see docs)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import time

import torch

from cqdt.critics.config import CPQConfig
from cqdt.critics.cpq import Batch, CPQModel, CPQOptimizers, cpq_step
from cqdt.critics.vae import calibrate_threshold
from cqdt.runtime import cpu_supports_bf16, keep_freed_memory

OBS_DIM, ACT_DIM, T = 8, 2, 300


def _setup(m: int, cfg: CPQConfig, seed: int) -> tuple[CPQModel, CPQOptimizers, Batch]:
    torch.manual_seed(seed)
    model = CPQModel([10.0 * (i + 1) for i in range(m)], OBS_DIM, ACT_DIM, T, cfg)
    b = cfg.batch_size
    batch = Batch(
        obs=torch.randn(b, OBS_DIM),
        act=torch.rand(b, ACT_DIM) * 2 - 1,
        next_obs=torch.randn(b, OBS_DIM),
        reward=torch.rand(b),
        cost=torch.rand(b),
        not_done=torch.ones(b),
    )
    d = calibrate_threshold(model.vae, batch.obs, batch.act, cfg.ood_quantile)
    model.ood_threshold.fill_(d)
    return model, CPQOptimizers.build(model, cfg), batch


def _pair_seconds_per_step(
    cfg: CPQConfig, amp: bool, steps: int, repeats: int, seed: int = 0
) -> tuple[float, float]:
    """Seconds per update for m = 1 and m = 10, timed alternately (min over repeats), so a
    burst of foreign load on the shared machine hits both sides alike."""
    runs = []
    for m in (1, 10):
        model, opt, batch = _setup(m, cfg, seed)
        gen = torch.Generator().manual_seed(seed)
        cpq_step(model, opt, batch, gen, cfg, amp)  # warm-up (allocator, oneDNN kernels)
        runs.append((model, opt, batch, gen))
    best = [float("inf"), float("inf")]
    for _ in range(repeats):
        for i, (model, opt, batch, gen) in enumerate(runs):
            start = time.perf_counter()
            for _ in range(steps):
                cpq_step(model, opt, batch, gen, cfg, amp)
            best[i] = min(best[i], (time.perf_counter() - start) / steps)
    return best[0], best[1]


def _paths_from(node: int) -> list[tuple[float, float]]:
    """(return, cost) of every path from `node` to the toy's goal (tiny DAG: enumerate)."""
    from cqdt.data.toy import GOAL, toy_graph

    g = toy_graph()
    if node == GOAL:
        return [(0.0, 0.0)]
    out = []
    for k in range(int(g.degree[node])):
        for r, c in _paths_from(int(g.succ[node, k])):
            out.append((r + float(g.reward[node, k]), c + float(g.cost[node, k])))
    return out


def toy_relabel_study(steps: int, seed: int = 0, penalty: str = "paper") -> dict[str, object]:
    """Literal vs horizon units on the toy CMDP: how many steps Algorithm 2 relabels, and
    whether each relabeled (RTG, CTG) is achievable from its state (CTG ≥ the least cost of
    any path reaching that RTG)."""
    import tempfile

    import numpy as np

    import cqdt
    from cqdt.critics import CriticBank, train_cpq
    from cqdt.data.toy import N_NODES, generate_toy_dataset, toy_task_spec

    data = generate_toy_dataset(300, seed=seed)
    spec = toy_task_spec()
    node = data["observations"][:, :N_NODES].argmax(1)
    paths = {v: np.array(_paths_from(int(v))) for v in np.unique(node)}
    out: dict[str, object] = {
        "kappas": list(spec.cpq_kappas),
        "update_steps": steps,
        "penalty": penalty,
    }
    for bootstrap in (True, False):
        cfg = dataclasses.replace(
            CPQConfig.preset("cpu-small"),
            actor_hidden=(64, 64),
            critic_hidden=(64, 64),
            vae_hidden=64,
            vae_steps=500,
            update_steps=steps,
            bootstrap_timeouts=bootstrap,
            penalty=penalty,
        )
        with tempfile.TemporaryDirectory() as tmp:
            train_cpq(
                data,
                spec.cpq_kappas,
                cfg,
                tmp,
                episode_len=spec.episode_len,
                seed=seed,
                device="cpu",
                quiet=True,
            )
            bank = CriticBank.load(tmp)
            for units in ("literal", "horizon"):
                q_r, q_c = bank.evaluate(data, units=units)
                rel = cqdt.relabel_dataset(data, q_r, q_c, mode="joint", pf_method="none")
                changed = achievable = cost_ok = traj = 0
                for j in np.flatnonzero(rel.kind == 1):
                    rtg, ctg = rel.labels(int(j))
                    lo = int(rel.offsets[rel.source[j]])
                    orig_r, orig_c = (
                        rel.rtg_labels[lo : lo + len(rtg)],
                        rel.ctg_labels[lo : lo + len(rtg)],
                    )
                    diff = (np.abs(rtg - orig_r) > 1e-4) | (np.abs(ctg - orig_c) > 1e-4)
                    traj += bool(diff.any())
                    for t in np.flatnonzero(diff):
                        p = paths[int(node[lo + t])]
                        reach = p[p[:, 0] >= rtg[t] - 1e-4]
                        achievable += bool(len(reach))
                        cost_ok += bool(len(reach)) and bool(ctg[t] >= reach[:, 1].min() - 1e-4)
                        changed += 1
                key = f"bootstrap_timeouts={bootstrap}/{units}"
                out[key] = {
                    "relabeled_trajectories": traj,
                    "relabeled_steps": changed,
                    "rtg_achievable_frac": round(achievable / max(changed, 1), 3),
                    "ctg_ge_true_min_cost_frac": round(cost_ok / max(changed, 1), 3),
                    "stats": {k: v for k, v in rel.stats.items() if isinstance(v, int | float)},
                }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--steps", type=int, default=2, help="timed updates per repeat")
    parser.add_argument("--repeats", type=int, default=3, help="alternating timing repeats")
    parser.add_argument("--quick", action="store_true", help="batch 512 only")
    parser.add_argument(
        "--toy-relabel",
        type=int,
        default=0,
        metavar="STEPS",
        help="instead: literal vs horizon units on the toy task (CPQ steps)",
    )
    parser.add_argument(
        "--penalty", choices=("paper", "osrl"), default="paper", help="CPQ penalty of the toy study"
    )
    parser.add_argument(
        "--glibc-defaults",
        action="store_true",
        help="time under glibc's allocator defaults instead of keep_freed_memory (as training)",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    keep_freed_memory(not args.glibc_defaults)
    if args.toy_relabel:
        print(json.dumps(toy_relabel_study(args.toy_relabel, penalty=args.penalty), indent=2))
        return
    amps = ["off", "bf16"] if cpu_supports_bf16() else ["off"]
    batches = [512] if args.quick else [512, 2048]
    results: dict[str, float] = {}
    cases = [("paper", CPQConfig.preset("paper"), b) for b in batches]
    small = CPQConfig.preset("cpu-small")
    cases.append(("cpu-small", small, small.batch_size))
    for name, base, batch in cases:
        cfg = dataclasses.replace(base, batch_size=batch)
        for amp in amps:
            key = f"{name}/{amp}/b{batch}"
            t1, t10 = _pair_seconds_per_step(cfg, amp == "bf16", args.steps, args.repeats)
            results[f"steps_per_s[{key}/m1]"] = round(1 / t1, 3)
            results[f"steps_per_s[{key}/m10]"] = round(1 / t10, 3)
            results[f"s_per_step[{key}/m1]"] = round(t1, 4)
            results[f"vectorised_vs_sequential[{key}]"] = round(10 * t1 / t10, 3)
            results[f"m10_cost_in_m1_runs[{key}]"] = round(t10 / t1, 3)
    out = {
        "torch": torch.__version__,
        "threads": args.threads,
        "cpu_bf16": cpu_supports_bf16(),
        "machine": platform.processor() or platform.machine(),
        "steps": args.steps,
        "repeats": args.repeats,
        "osrl_anchor_s_per_update": {"b512": 0.07, "b2048": 0.25},
        **results,
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
