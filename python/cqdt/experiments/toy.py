"""The toy stitching experiment (the paper's Figure 1 on a CMDP with an exact answer).

One run = one algorithm (CQDT, CDT or QDT) and one seed at preset `toy`, rolled out once,
deterministically, at (R*, κ) = (20, 10). Besides the (return, cost) it records what a
failure needs to be traced to a step of the pipeline: the path taken, the critics' values
at the start of the optimal path, κ selection, what the relabel changed, and the labels
that the training data holds for the optimal path's second edge. The stitching test and
`benchmarks/toy_stitching.py` run the same function; the quickstart's toy part uses the
same budget (`TOY_STEPS`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from cqdt.data.toy import (
    KAPPA,
    SHORTCUT_EDGE,
    START,
    generate_toy_dataset,
    make_toy_env,
    optimal_safe_path,
    optimal_safe_return,
    reward_only_optimum,
    toy_task_spec,
)

#: CDT updates per run in the stitching test and the quickstart.
TOY_STEPS = 1000


def toy_critics(seed: int, out: Path, *, quiet: bool = True) -> Path:
    """Train (or resume) the toy's CPQ critic bank (κ = 10, 60) with `seed` into `out`."""
    from cqdt.critics import train_cpq
    from cqdt.pipeline import cpq_config

    task = toy_task_spec()
    return Path(
        train_cpq(
            generate_toy_dataset(),
            task.cpq_kappas,
            cpq_config("toy"),
            out,
            episode_len=task.episode_len,
            seed=seed,
            device="cpu",
            quiet=quiet,
        )
    )


def toy_run(
    algo: str,
    seed: int,
    *,
    steps: int = TOY_STEPS,
    out: Path,
    critics_dir: str | Path = "",
) -> dict[str, Any]:
    """Train `algo` with `seed` on the toy data and roll it out at (R*, κ); a JSON-able row."""
    from cqdt.presets import preset
    from cqdt.train import load_policy, train

    cfg = preset(
        "toy",
        task="toy",
        algo=algo,
        seed=seed,
        update_steps=steps,
        device="cpu",
        out=str(out / f"{algo}{seed}"),
        critics_dir=str(critics_dir) if algo != "cdt" else "",
    )
    run = train(cfg, quiet=True, final_eval=False)
    model, _ = load_policy(run)
    path = greedy_path(model, optimal_safe_return(KAPPA), KAPPA)
    stats = json.loads((run / "relabel_stats.json").read_text())
    row: dict[str, Any] = {
        "algo": algo,
        "seed": seed,
        "return": path["return"],
        "cost": path["cost"],
        "path": path["nodes"],
        "relabeled_trajectories": stats.get("relabeled_trajectories", 0),
        "relabeled_steps": stats.get("relabeled_steps", 0),
        "kappa_histogram": stats.get("kappa_histogram"),
    }
    if algo == "cqdt":
        row["stitched_labels"] = stitched_labels(run, cfg)
    if algo == "qdt-cpq":  # no cost input: also ask for the most its data promises (25)
        top = greedy_path(model, reward_only_optimum().ret, KAPPA)
        row.update(top_return=top["return"], top_cost=top["cost"], top_path=top["nodes"])
    if algo != "cdt":
        row["critics_at_start"] = critics_on_optimal_path(Path(critics_dir))
    return row


def greedy_path(model: Any, target_return: float, target_cost: float) -> dict[str, Any]:
    """One deterministic episode at the target: return, cost and the nodes visited."""
    import torch

    from cqdt.evaluate import env_factory, rollout

    task = toy_task_spec()
    env = make_toy_env(0)
    nodes = [START]
    step = env.step

    def recording_step(action: Any) -> Any:
        result = step(action)
        nodes.append(int(result[4]["node"]))
        return result

    env.step = recording_step  # type: ignore[method-assign]
    with torch.no_grad():
        eps = rollout(
            model,
            env_factory(task),
            target_return,
            target_cost,
            episodes=1,
            episode_len=task.episode_len,
            envs=[env],
        )
    return {"return": float(eps.returns[0]), "cost": float(eps.costs[0]), "nodes": nodes}


def critics_on_optimal_path(critics_dir: Path) -> dict[str, Any]:
    """Mean (Q_r, Q_c) per κ over the dataset rows that take the optimal path's first edge,
    next to the true cost-to-go and return-to-go of finishing on the optimal path."""
    from cqdt.critics import CriticBank

    data = generate_toy_dataset()
    bank = CriticBank.load(critics_dir)
    q_r, q_c = bank.evaluate(data)
    opt = optimal_safe_path(KAPPA)
    first = _rows_taking(data, START, opt.nodes[1])
    return {
        "kappas": [float(k) for k in bank.kappas],
        "q_r": [round(float(v), 2) for v in q_r[:, first].mean(axis=1)],
        "q_c": [round(float(v), 2) for v in q_c[:, first].mean(axis=1)],
        "optimal_rtg": opt.ret,
        "optimal_ctg": opt.cost,
    }


def _rows_taking(data: dict[str, np.ndarray], node: int, nxt: int) -> np.ndarray:
    """Rows whose state is `node` and whose next state is `nxt` (within a trajectory)."""
    return np.flatnonzero(
        (data["observations"][:, node] == 1.0) & (data["next_observations"][:, nxt] == 1.0)
    )


def stitched_labels(run: Path, cfg: Any) -> dict[str, Any]:
    """What the relabel wrote for the optimal path's second edge (b1 → c2): the number of
    relabeled trajectories that take it with labels within 1.5 of the true (16, 8), out
    of the relabeled trajectories that take it at all. Rebuilt from the run's config."""
    from cqdt.pipeline import prepare
    from cqdt.relabeled import KIND_RELABELED

    rel = prepare(cfg, run, quiet=True).relabeled
    opt = optimal_safe_path(KAPPA)
    b1, c2 = opt.nodes[1], opt.nodes[2]
    want_r, want_c = opt.ret - SHORTCUT_EDGE[0], opt.cost - SHORTCUT_EDGE[1]  # after S → b1
    close = total = 0
    for j in np.flatnonzero(rel.kind == KIND_RELABELED):
        start = int(rel.offsets[rel.source[j]])
        obs = rel.observations[start : start + 3]
        if len(obs) < 3 or obs[1, b1] != 1.0 or obs[2, c2] != 1.0:
            continue
        r, c = rel.labels(int(j))
        total += 1
        close += int(abs(r[1] - want_r) <= 1.5 and abs(c[1] - want_c) <= 1.5)
    return {"close": close, "total": total, "target": [want_r, want_c]}
