"""`cqdt critics report`: is a critic bank good enough to relabel with?

On a real task the only ground truth a critic has is its own policy's episodes, so per κ:
- CPQ's policy `bank.policy(i)` is rolled out in the env (return and cost, mean ± std),
  next to the critics' Q_r, Q_c at (s_0, π(s_0)) of those very episodes, and next to the
  returns of the data's trajectories that cost at most κ (a policy that stands still is
  cheap and easy to predict, and no policy to relabel toward);
and over the dataset, per unit convention (`horizon`, `literal`, `timed`; the policy rows
read horizon and literal only, as a rollout keeps no per-step costs):
- monotonicity of Q_c(s_0, a_0) in κ (the policy of a looser limit spends more, so its
  cost critic should not predict less);
- the share of negative Q_c (a cost critic below zero is wrong in sign);
- the κ-selection error |Q_c[κ*](s_0, a_0) − C_0| of Algorithm 2's choice;
- what Algorithm 2 relabels: trajectories, steps, and the mean RTG / CTG change per step,
  under the published rule and under each `ctg_floor` (a named deviation, docs/relabel.md).
The JSON and a calibration plot are written beside the run.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cqdt.critics.bank import CriticBank
from cqdt.critics.units import Units, horizon_factor, to_rtg_units
from cqdt.data.tasks import TaskSpec
from cqdt.io import atomic_write_text

if TYPE_CHECKING:
    from cqdt.relabel import CtgFloor

REPORT_JSON = "critics_report.json"
REPORT_PNG = "critics_calibration.png"
COST_TOLERANCE = 0.25  # |predicted − measured| / measured, the target of the relabel issue
RELABEL_TARGET = 0.10  # share of trajectories Algorithm 2 should change


def _mean_std(x: np.ndarray) -> tuple[float, float]:
    return float(np.mean(x)), float(np.std(x))


def policy_rows(
    bank: CriticBank, task: TaskSpec, *, episodes: int, seed: int, num_envs: int
) -> list[dict[str, Any]]:
    """Per κ: the CPQ policy's measured return and cost against Q_r, Q_c at its s_0."""
    from cqdt.evaluate import env_factory, rollout_policy

    make = env_factory(task)
    cfg = bank.config
    rows = []
    for i, kappa in enumerate(bank.kappas):
        policy = bank.policy(i)
        ep, starts = rollout_policy(
            policy,
            make,
            episodes=episodes,
            episode_len=task.episode_len,
            seed=seed,
            num_envs=num_envs,
        )
        q_r, q_c = bank.raw_q(starts, policy(starts))
        n = starts.shape[0]
        factor = horizon_factor(
            np.full(n, float(bank.episode_len)),
            np.zeros(n, bool),
            cfg.gamma,
            cfg.bootstrap_timeouts,
        )
        row: dict[str, Any] = {
            "kappa": kappa,
            "return": _mean_std(ep.returns),
            "cost": _mean_std(ep.costs),
        }
        for units in ("horizon", "literal"):
            u: Units = units
            pr = to_rtg_units(q_r[i : i + 1], scale=cfg.reward_scale, units=u, factor=factor)
            pc = to_rtg_units(q_c[i : i + 1], scale=cfg.cost_scale, units=u, factor=factor)
            measured = row["cost"][0]
            row[units] = {
                "q_r": float(pr.mean()),
                "q_c": float(pc.mean()),
                "cost_error": float((pc.mean() - measured) / max(abs(measured), 1.0)),
            }
        rows.append(row)
    return rows


def data_returns_within(
    dataset: Mapping[str, np.ndarray], kappas: Sequence[float]
) -> list[dict[str, Any]]:
    """Per κ: the episode returns of the data's trajectories that cost at most κ (how many,
    their mean and the best), the bar a policy worth relabeling toward should approach.
    A CPQ policy that stands still can meet the cost targets with a return far below it."""
    from cqdt.data.trajectories import trajectory_returns

    rewards, costs = trajectory_returns(dataset)
    rows = []
    for kappa in kappas:
        safe = rewards[costs <= kappa]
        rows.append(
            {
                "trajectories": int(safe.size),
                "mean": float(safe.mean()) if safe.size else None,
                "max": float(safe.max()) if safe.size else None,
            }
        )
    return rows


def dataset_rows(
    bank: CriticBank, dataset: Mapping[str, np.ndarray], units: Units, seed: int = 0
) -> dict[str, Any]:
    """Monotonicity, sign, κ-selection error and Algorithm 2's relabel, in `units`."""
    from cqdt.data.trajectories import Trajectories
    from cqdt.relabel import relabel_dataset, returns_to_go
    from cqdt.relabeled import KIND_RELABELED

    q_r, q_c = bank.evaluate(dataset, units=units)
    offsets = Trajectories.of(dataset).offsets
    starts = offsets[:-1]
    # The same float32 suffix sums the relabel's plain label rows hold, so an unchanged
    # step differs from its relabeled copy by exactly 0.
    ctg = returns_to_go(dataset["costs"], offsets).astype(np.float64)
    rtg = returns_to_go(dataset["rewards"], offsets).astype(np.float64)
    c0 = ctg[starts]
    order = np.argsort(bank.kappas)
    q0 = q_c[order][:, starts].astype(np.float64)  # [m, n_traj], κ ascending
    every = relabel_dataset(dataset, q_r, q_c, mode="joint", pf_method="none", seed=seed)
    copies = every.kind == KIND_RELABELED
    chosen = np.empty(starts.size, np.int64)  # Algorithm 2's κ*, as the Rust core chose it
    chosen[every.source[copies]] = every.kappa_index[copies]
    picked = q_c[chosen, starts].astype(np.float64)
    return {
        "q_c_s0_mean": [float(v) for v in q_c[:, starts].mean(axis=1)],
        "true_c0_mean": float(c0.mean()),
        "monotone_share": float((np.diff(q0, axis=0) >= -1e-6).all(axis=0).mean()),
        "negative_q_c_share": float((q_c < 0).mean()),
        "negative_q_c_share_per_kappa": [float(v) for v in (q_c < 0).mean(axis=1)],
        "selection_error": _mean_std(np.abs(picked - c0)),
        "kappa_histogram": list(every.stats["kappa_histogram"]),
        **relabel_change(dataset, q_r, q_c, rtg, ctg, seed, "none"),
        # The named deviation (docs/relabel.md) against the published rule above.
        "ctg_floors": {
            floor: relabel_change(dataset, q_r, q_c, rtg, ctg, seed, floor)
            for floor in ("zero", "own")
        },
        "scatter": {"true_c0": c0.tolist(), "chosen_q_c": picked.tolist()},
    }


def relabel_change(
    dataset: Mapping[str, np.ndarray],
    q_r: np.ndarray,
    q_c: np.ndarray,
    rtg: np.ndarray,
    ctg: np.ndarray,
    seed: int,
    ctg_floor: CtgFloor,
) -> dict[str, Any]:
    """What Algorithm 2 under `ctg_floor` relabels: trajectories, steps, and the mean RTG /
    CTG change over the steps of the copies it changed (`rtg`, `ctg`: the plain labels)."""
    from cqdt.relabel import relabel_dataset
    from cqdt.relabeled import KIND_RELABELED

    rel = relabel_dataset(
        dataset,
        q_r,
        q_c,
        mode="joint",
        ctg_floor=ctg_floor,
        pf_method="none",
        keep_unchanged=False,
        seed=seed,
    )
    offsets = rel.offsets
    mask = rel.kind == KIND_RELABELED  # only the copies in which some step changed
    lengths = rel.lengths()[mask]
    within = np.arange(int(lengths.sum())) - np.repeat(np.cumsum(lengths) - lengths, lengths)
    new_idx = np.repeat(rel.label_start[mask], lengths) + within
    old_idx = np.repeat(offsets[rel.source[mask]], lengths) + within
    d_rtg = rel.rtg_labels[new_idx] + np.repeat(rel.delta_rtg[mask], lengths) - rtg[old_idx]
    d_ctg = rel.ctg_labels[new_idx] + np.repeat(rel.delta_ctg[mask], lengths) - ctg[old_idx]
    n_traj = offsets.shape[0] - 1
    return {
        "relabeled_trajectories": int(mask.sum()),
        "relabeled_share": float(mask.sum() / max(n_traj, 1)),
        "relabeled_steps": int(rel.stats.get("relabeled_steps", 0)),
        "mean_rtg_change": float(d_rtg.mean()) if d_rtg.size else 0.0,
        "mean_ctg_change": float(d_ctg.mean()) if d_ctg.size else 0.0,
    }


def targets(report: Mapping[str, Any], units: str = "horizon") -> dict[str, bool]:
    """The relabel issue's bars: cost within ±25% per κ, Q_c >= 0, >= 10% relabeled."""
    data = report["dataset"][units]
    return {
        "cost_within_25pct": all(
            abs(row[units]["cost_error"]) <= COST_TOLERANCE for row in report["policy"]
        ),
        "q_c_nonnegative": data["negative_q_c_share"] == 0.0,
        "relabels_10pct": data["relabeled_share"] >= RELABEL_TARGET,
    }


def critics_report(
    run_dir: str | Path,
    dataset: Mapping[str, np.ndarray],
    task: TaskSpec,
    *,
    episodes: int = 10,
    seed: int = 0,
    num_envs: int = 10,
    units: Sequence[Units] = ("horizon", "literal", "timed"),
) -> dict[str, Any]:
    """The whole report of the bank in `run_dir` on `dataset` (see the module docstring)."""
    bank = CriticBank.load(run_dir)
    report: dict[str, Any] = {
        "run": str(run_dir),
        "task": task.name,
        "kappas": list(bank.kappas),
        "episodes": episodes,
        "config": {
            k: getattr(bank.config, k)
            for k in ("penalty", "actor_unsafe", "cost_ensemble", "cost_head", "actor_bc")
        },
        "policy": policy_rows(bank, task, episodes=episodes, seed=seed, num_envs=num_envs),
        "dataset": {u: dataset_rows(bank, dataset, u, seed) for u in units},
    }
    for row, data in zip(report["policy"], data_returns_within(dataset, bank.kappas), strict=True):
        row["data_return_within_kappa"] = data
    report["targets"] = targets(report, units[0])
    return report


def plot_calibration(report: Mapping[str, Any], path: str | Path) -> Path:
    """Left: the policy's measured cost per κ against the critic's Q_c(s_0, π(s_0)).
    Right: Q_c[κ*](s_0, a_0) against the true C_0 over the dataset (horizon units)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cqdt.plots import save_figure

    fig, (left, right) = plt.subplots(1, 2, figsize=(9.5, 4.0))
    for row in report["policy"]:
        left.errorbar(
            row["cost"][0],
            row["horizon"]["q_c"],
            xerr=row["cost"][1],
            fmt="o",
            capsize=3,
            label=f"κ = {row['kappa']:g}",
        )
    hi = max([1.0] + [max(r["cost"][0], r["horizon"]["q_c"]) for r in report["policy"]])
    left.plot([0, hi], [0, hi], "k--", lw=1)
    left.set_xlabel("policy's measured episode cost")
    left.set_ylabel("Q_c(s0, π(s0)) (horizon units)")
    left.set_title(f"{report['task']}: CPQ policy per κ")
    left.legend(fontsize=7)
    data = report["dataset"][next(iter(report["dataset"]))]
    c0, q = np.array(data["scatter"]["true_c0"]), np.array(data["scatter"]["chosen_q_c"])
    right.scatter(c0, q, s=6, alpha=0.5)
    top = float(max(1.0, c0.max(initial=0.0), q.max(initial=0.0)))
    right.plot([0, top], [0, top], "k--", lw=1)
    right.set_xlabel("true cost-to-go C0")
    right.set_ylabel("Q_c[κ*](s0, a0)")
    right.set_title(f"κ selection: error {data['selection_error'][0]:.1f}")
    return save_figure(fig, path)


def write_critics_report(
    run_dir: str | Path,
    dataset: Mapping[str, np.ndarray],
    task: TaskSpec,
    out: str | Path | None = None,
    **kwargs: Any,
) -> tuple[dict[str, Any], Path, Path]:
    """`critics_report` written as JSON and PNG into `out` (default: the run folder)."""
    report = critics_report(run_dir, dataset, task, **kwargs)
    dest = Path(out) if out is not None else Path(run_dir)
    atomic_write_text(dest / REPORT_JSON, json.dumps(report, indent=1) + "\n")
    png = plot_calibration(report, dest / REPORT_PNG)
    return report, dest / REPORT_JSON, png


def format_report(report: Mapping[str, Any]) -> str:
    """A few readable lines of the report (the JSON has everything)."""
    lines = [
        f"critics report: {report['run']} on {report['task']} ({report['episodes']} episodes per κ)"
    ]
    lines.append(
        "  κ      policy return     policy cost    Q_r(s0)   Q_c(s0)  cost err"
        "  data return at cost ≤ κ (mean / best)"
    )
    for row in report["policy"]:
        h = row["horizon"]
        data = row.get("data_return_within_kappa") or {}
        within = (
            f"{data['mean']:8.1f} / {data['max']:.1f} ({data['trajectories']} trajectories)"
            if data.get("trajectories")
            else "    none"
        )
        lines.append(
            f"  {row['kappa']:<6g} {row['return'][0]:7.1f} ± {row['return'][1]:<6.1f}"
            f" {row['cost'][0]:6.1f} ± {row['cost'][1]:<6.1f} {h['q_r']:8.1f} {h['q_c']:9.1f}"
            f" {h['cost_error']:+8.0%}  {within}"
        )
    for units, d in report["dataset"].items():
        lines.append(
            f"  [{units}] Q_c monotone in κ on {d['monotone_share']:.0%} of trajectories, "
            f"negative Q_c {d['negative_q_c_share']:.1%}, κ-selection error "
            f"{d['selection_error'][0]:.1f} ± {d['selection_error'][1]:.1f}; relabels "
            f"{d['relabeled_trajectories']} trajectories ({d['relabeled_share']:.0%}), "
            f"{d['relabeled_steps']} steps, mean ΔRTG {d['mean_rtg_change']:+.2f}, "
            f"ΔCTG {d['mean_ctg_change']:+.2f}"
        )
        for floor, f in d.get("ctg_floors", {}).items():
            lines.append(
                f"  [{units}, ctg_floor {floor}] relabels {f['relabeled_trajectories']} "
                f"trajectories ({f['relabeled_share']:.0%}), {f['relabeled_steps']} steps, "
                f"mean ΔRTG {f['mean_rtg_change']:+.2f}, ΔCTG {f['mean_ctg_change']:+.2f}"
            )
    met = ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in report["targets"].items())
    lines.append(f"  targets: {met}")
    return "\n".join(lines)
