"""Benchmark the Rust data path against the patterns it replaces, in one process.

Prints JSON. For N steps of synthetic AntRun-shaped data (obs 33, act 8, trajectories of
200 steps, binary costs), it times:
  split: episode offsets + RTG + CTG + joint relabel (cqdt) with one critic row (and, for
    reference, with 10 rows, where κ selection has a real choice and needs C_0) vs
    (a) a per-step Python pipeline in the style of OSRL's `process_sequence_dataset`
        (list appends per step, Python reverse cumsums, a Python Algorithm 2 loop), run on a
        slice of `--python-steps` steps and scaled linearly to N (reported as such), and
    (b) `np.copyto` of the same number of bytes the Rust path reads and writes;
  sample: one B x K batch from `SequenceSampler` vs
    (c) OSRL-style per-window Python slicing (`np.random.choice` with p, slicing, padding)
        plus `torch.utils.data.default_collate`, and
    (d) a NumPy fancy-index gather of the same rows (states, actions, rewards, costs, RTG, CTG).
Times are the minimum over `--repeat` runs (the machines are noisy).

    python benchmarks/bench_relabel.py --steps 1000000 10000000
"""

from __future__ import annotations

import argparse
import json
import random
import time
from collections.abc import Callable
from typing import Any

import numpy as np

import cqdt
from cqdt import _relabel


def best_time(fn: Callable[[], Any], repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def synthetic(n: int, traj_len: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    n = (n // traj_len) * traj_len
    timeouts = np.zeros(n, bool)
    timeouts[traj_len - 1 :: traj_len] = True
    u = np.repeat(rng.random(n // traj_len), traj_len)
    return {
        "observations": rng.standard_normal((n, 33), dtype=np.float32),
        "actions": rng.uniform(-1, 1, (n, 8)).astype(np.float32),
        "rewards": (np.sqrt(u) * 4 + rng.normal(0, 0.1, n)).astype(np.float32),
        "costs": (rng.random(n) < 0.35 * u).astype(np.float32),
        "terminals": np.zeros(n, bool),
        "timeouts": timeouts,
    }


def python_pipeline(d: dict[str, np.ndarray], q_r: np.ndarray, q_c: np.ndarray, n: int) -> int:
    """OSRL-style per-step Python: split into trajectory dicts, cumsums, Algorithm 2."""
    trajs = []
    buf: dict[str, list[Any]] = {"obs": [], "act": [], "rew": [], "cost": [], "qr": [], "qc": []}
    for i in range(n):
        buf["obs"].append(d["observations"][i])
        buf["act"].append(d["actions"][i])
        buf["rew"].append(d["rewards"][i])
        buf["cost"].append(d["costs"][i])
        buf["qr"].append(q_r[i])
        buf["qc"].append(q_c[i])
        if d["terminals"][i] or d["timeouts"][i]:
            t = {k: np.array(v, dtype=np.float32) for k, v in buf.items()}
            for src, dst in (("rew", "ret"), ("cost", "cret")):
                x = t[src]
                out = np.zeros_like(x)
                out[-1] = x[-1]
                for j in reversed(range(len(x) - 1)):
                    out[j] = x[j] + out[j + 1]
                t[dst] = out
            length = len(t["rew"])
            rr, cc = np.zeros(length, np.float32), np.zeros(length, np.float32)
            nr = nc = np.float32(0)
            for j in range(length, 0, -1):
                rr[j - 1], cc[j - 1] = t["rew"][j - 1] + nr, t["cost"][j - 1] + nc
                if j < length and t["qc"][j] <= nc and t["qr"][j] >= nr:
                    rr[j - 1], cc[j - 1] = (
                        t["rew"][j - 1] + t["qr"][j],
                        t["cost"][j - 1] + t["qc"][j],
                    )
                nr, nc = rr[j - 1], cc[j - 1]
            t["rtg"], t["ctg"] = rr, cc
            trajs.append(t)
            buf = {k: [] for k in buf}
    return len(trajs)


def rust_split_relabel(d: dict[str, np.ndarray], q_r: np.ndarray, q_c: np.ndarray) -> None:
    """The core of `relabel_dataset`: offsets, then RTG, CTG, κ selection and Algorithm 2."""
    off, _ = _relabel.episode_offsets(d["terminals"], d["timeouts"], False)
    _relabel.label_trajectories(d["rewards"], d["costs"], q_r, q_c, off, "joint")


def osrl_batch(trajs: list[dict[str, np.ndarray]], p: np.ndarray, batch: int, k: int) -> Any:
    import torch.utils.data

    samples = []
    for _ in range(batch):
        i = np.random.choice(len(trajs), p=p)
        t = trajs[i]
        length = len(t["rewards"])
        s = random.randint(0, length - 1)
        sl = slice(s, s + k)
        states, actions = t["observations"][sl], t["actions"][sl]
        returns, cost_returns, costs = t["returns"][sl], t["cost_returns"][sl], t["costs"][sl]
        n = states.shape[0]
        mask = np.hstack([np.ones(n), np.zeros(k - n)])
        if n < k:
            pad = k - n
            states = np.pad(states, ((0, pad), (0, 0)))
            actions = np.pad(actions, ((0, pad), (0, 0)))
            returns, cost_returns = np.pad(returns, (0, pad)), np.pad(cost_returns, (0, pad))
            costs = np.pad(costs, (0, pad))
        ts = np.arange(s, s + k)
        samples.append((states, actions, returns, cost_returns, ts, mask, cost_returns[0], costs))
    return torch.utils.data.default_collate(samples)


def bench(n_steps: int, args: argparse.Namespace) -> dict[str, Any]:
    d = synthetic(n_steps, 200, seed=0)
    n = d["rewards"].shape[0]
    off = cqdt.episode_offsets(d["terminals"], d["timeouts"])
    rtg = cqdt.returns_to_go(d["rewards"], off)
    ctg = cqdt.returns_to_go(d["costs"], off)
    rng = np.random.default_rng(1)
    q_r = (rtg + rng.normal(0, 2, n)).astype(np.float32)
    q_c = (ctg + rng.normal(0, 2, n)).astype(np.float32)
    q_r2, q_c2 = q_r[None, :], q_c[None, :]
    t_rust = best_time(lambda: rust_split_relabel(d, q_r2, q_c2), args.repeat)
    # With one critic, κ selection has nothing to choose and the C_0 pass is skipped; the
    # paper's m = 10 critics (rows shifted so the choice is real) pay for it.
    shifts = np.linspace(-5, 5, 10, dtype=np.float32)[:, None]
    q_r10, q_c10 = q_r[None, :] + shifts, q_c[None, :] - shifts
    t_rust10 = best_time(lambda: rust_split_relabel(d, q_r10, q_c10), args.repeat)
    t_full = best_time(
        lambda: cqdt.relabel_dataset(d, q_r2, q_c2, pf_method="paper", seed=0), args.repeat
    )
    m = min(args.python_steps, n)
    t_py_slice = best_time(lambda: python_pipeline(d, q_r, q_c, m), 1)
    t_py = t_py_slice * n / m
    # Bytes the path must move at least: 2 flag arrays + rewards, costs, q_r, q_c read (offsets
    # pass reads the flags, the label pass the four value arrays) + 4 label arrays written.
    nbytes = n * (2 + 4 * 4 + 4 * 4)
    src = np.ones(nbytes, np.uint8)
    dst = np.empty_like(src)
    t_copy = best_time(lambda: np.copyto(dst, src), args.repeat)

    data = cqdt.relabel_dataset(d, mode="none", pf_method="none")
    sampler = cqdt.SequenceSampler(data, args.k, seed=0, weights="cost_linear", window="osrl")
    t_sample = best_time(lambda: sampler.sample(args.batch), args.repeat * 3)
    buffers = sampler.buffers(args.batch)
    t_sample_into = best_time(lambda: sampler.sample(args.batch, out=buffers), args.repeat * 3)
    # (d) NumPy gather of the same number of rows.
    idx = np.minimum(
        (rng.integers(0, len(off) - 1, args.batch) * 200)[:, None]
        + rng.integers(0, 200, args.batch)[:, None]
        + np.arange(args.k)[None, :],
        n - 1,
    )

    def numpy_gather() -> None:
        for arr in (d["observations"], d["actions"], d["rewards"], d["costs"], rtg, ctg):
            arr[idx]

    t_numpy = best_time(numpy_gather, args.repeat * 3)
    # (c) OSRL per-window slicing + collation, over a trajectory-dict view of the data.
    n_osrl = min(len(off) - 1, args.osrl_trajectories)
    trajs = [
        {
            "observations": d["observations"][a:b],
            "actions": d["actions"][a:b],
            "rewards": d["rewards"][a:b],
            "costs": d["costs"][a:b],
            "returns": rtg[a:b],
            "cost_returns": ctg[a:b],
        }
        for a, b in zip(off[:n_osrl], off[1 : n_osrl + 1], strict=True)
    ]
    w = np.maximum(0.0, 70.0 - np.array([t["cost_returns"][0] for t in trajs]))
    p = w / w.sum()
    t_osrl = best_time(lambda: osrl_batch(trajs, p, args.batch, args.k), max(1, args.repeat // 2))
    return {
        "steps": n,
        "trajectories": len(off) - 1,
        "split_relabel_s": t_rust,
        "split_relabel_10_critics_s": t_rust10,
        "relabel_dataset_full_s": t_full,
        "python_per_step_s_scaled": t_py,
        "python_slice_steps": m,
        "speedup_vs_python": t_py / t_rust,
        "numpy_copy_same_bytes_s": t_copy,
        "bandwidth_fraction_of_copy": t_copy / t_rust,
        "sample_batch_s": t_sample,
        "osrl_batch_s": t_osrl,
        "osrl_trajectories_used": n_osrl,
        "speedup_vs_osrl_batch": t_osrl / t_sample,
        "numpy_gather_s": t_numpy,
        "sample_vs_numpy_gather": t_sample / t_numpy,
        "sample_into_buffers_s": t_sample_into,
        "sample_into_vs_numpy_gather": t_sample_into / t_numpy,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, nargs="+", default=[1_000_000, 10_000_000])
    parser.add_argument("--python-steps", type=int, default=100_000)
    parser.add_argument("--osrl-trajectories", type=int, default=10**9, help="cap (default: all)")
    parser.add_argument("--batch", type=int, default=2048)
    parser.add_argument("--k", type=int, default=10)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    from cqdt.runtime import default_num_threads

    results = {
        "threads": default_num_threads(),
        "batch": args.batch,
        "K": args.k,
        "runs": [bench(n, args) for n in args.steps],
    }
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
