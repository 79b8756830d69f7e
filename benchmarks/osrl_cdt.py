"""OSRL's own CDT against cqdt's, at the same budget on the same DSRL file (issue 14.1).

The faithfulness check for CDT as a whole: data pipeline, model, loss, optimiser and
rollout. For each seed this trains

* **ours**: `cqdt.train` with `--algo cdt` and the given preset (plus `--set` overrides);
* **OSRL's**: its `SequenceDataset`, `CDT` and `CDTTrainer`, imported from a checkout, with
  the task's OSRL config (`examples/configs/cdt_configs.py`) and the same budget and
  hyper-parameters as ours (width, depth, heads, context, dropouts, batch, updates, lr,
  warm-up, clipping, token scales, cost transform), a plain `DataLoader` without workers;

OSRL has neither a learning-rate schedule after its warm-up nor cqdt's balanced trajectory
weights; where the config asks for them, its trainer gets cqdt's schedule and its sampler
cqdt's weights over its own trajectory list, so the two sides still train the same recipe.

Then it rolls each out `--episodes` times per κ at the same (R*, κ) targets in the same
bullet env (OSRL's policy through its own `CDTTrainer.evaluate`, with dsrl's reward-scale
wrapper as OSRL's script builds it) and prints JSON: per seed and κ the episode return and
cost, the normalized figures, and per side their mean ± std over seeds.

    OSRL_SRC=/path/to/OSRL python benchmarks/osrl_cdt.py --task CarCircle \\
        --dataset data/CarCircle.hdf5 --preset cpu-small --seeds 0 1 --out runs/osrl-cdt \\
        [--set lr=3e-4 --set update_steps=12000 ...]

Needs OSRL's own dependencies for these modules: scipy and dsrl (`pip install scipy
dsrl`); fsrl's logger is stubbed when absent. Nothing from OSRL is copied into cqdt.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import importlib.util
import json
import os
import random
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from osrl_baselines import load_osrl

from cqdt.data.dsrl import load_dsrl
from cqdt.data.tasks import get_task, make_env, normalized_cost, normalized_reward
from cqdt.presets import preset
from cqdt.sampler import OSRL_COST_OFFSET, named_weights
from cqdt.train import evaluation_targets
from cqdt.train_loop import lr_factor


def _osrl_task_config(root: Path, env_id: str) -> Any:
    """OSRL's CDT config dataclass instance for the task (by its Offline* id)."""
    spec = importlib.util.spec_from_file_location(
        "osrl_cdt_configs", root / "examples/configs/cdt_configs.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.CDT_DEFAULT_CONFIG[env_id.replace("Safety", "Offline")]()


def _seed(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def train_osrl(
    root: Path, cfg: Any, data: dict[str, np.ndarray], targets: list[tuple[float, float]]
) -> list[dict[str, float]]:
    """OSRL's CDT on `data` at `cfg`'s budget; (return, cost) per (R*, κ) target."""
    from dsrl.offline_env import OfflineEnvWrapper, wrap_env
    from torch.utils.data import DataLoader

    mods = load_osrl(root, ("common.net", "common.dataset", "algorithms.cdt"))
    task = get_task(cfg.task)
    oc = _osrl_task_config(root, task.env_id)
    _seed(cfg.seed)
    env = OfflineEnvWrapper(wrap_env(make_env(task), reward_scale=cfg.model.reward_scale))
    act_space = env.action_space
    model = mods["cdt"].CDT(
        state_dim=task.obs_dim,
        action_dim=task.act_dim,
        max_action=float(act_space.high[0]),
        embedding_dim=cfg.model.embedding_dim,
        seq_len=cfg.model.seq_len,
        episode_len=task.episode_len,
        num_layers=cfg.model.num_layers,
        num_heads=cfg.model.num_heads,
        attention_dropout=cfg.model.attention_dropout,
        residual_dropout=cfg.model.residual_dropout,
        embedding_dropout=cfg.model.embedding_dropout,
        time_emb=oc.time_emb,
        use_rew=oc.use_rew,
        use_cost=oc.use_cost,
        cost_transform=cfg.model.cost_transform,
        add_cost_feat=oc.add_cost_feat,
        mul_cost_feat=oc.mul_cost_feat,
        cat_cost_feat=oc.cat_cost_feat,
        action_head_layers=cfg.model.action_head_layers,
        cost_prefix=oc.cost_prefix,
        stochastic=oc.stochastic,
        init_temperature=cfg.optim.init_temperature,
        target_entropy=-task.act_dim,
    )
    trainer = mods["cdt"].CDTTrainer(
        model,
        env,
        learning_rate=cfg.optim.lr,
        weight_decay=cfg.optim.weight_decay,
        betas=oc.betas,
        clip_grad=cfg.optim.clip_grad,
        lr_warmup_steps=cfg.optim.warmup_steps,
        reward_scale=cfg.model.reward_scale,
        cost_scale=cfg.model.cost_scale,
        loss_cost_weight=cfg.optim.loss_cost_weight,
        loss_state_weight=oc.loss_state_weight,
        cost_reverse=oc.cost_reverse,
        no_entropy=oc.no_entropy,
        device="cpu",
    )
    weights = cfg.optim.sample_weights
    osrl_native = weights in ("cost_linear", "cost_inverse")  # OSRL's own cost_sample forms
    offset = OSRL_COST_OFFSET if weights == "cost_linear" else None
    dataset = mods["dataset"].SequenceDataset(
        data,
        seq_len=cfg.model.seq_len,
        reward_scale=cfg.model.reward_scale,
        cost_scale=cfg.model.cost_scale,
        deg=task.pf_deg,
        pf_sample=oc.pf_sample,
        max_rew_decrease=task.pf_max_rew_decrease,
        beta=oc.beta,
        augment_percent=oc.augment_percent if cfg.relabel.pf else 0.0,
        cost_reverse=oc.cost_reverse,
        max_reward=task.pf_max_reward,
        min_reward=task.pf_min_reward,
        pf_only=oc.pf_only,
        rmin=oc.rmin,
        cost_bins=oc.cost_bins,
        npb=oc.npb,
        cost_sample=osrl_native,
        cost_transform=(lambda x: offset - x) if offset else (lambda x: 1 / (x + 10)),
        start_sampling=oc.start_sampling,
        prob=oc.prob,
        random_aug=oc.random_aug,
        aug_rmin=oc.aug_rmin,
        aug_rmax=oc.aug_rmax,
        aug_cmin=oc.aug_cmin,
        aug_cmax=oc.aug_cmax,
        cgap=oc.cgap,
        rstd=oc.rstd,
        cstd=oc.cstd,
    )
    if not osrl_native and weights != "none":
        # cqdt's own weights (a deviation OSRL lacks), over OSRL's trajectory list, originals
        # and augmented alike, as cqdt weights its table.
        c0 = np.array([traj["cost_returns"][0] for traj in dataset.dataset])
        w = named_weights(c0, weights)
        dataset.sample_prob = w / w.sum()
    if cfg.optim.lr_schedule != "constant":
        # OSRL has only its warmup; give its optimiser cqdt's schedule (the same warmup).
        trainer.scheduler = torch.optim.lr_scheduler.LambdaLR(trainer.optim, lr_factor(cfg))
    batches = iter(DataLoader(dataset, batch_size=cfg.optim.batch_size, num_workers=0))
    for _ in range(cfg.optim.update_steps):
        states, actions, returns, ctg, steps, mask, episode_cost, costs = next(batches)
        trainer.train_one_step(states, actions, returns, ctg, steps, mask, episode_cost, costs)
    out = []
    for r_star, kappa in targets:
        ret, cost, _ = trainer.evaluate(
            cfg.eval.eval_episodes, r_star * cfg.model.reward_scale, kappa * cfg.model.cost_scale
        )
        # OSRL's evaluate divides the raw episode cost by cost_scale (right only at 1)
        cost *= cfg.model.cost_scale
        out.append({"target_return": r_star, "kappa": kappa, "reward": ret, "cost": cost})
    return out


def train_ours(cfg: Any) -> list[dict[str, float]]:
    """cqdt's CDT run of `cfg`; (return, cost) per target from its eval.json."""
    from cqdt.train import train

    run = train(cfg, quiet=True)
    results = json.loads((Path(run) / "eval.json").read_text())["results"]
    return [
        {
            "target_return": r["target_return"],
            "kappa": r["kappa"],
            "reward": r["reward"],
            "cost": r["cost"],
        }
        for r in results
    ]


def _normalize(task_name: str, rows: list[dict[str, float]]) -> dict[str, float]:
    """Mean normalized reward and cost / κ over the targets of one run."""
    task = get_task(task_name)
    nr = [normalized_reward(task, r["reward"]) for r in rows]
    nc = [normalized_cost(r["cost"], r["kappa"]) for r in rows]
    return {"norm_reward": float(np.mean(nr)), "norm_cost": float(np.mean(nc))}


def _parse_set(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        key, _, value = item.partition("=")
        try:
            out[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[key] = value
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description="OSRL's CDT against cqdt's, same budget")
    parser.add_argument("--osrl", type=Path, default=None, help="OSRL checkout ($OSRL_SRC)")
    parser.add_argument("--task", default="CarCircle")
    parser.add_argument("--dataset", required=True, help="DSRL-format HDF5 file")
    parser.add_argument("--preset", default="cpu-small")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--episodes", type=int, default=10, help="episodes per κ")
    parser.add_argument("--set", action="append", default=[], help="TrainConfig field=value")
    parser.add_argument("--out", type=Path, required=True, help="folder for our runs")
    args = parser.parse_args()
    root = args.osrl or Path(os.environ.get("OSRL_SRC", ""))
    if not (root / "osrl/algorithms/cdt.py").exists():
        raise SystemExit("give an OSRL checkout with --osrl or $OSRL_SRC")
    torch.set_num_threads(1)
    data = load_dsrl(args.dataset)
    task = get_task(args.task)
    overrides = _parse_set(args.set)
    report: dict[str, Any] = {"task": args.task, "preset": args.preset, "set": overrides}
    per_side: dict[str, list[dict[str, float]]] = {"ours": [], "osrl": []}
    for seed in args.seeds:
        cfg = preset(
            args.preset,
            task=args.task,
            dataset=str(args.dataset),
            algo="cdt",
            seed=seed,
            out=str(args.out / f"ours-s{seed}"),
            eval_episodes=args.episodes,
            num_threads=1,
            **overrides,
        )
        targets = evaluation_targets(cfg, task)
        t0 = time.perf_counter()
        ours = train_ours(cfg)
        t1 = time.perf_counter()
        with contextlib.redirect_stdout(sys.stderr):  # OSRL prints progress; stdout is JSON
            osrl = train_osrl(root, cfg, data, targets)
        t2 = time.perf_counter()
        for side, rows, secs in (("ours", ours, t1 - t0), ("osrl", osrl, t2 - t1)):
            summary = {**_normalize(args.task, rows), "seconds": round(secs, 1)}
            report[f"{side}-s{seed}"] = {"targets": rows, **summary}
            per_side[side].append(summary)
        print(json.dumps({f"s{seed}": {s: report[f"{s}-s{seed}"] for s in per_side}}), flush=True)
    for side, runs in per_side.items():
        for key in ("norm_reward", "norm_cost"):
            values = [r[key] for r in runs]
            spread = statistics.stdev(values) if len(values) > 1 else 0.0
            report[f"{side}_{key}"] = [round(float(np.mean(values)), 4), round(spread, 4)]
    print(json.dumps(report, indent=1), flush=True)


if __name__ == "__main__":
    main()
