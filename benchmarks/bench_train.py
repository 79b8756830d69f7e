"""CDT update speed: cqdt's training step against an OSRL-pattern step, same process; JSON out.

(a) cqdt: Rust `SequenceSampler` batch -> `torch.from_numpy`, explicit attention with the
    fused Rust dropout on CPU, bf16 autocast when the CPU has native bf16, optional
    `torch.compile`, fused AdamW, freed memory kept for reuse (`keep_freed_memory`).
(b) OSRL pattern: same architecture and sizes, fp32 eager, `nn.MultiheadAttention` with
    causal + key-padding masks, `torch.distributions.Normal`, per-sample Python window
    slicing (`np.random.choice(p)` + `random.randint`) collated by a `DataLoader`, AdamW,
    glibc's allocator defaults (as OSRL runs); and the same step with (a)'s allocator
    setting (`osrl_kept_memory`), to separate that setting from the rest.
(c) cqdt on the portable path (`cqdt_portable`): fp32, the Rust kernels' portable loops,
    rayon; what an AVX2-only CPU runs (`--no-portable` skips it). On such a CPU (a) is the
    same step, fp32 too.
Also: an fp32-eager vs fast-path loss curve on identical batches, and one 20-episode
CarCircle evaluation with batched envs vs one env at a time.

    python benchmarks/bench_train.py --threads 2 --steps 5 --curve-steps 300
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import random
import time
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, IterableDataset

import cqdt
from cqdt import _kernels
from cqdt.models.cdt import CDT
from cqdt.pipeline import packaged_dataset
from cqdt.presets import preset
from cqdt.runtime import (
    cpu_supports_bf16,
    keep_freed_memory,
    numeric_path,
    portable_kernels,
    share_openmp_team,
)
from cqdt.train_loop import CDTTrainer, batch_to_tensors

K = 10


class OsrlBlock(nn.Module):
    """OSRL's TransformerBlock: pre-LN, nn.MultiheadAttention, boolean causal mask."""

    def __init__(self, e: int, heads: int, seq: int) -> None:
        super().__init__()
        self.n1, self.n2 = nn.LayerNorm(e), nn.LayerNorm(e)
        self.drop = nn.Dropout(0.1)
        self.attn = nn.MultiheadAttention(e, heads, 0.1, batch_first=True)
        self.mlp = nn.Sequential(
            nn.Linear(e, 4 * e), nn.GELU(), nn.Linear(4 * e, e), nn.Dropout(0.1)
        )
        self.register_buffer("causal", ~torch.tril(torch.ones(seq, seq)).bool())

    def forward(self, x: torch.Tensor, pad: torch.Tensor) -> torch.Tensor:
        n = x.shape[1]
        h = self.n1(x)
        x = x + self.drop(
            self.attn(
                h, h, h, attn_mask=self.causal[:n, :n], key_padding_mask=pad, need_weights=False
            )[0]
        )
        return x + self.mlp(self.n2(x))


class OsrlCDT(nn.Module):
    """OSRL's CDT forward with default options (4 tokens per step, Normal action head)."""

    def __init__(self, sd: int, ad: int, T: int, e: int = 128, layers: int = 3) -> None:
        super().__init__()
        self.t = nn.Embedding(T + K, e)
        self.s, self.a = nn.Linear(sd, e), nn.Linear(ad, e)
        self.r, self.c = nn.Linear(1, e), nn.Linear(1, e)
        self.ln, self.drop = nn.LayerNorm(e), nn.Dropout(0.1)
        self.blocks = nn.ModuleList(OsrlBlock(e, 8, 4 * K) for _ in range(layers))
        self.out = nn.LayerNorm(e)
        self.mu, self.log_std = nn.Linear(e, ad), nn.Linear(e, ad)
        self.cost = nn.Linear(e, 2)
        self.state = nn.Linear(e, sd)

    def forward(self, s, a, r, c, t, mask):  # type: ignore[no-untyped-def]
        b, k = s.shape[:2]
        te = self.t(t)
        x = (
            torch.stack(
                [
                    self.r(r.unsqueeze(-1)) + te,
                    self.c((50 - c).unsqueeze(-1)) + te,
                    self.s(s) + te,
                    self.a(a) + te,
                ],
                1,
            )
            .permute(0, 2, 1, 3)
            .reshape(b, 4 * k, -1)
        )
        pad = ~(mask.bool()).repeat_interleave(4, 1)  # OSRL: stack + permute + reshape
        x = self.drop(self.ln(x))
        for blk in self.blocks:
            x = blk(x, pad)
        x = self.out(x).reshape(b, k, 4, -1).permute(0, 2, 1, 3)
        dist = torch.distributions.Normal(self.mu(x[:, 2]), self.log_std(x[:, 2]).exp())
        return dist, torch.log_softmax(self.cost(x[:, 3]), -1)


class OsrlWindows(IterableDataset):  # type: ignore[type-arg]
    """OSRL's SequenceDataset.__iter__: one Python window per yield."""

    def __init__(self, data: dict[str, np.ndarray], offsets: np.ndarray) -> None:
        self.trajs = []
        for lo, hi in zip(offsets[:-1], offsets[1:], strict=True):
            tr = {k: data[k][lo:hi] for k in ("observations", "actions", "rewards", "costs")}
            tr["returns"] = np.cumsum(tr["rewards"][::-1])[::-1].copy()
            tr["cost_returns"] = np.cumsum(tr["costs"][::-1])[::-1].copy()
            self.trajs.append(tr)
        c0 = np.array([t["cost_returns"][0] for t in self.trajs])
        p = np.maximum(70.0 - c0, 0.0)
        self.p = p / p.sum()

    def __iter__(self):  # type: ignore[no-untyped-def]
        while True:
            tr = self.trajs[np.random.choice(len(self.trajs), p=self.p)]
            s = random.randint(0, len(tr["rewards"]) - 1)
            sl = slice(s, s + K)
            st, ac = tr["observations"][sl], tr["actions"][sl]
            ret, cret, co = tr["returns"][sl] * 0.1, tr["cost_returns"][sl], tr["costs"][sl]
            n = st.shape[0]
            mask = np.hstack([np.ones(n), np.zeros(K - n)])
            if n < K:

                def pad(x: np.ndarray, n: int = n) -> np.ndarray:
                    return np.pad(x, [(0, K - n)] + [(0, 0)] * (x.ndim - 1))

                st, ac, ret, cret, co = map(pad, (st, ac, ret, cret, co))
            yield st, ac, ret, cret, np.arange(s, s + K), mask, co


def osrl_step(model, opt, log_t, t_opt, batch):  # type: ignore[no-untyped-def]
    st, ac, ret, cret, ts, mask, co = batch
    dist, cost_logp = model(st, ac, ret, cret, ts, mask)
    m = mask > 0
    ll = dist.log_prob(ac)[m].mean()
    ent = dist.entropy()[m].mean()
    loss = -(ll + log_t.exp().detach() * ent)
    loss = (
        loss
        + 0.02
        * (
            nn.functional.nll_loss(cost_logp.permute(0, 2, 1), co.long(), reduction="none") * mask
        ).mean()
    )
    opt.zero_grad()
    loss.backward()
    nn.utils.clip_grad_norm_(model.parameters(), 0.25)
    opt.step()
    t_opt.zero_grad()
    (log_t.exp() * (ent - (-2.0)).detach()).backward()
    t_opt.step()
    return float(loss.detach())


def _timed(fn: Any) -> tuple[Any, float]:
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def osrl_stepper(data, offsets, batch: int, kept_memory: bool = False):  # type: ignore[no-untyped-def]
    """A closure doing one OSRL-pattern update; returns (data seconds, model seconds).

    By default it runs under glibc's allocator defaults, as OSRL does; `kept_memory` gives
    it cqdt's `keep_freed_memory` setting instead (the setting is process-wide, so each
    stepper sets its own before every step).
    """
    torch.manual_seed(0)
    model = OsrlCDT(8, 2, 300)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, weight_decay=1e-4)
    log_t = torch.tensor(math.log(0.1), requires_grad=True)
    t_opt = torch.optim.Adam([log_t], lr=1e-4)
    it = iter(DataLoader(OsrlWindows(data, offsets), batch_size=batch, num_workers=0))

    def step() -> tuple[float, float]:
        keep_freed_memory(kept_memory)
        b, d = _timed(lambda: [x.float() if x.dtype == torch.float64 else x for x in next(it)])
        _, m = _timed(lambda: osrl_step(model, opt, log_t, t_opt, b))
        return d, m

    return step, {}


def cqdt_stepper(relabeled, batch: int, compile_: bool, portable: bool = False):  # type: ignore[no-untyped-def]
    """A closure doing one cqdt update; returns (data seconds, model seconds).

    `portable`: what `CQDT_KERNELS=portable` runs, i.e. fp32 (no bf16 autocast), the Rust
    kernels' portable loops and rayon in place of torch's OpenMP team. Those two settings
    are process-wide, so each stepper sets its own before every step. torch's own kernels
    stay at this process's ISA (run the script under `ATEN_CPU_CAPABILITY=avx2
    ONEDNN_MAX_CPU_ISA=AVX2` to match an AVX2-only CPU there too).
    """
    torch.manual_seed(0)
    cfg = preset("paper", batch_size=batch, compile=compile_, bf16="off" if portable else "auto")
    trainer = CDTTrainer(CDT(**cfg.model_kwargs(8, 2, 300)), cfg, torch.device("cpu"))
    sampler = cqdt.SequenceSampler(relabeled, K, seed=0, weights="cost_linear", window="osrl")

    def step() -> tuple[float, float]:
        keep_freed_memory(cfg.runtime.keep_freed_memory)
        _kernels.force_portable_kernels(portable or portable_kernels())
        share_openmp_team(not portable)  # (stays off under CQDT_KERNELS=portable)
        b, d = _timed(lambda: batch_to_tensors(sampler.sample(batch), torch.device("cpu")))
        _, m = _timed(lambda: float(trainer.step(b)["train/loss"]))
        return d, m

    return step, {"bf16": trainer.bf16, "compiled": compile_, "portable": portable}


def bench_interleaved(steppers: dict[str, Any], steps: int, warmup: int) -> dict[str, Any]:
    """Warm each stepper up, then alternate single steps between them and keep medians.

    Alternating step by step means a slow spell of this shared machine hits every
    configuration alike; medians drop the odd stall.
    """
    times: dict[str, list[tuple[float, float]]] = {name: [] for name in steppers}
    for step, _ in steppers.values():
        for _ in range(warmup):
            step()
    for _ in range(steps):
        for name, (step, _) in steppers.items():
            times[name].append(step())
    out: dict[str, Any] = {}
    for name, (_, info) in steppers.items():
        d = float(np.median([t[0] for t in times[name]]))
        m = float(np.median([t[1] for t in times[name]]))
        out[name] = {"data_s": d, "model_s": m, "steps_per_s": 1.0 / (d + m), **info}
    return out


def loss_curve(relabeled, steps: int, batch: int, compile_: bool) -> dict[str, Any]:  # type: ignore[no-untyped-def]
    """fp32 eager vs the fast path on the same batches and init; compare smoothed losses."""
    sampler = cqdt.SequenceSampler(relabeled, K, seed=1, weights="cost_linear", window="osrl")
    batches = [sampler.sample(batch) for _ in range(steps)]
    curves = {}
    for name, bf16, comp in (("fp32_eager", "off", False), ("fast", "auto", compile_)):
        torch.manual_seed(0)
        cfg = preset("paper", batch_size=batch, bf16=bf16, compile=comp)
        tr = CDTTrainer(CDT(**cfg.model_kwargs(8, 2, 300)), cfg, torch.device("cpu"))
        curves[name] = [
            float(tr.step(batch_to_tensors(b, torch.device("cpu")))["train/loss"]) for b in batches
        ]
    w = max(1, steps // 10)
    a, b = (np.convolve(curves[n], np.ones(w) / w, "valid") for n in ("fp32_eager", "fast"))
    return {
        "steps": steps,
        "batch": batch,
        "window": w,
        "fp32_first_last": [float(a[0]), float(a[-1])],
        "fast_first_last": [float(b[0]), float(b[-1])],
        "max_abs_diff_smoothed": float(np.abs(a - b).max()),
        "final_rel_diff": float(abs(a[-1] - b[-1]) / max(abs(a[-1]), 1e-8)),
    }


def bench_eval(episodes: int) -> dict[str, float]:
    from cqdt.data.tasks import get_task
    from cqdt.evaluate import env_factory, rollout

    task = get_task("CarCircle")
    torch.manual_seed(0)
    model = CDT(**preset("paper").model_kwargs(8, 2, 300)).eval()
    make = env_factory(task)
    out = {}
    for name, n in (("batched", episodes), ("one_at_a_time", 1)):
        ep, s = _timed(
            lambda n=n: rollout(
                model,
                make,
                500.0,
                20.0,
                episodes=episodes,
                episode_len=task.episode_len,
                num_envs=n,
            )
        )
        out[f"{name}_s"] = s
        out[f"{name}_mean_return"] = float(ep.returns.mean())
    out["speedup"] = out["one_at_a_time_s"] / out["batched_s"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument(
        "--steps", type=int, default=5, help="timed updates per configuration (median kept)"
    )
    ap.add_argument("--batches", type=int, nargs="*", default=[256, 2048], help="none: skip timing")
    ap.add_argument("--compile", action="store_true", help="also time torch.compile")
    ap.add_argument("--curve-steps", type=int, default=300)
    ap.add_argument("--curve-batch", type=int, default=64)
    ap.add_argument("--eval-episodes", type=int, default=20)
    ap.add_argument(
        "--no-portable", action="store_true", help="skip the portable (fp32, portable loops) step"
    )
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    data = cqdt.load_dsrl(packaged_dataset("carcircle_small.hdf5"))
    offsets = cqdt.episode_offsets(data["terminals"], data["timeouts"])
    relabeled = cqdt.relabel_dataset(data, None, None, mode="none", pf_method="none")
    res: dict[str, Any] = {
        "threads": args.threads,
        "cpu_bf16": cpu_supports_bf16(),
        "numeric_path": numeric_path(),
        "torch": torch.__version__,
        "n_steps_dataset": int(offsets[-1]),
    }
    for b in args.batches:
        steps = args.steps if b <= 512 else max(2, args.steps // 3)
        steppers = {
            "osrl": osrl_stepper(data, offsets, b),
            "osrl_kept_memory": osrl_stepper(data, offsets, b, kept_memory=True),
            "cqdt_eager": cqdt_stepper(relabeled, b, False),
        }
        if not args.no_portable:
            steppers["cqdt_portable"] = cqdt_stepper(relabeled, b, False, portable=True)
        if args.compile:
            steppers["cqdt_compiled"] = cqdt_stepper(relabeled, b, True)
        row = bench_interleaved(steppers, steps, warmup=3 if args.compile else 1)
        fast = [k for k in row if not k.startswith("osrl") and k != "cqdt_portable"]
        best = max(row[k]["steps_per_s"] for k in fast)
        row["speedup_vs_osrl"] = best / row["osrl"]["steps_per_s"]
        row["speedup_vs_osrl_kept_memory"] = best / row["osrl_kept_memory"]["steps_per_s"]
        if "cqdt_portable" in row:
            row["portable_speedup_vs_osrl"] = (
                row["cqdt_portable"]["steps_per_s"] / row["osrl"]["steps_per_s"]
            )
        row["steps_timed"] = steps
        res[f"batch_{b}"] = row
    if args.curve_steps:
        res["loss_curve"] = loss_curve(relabeled, args.curve_steps, args.curve_batch, args.compile)
    if args.eval_episodes:
        res["eval_carcircle"] = bench_eval(args.eval_episodes)
    print(json.dumps(res, indent=2, default=lambda o: dataclasses.asdict(o)))


if __name__ == "__main__":
    main()
