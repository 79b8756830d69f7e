"""CQDT's data path from Python: episode split, returns-to-go, Algorithm 1/2 relabeling,
PF(κ), Algorithm 4 (and OSRL's variant) augmentation, Algorithm 5 windows.

Every function validates and normalises its inputs once (`cqdt._arrays`) and hands the
work to the Rust extension with the GIL released. Relabeled and augmented trajectories
are rows of a trajectory table (source trajectory, where its labels start, a constant
RTG/CTG shift): observations and actions are never copied.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Literal

import numpy as np

from cqdt import _relabel
from cqdt._arrays import check_finite, integer, matrix, threads, vector
from cqdt.data.trajectories import Trajectories
from cqdt.errors import InvalidDatasetError
from cqdt.kappa_gate import check_kappa_error, gate_by_kappa_error
from cqdt.relabeled import KIND_AUGMENTED, KIND_ORIGINAL, KIND_RELABELED, RelabeledDataset

__all__ = [
    "KIND_AUGMENTED",
    "KIND_ORIGINAL",
    "KIND_RELABELED",
    "RelabeledDataset",
    "consistent_windows",
    "episode_offsets",
    "joint_relabel",
    "pareto_frontier",
    "relabel_dataset",
    "returns_to_go",
    "select_kappa",
]

Mode = Literal["joint", "separate", "reward_only", "none"]
CtgFloor = Literal["none", "zero", "own"]
CTG_FLOORS: tuple[CtgFloor, ...] = ("none", "zero", "own")
PFMethod = Literal["paper", "near", "osrl", "none"]
PF_METHODS: tuple[PFMethod, ...] = ("paper", "near", "osrl", "none")

#: The relabel options that read Algorithm 2's cost critic, each with its off value and
#: what it does. They need a joint or separate relabel: `relabel_dataset`, `cqdt relabel`
#: and `TrainConfig` refuse them elsewhere (`cost_critic_options_set`), each in its own words.
COST_CRITIC_OPTIONS: dict[str, tuple[object, str]] = {
    "ctg_floor": ("none", "bounds the cost critic's labels"),
    "max_kappa_error": (0.0, "gates the relabel by its cost critic"),
}
COST_CRITIC_MODES: tuple[Mode, ...] = ("joint", "separate")

#: OSRL's CDT augmentation defaults (osrl.md §1.8); per-task values live in TaskSpec.
OSRL_PF_DEFAULTS: dict[str, float] = {
    "deg": 4,
    "max_rew_decrease": 100.0,
    "beta": 1.0,
    "augment_percent": 0.2,
    "max_reward": 600.0,
    "min_reward": 1.0,
}

#: Algorithm 4 with τ* drawn from the δ-band under the frontier (`pf_method="near"`, a
#: deviation): δ as a share of the return range of the trajectories it draws from.
NEAR_PF_DEFAULTS: dict[str, float] = {"delta": 0.1}


def episode_offsets(
    terminals: Any, timeouts: Any, *, tail: Literal["error", "drop"] = "error"
) -> Any:
    """Trajectory offsets (int64, length n_traj+1) from DSRL `terminals`/`timeouts` flags.

    A trajectory ends at each step whose flag is set. Steps after the last flag raise
    `InvalidDatasetError` with `tail="error"`; with `tail="drop"` they are dropped and the
    call returns `(offsets, n_dropped)` so nothing is lost silently.
    """
    if tail not in ("error", "drop"):
        raise InvalidDatasetError(f"tail: expected 'error' or 'drop', got {tail!r}")
    index = Trajectories.from_flags(terminals, timeouts, tail)
    return (index.offsets, index.tail_steps) if tail == "drop" else index.offsets


def returns_to_go(values: Any, offsets: Any, *, num_threads: int | None = None) -> np.ndarray:
    """Undiscounted suffix sums per trajectory (float32, accumulated back to front)."""
    v = vector("values", values, np.float32)
    o = vector("offsets", offsets, np.int64)
    return _relabel.returns_to_go(v, o, threads(num_threads))


def joint_relabel(
    rewards: Any,
    costs: Any,
    q_r: Any,
    q_c: Any,
    offsets: Any,
    *,
    separate: bool = False,
    reward_only: bool = False,
    ctg_floor: CtgFloor = "none",
    num_threads: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Algorithm 2 on every trajectory: relabeled `(rtg, ctg)`, float32 of length N.

    `q_r[i]`, `q_c[i]` are the chosen critic's Q(s_i, a_i) in RTG units. Per trajectory of
    length T: R'[T] = C'[T] = 0; for t = T … 1, R'[t-1] = r[t-1] + R'[t] and
    C'[t-1] = c[t-1] + C'[t]; for t < T, if q_c[t] ≤ C'[t] and q_r[t] ≥ R'[t], then
    R'[t-1] = r[t-1] + q_r[t] and C'[t-1] = c[t-1] + q_c[t]. `separate=True` is Ablation ①
    (each replacement tested alone); `reward_only=True` is QDT (CTG untouched).
    `ctg_floor` (a deviation, docs/relabel.md) counts q_c[t] as at least 0 ("zero") or as
    at least the trajectory's own cost-to-go at t ("own"), in the test and in the label.
    """
    if separate and reward_only:
        raise InvalidDatasetError("separate and reward_only are exclusive")
    check_ctg_floor(ctg_floor)
    r = vector("rewards", rewards, np.float32)
    n = r.shape[0]
    c = vector("costs", costs, np.float32, n)
    qr = vector("q_r", q_r, np.float32, n)[None, :]
    qc = vector("q_c", q_c, np.float32, n)[None, :]
    o = vector("offsets", offsets, np.int64)
    mode = "separate" if separate else ("reward_only" if reward_only else "joint")
    # One critic row: κ selection is trivial. The results are views of the relabeled halves
    # of the [plain | relabeled] label buffers (no copy; the plain halves stay allocated).
    rtg, ctg, _, _ = _relabel.label_trajectories(
        r, c, qr, qc, o, mode, threads(num_threads), ctg_floor
    )
    return rtg[n:], ctg[n:]


def check_ctg_floor(ctg_floor: object) -> None:
    """Refuse an unknown `ctg_floor` with the choices named."""
    if ctg_floor not in CTG_FLOORS:
        raise InvalidDatasetError(f"ctg_floor: expected one of {CTG_FLOORS}, got {ctg_floor!r}")


def cost_critic_options_set(**values: object) -> list[tuple[str, object, str]]:
    """(name, value, what it does) of each `COST_CRITIC_OPTIONS` entry set away from off."""
    return [
        (name, value, COST_CRITIC_OPTIONS[name][1])
        for name, value in values.items()
        if value != COST_CRITIC_OPTIONS[name][0]
    ]


def select_kappa(q_c_first: Any, cost_returns: Any) -> np.ndarray:
    """Algorithm 1 line 8: per trajectory, argmin over critics of |Q_c[κ](s_0,a_0) − C_0|.

    `q_c_first` is float32 [m, n_traj]; ties go to the lowest κ index.
    """
    c = vector("cost_returns", cost_returns, np.float32)
    q = matrix("q_c_first", q_c_first, np.float32, cols=c.shape[0])
    return _relabel.select_kappa(q, c)


def pareto_frontier(returns: Any, cost_returns: Any, kappas: Any) -> np.ndarray:
    """PF(κ) = max return among trajectories with cost ≤ κ, for each κ (−inf where none)."""
    r = vector("returns", returns, np.float32)
    c = vector("cost_returns", cost_returns, np.float32, r.shape[0])
    k = np.atleast_1d(np.asarray(kappas, dtype=np.float64)).ravel()
    values, _ = _relabel.pareto_frontier(r, c, np.ascontiguousarray(k))
    return values


def consistent_windows(
    rewards: Any,
    costs: Any,
    rtg: Any,
    ctg: Any,
    offsets: Any,
    starts: Any,
    K: int,
    *,
    num_threads: int | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Algorithm 5 windows `(rtg_w, ctg_w, mask)`, float32 [B, K], at global step `starts`.

    A window at step s of a trajectory ending at e covers n = min(K, e − s) steps, left-
    aligned and followed by zero pads with mask 0. Its last valid entry is the label at
    s+n−1; earlier entries are rebuilt backwards, R[i] = r[i] + R[i+1] (same for C).
    """
    K = integer("K (context length)", K, minimum=1)
    r = vector("rewards", rewards, np.float32)
    n = r.shape[0]
    c = vector("costs", costs, np.float32, n)
    rt = vector("rtg", rtg, np.float32, n)
    ct = vector("ctg", ctg, np.float32, n)
    o = vector("offsets", offsets, np.int64)
    s = vector("starts", np.atleast_1d(np.asarray(starts)).ravel(), np.int64)
    return _relabel.consistent_windows(r, c, rt, ct, o, s, K, threads(num_threads))


def _critic_matrix(name: str, q: Any, n_total: int, n_kept: int) -> np.ndarray:
    if q is None:
        raise InvalidDatasetError(f"{name}: required unless mode='none'")
    arr = matrix(name, q, np.float32)
    if arr.shape[1] == n_total and n_total != n_kept:
        arr = np.ascontiguousarray(arr[:, :n_kept])
    if arr.shape[1] != n_kept:
        raise InvalidDatasetError(
            f"{name}: expected shape [m, N] with N = {n_kept} steps, got {arr.shape}"
        )
    if arr.shape[0] < 1:
        raise InvalidDatasetError(f"{name}: needs at least one critic row (m >= 1)")
    return arr


def relabel_dataset(
    dataset: Mapping[str, Any],
    q_r: Any = None,
    q_c: Any = None,
    *,
    mode: Mode = "joint",
    ctg_floor: CtgFloor = "none",
    pf_method: PFMethod = "paper",
    pf_samples: int | None = None,
    pf_options: Mapping[str, float] | None = None,
    keep_unchanged: bool = True,
    max_kappa_error: float = 0.0,
    seed: int = 0,
    tail: Literal["error", "drop"] = "error",
    num_threads: int | None = None,
) -> RelabeledDataset:
    """Algorithm 1 after the critics are trained: κ selection, relabeling, T ∪ {τ'}, PF.

    `dataset` is a DSRL-layout mapping (observations, actions, rewards, costs, terminals,
    timeouts; other keys ignored). `q_r`, `q_c` are float32 [m, N], one row per κ, already
    in undiscounted RTG/CTG units. `mode`: "joint" (Algorithm 2), "separate" (Ablation ①),
    "reward_only" (QDT), "none" (plain CDT). `ctg_floor`: how low the cost critic may
    count in Algorithm 2 ("none" as published; "zero", "own": see `joint_relabel`).
    `pf_method`: "paper" (Algorithm 4 with
    `pf_samples` draws, default 20% of the trajectories), "near" (a deviation: Algorithm 4's
    draws, with τ* uniform among the trajectories with C ≤ κ_i and R ≥ PF(κ_i) − δ instead
    of the argmax; `pf_options` {"delta": share of the return range}, default
    `NEAR_PF_DEFAULTS`), "osrl" (OSRL's CDT augmentation, `pf_options` as in
    `OSRL_PF_DEFAULTS`), or "none" (Ablation ②). `keep_unchanged=False`
    skips relabeled copies no step of which changed. `max_kappa_error` > 0 (a deviation,
    `cqdt.kappa_gate`; 0: off, as published) keeps the plain labels of every trajectory
    whose selected cost critic misses its C_0 by more than that. Seeded and thread-count
    independent.
    """
    nt = threads(num_threads)
    for key in ("observations", "actions", "rewards", "costs", "terminals", "timeouts"):
        if key not in dataset:
            raise InvalidDatasetError(f"dataset: missing key {key!r}")
    if mode not in ("joint", "separate", "reward_only", "none"):
        raise InvalidDatasetError(f"mode: unknown {mode!r}")
    check_ctg_floor(ctg_floor)
    gate = check_kappa_error(max_kappa_error)
    in_use = cost_critic_options_set(ctg_floor=ctg_floor, max_kappa_error=gate)
    if in_use and mode not in COST_CRITIC_MODES:
        name, value, what = in_use[0]
        raise InvalidDatasetError(
            f"{name}={value!r} {what}: it needs mode 'joint' or 'separate', not {mode!r}"
        )
    if pf_method not in PF_METHODS:
        raise InvalidDatasetError(f"pf_method: unknown {pf_method!r}; choose from {PF_METHODS}")
    if tail not in ("error", "drop"):
        raise InvalidDatasetError(f"tail: expected 'error' or 'drop', got {tail!r}")
    obs = matrix("observations", dataset["observations"], np.float32)
    n_total = obs.shape[0]
    act = matrix("actions", dataset["actions"], np.float32, rows=n_total)
    rewards = vector("rewards", dataset["rewards"], np.float32, n_total)
    costs = vector("costs", dataset["costs"], np.float32, n_total)
    term = vector("terminals", dataset["terminals"], np.bool_, n_total)
    tout = vector("timeouts", dataset["timeouts"], np.bool_, n_total)
    index = Trajectories.from_flags(term, tout, tail)
    offsets, dropped, n = index.offsets, index.tail_steps, index.n_steps
    if n != n_total:
        obs, act, rewards, costs = obs[:n], act[:n], rewards[:n], costs[:n]
    for name, arr in (
        ("observations", obs),
        ("actions", act),
        ("rewards", rewards),
        ("costs", costs),
    ):
        check_finite(name, arr, nt)
    n_raw = offsets.shape[0] - 1
    starts = offsets[:-1]
    stats: dict[str, Any] = {
        "steps": n,
        "dropped_tail_steps": int(dropped),
        "trajectories_in": n_raw,
    }
    if mode == "none":
        rtg0 = _relabel.returns_to_go(rewards, offsets, nt)
        ctg0 = _relabel.returns_to_go(costs, offsets, nt)
        rtg_labels, ctg_labels = rtg0, ctg0
    else:
        qr = _critic_matrix("q_r", q_r, n_total, n)
        qc = _critic_matrix("q_c", q_c, n_total, n)
        if qr.shape[0] != qc.shape[0]:
            raise InvalidDatasetError(
                f"q_c: expected {qr.shape[0]} rows (one per kappa, like q_r), got {qc.shape[0]}"
            )
        # One Rust call: suffix sums, κ selection (Alg. 1 l. 8), Algorithm 2, written as
        # the label rows [plain | relabeled] (2N each) that the table indexes.
        rtg_labels, ctg_labels, kappa, changed = _relabel.label_trajectories(
            rewards, costs, qr, qc, offsets, mode, nt, ctg_floor
        )
        if gate > 0:
            gated = gate_by_kappa_error(rtg_labels, ctg_labels, qc, kappa, changed, offsets, gate)
            stats.update(max_kappa_error=gate, kappa_gated=int(gated.sum()))
    # Finite rewards can still sum past float32's range: such labels would be inf.
    check_finite("rewards (a trajectory's suffix sum overflows float32)", rtg_labels, nt)
    check_finite("costs (a trajectory's suffix sum overflows float32)", ctg_labels, nt)
    rows = [_rows(np.arange(n_raw), starts, KIND_ORIGINAL, np.full(n_raw, -1))]
    if mode != "none":
        keep = np.ones(n_raw, bool) if keep_unchanged else changed > 0
        idx = np.flatnonzero(keep)
        rows.append(_rows(idx, starts[idx] + n, KIND_RELABELED, kappa[idx]))
        stats.update(
            relabeled_steps=int(changed.sum()),
            relabeled_trajectories=int((changed > 0).sum()),
            kappa_histogram=np.bincount(kappa, minlength=qr.shape[0]).tolist(),
        )
    table = {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}
    if pf_method != "none":
        aug = _augment(table, rtg_labels, ctg_labels, pf_method, pf_samples, pf_options, seed, nt)
        stats.update(aug.pop("_stats"))
        table = {k: np.concatenate([table[k], aug[k]]) for k in table}
    kinds = np.bincount(table["kind"], minlength=3)
    stats.update(
        trajectories_out=int(table["source"].shape[0]),
        originals=int(kinds[0]),
        relabeled_copies=int(kinds[1]),
        augmented=int(kinds[2]),
        mode=mode,
        ctg_floor=ctg_floor,
        pf_method=pf_method,
    )
    return RelabeledDataset(
        observations=obs,
        actions=act,
        rewards=rewards,
        costs=costs,
        offsets=offsets,
        rtg_labels=rtg_labels,
        ctg_labels=ctg_labels,
        source=table["source"],
        label_start=table["label_start"],
        delta_rtg=table["delta_rtg"],
        delta_ctg=table["delta_ctg"],
        kind=table["kind"],
        kappa_index=table["kappa_index"],
        stats=stats,
    )


def _near_delta(options: Mapping[str, float] | None) -> float:
    """The δ-band's share of the return range, checked: finite, in [0, 1]."""
    opts = {**NEAR_PF_DEFAULTS, **(options or {})}
    unknown = set(opts) - set(NEAR_PF_DEFAULTS)
    if unknown:
        raise InvalidDatasetError(f"pf_options: unknown keys {sorted(unknown)} for 'near'")
    share = float(opts["delta"])
    if not (math.isfinite(share) and 0.0 <= share <= 1.0):
        raise InvalidDatasetError(f"pf_options['delta']: a share in [0, 1], got {share}")
    return share


def _rows(
    source: np.ndarray, label_start: np.ndarray, kind: int, kappa: np.ndarray
) -> dict[str, np.ndarray]:
    n = source.shape[0]
    return {
        "source": source.astype(np.int64),
        "label_start": np.asarray(label_start, dtype=np.int64),
        "delta_rtg": np.zeros(n, np.float32),
        "delta_ctg": np.zeros(n, np.float32),
        "kind": np.full(n, kind, np.int8),
        "kappa_index": np.asarray(kappa, dtype=np.int64),
    }


def _augment(
    table: dict[str, np.ndarray],
    rtg_labels: np.ndarray,
    ctg_labels: np.ndarray,
    method: PFMethod,
    n_samples: int | None,
    options: Mapping[str, float] | None,
    seed: int,
    nt: int,
) -> dict[str, Any]:
    """Algorithm 4 (or OSRL's) over the union; new rows shift their source's labels."""
    ret = np.ascontiguousarray(rtg_labels[table["label_start"]] + table["delta_rtg"])
    cost = np.ascontiguousarray(ctg_labels[table["label_start"]] + table["delta_ctg"])
    extra: dict[str, Any] = {}
    if method in ("paper", "near"):
        count = (
            round(0.2 * ret.shape[0]) if n_samples is None else integer("pf_samples", n_samples, 0)
        )
        if count < 0:
            raise InvalidDatasetError(f"pf_samples: must be >= 0, got {count}")
        seed64 = int(seed) & (2**64 - 1)
        if method == "paper":
            if options:
                raise InvalidDatasetError("pf_options: not used with pf_method='paper'")
            src, tr, tc = _relabel.augment_paper(ret, cost, count, seed64, nt)
        else:
            share = _near_delta(options)
            delta = share * (float(np.ptp(ret)) if ret.size else 0.0)
            src, tr, tc = _relabel.augment_paper(ret, cost, count, seed64, nt, delta)
            extra = {"pf_near_delta": share, "pf_near_band": delta}
    else:
        if n_samples is not None:
            raise InvalidDatasetError(
                "pf_samples: OSRL's augmentation sizes itself by pf_options['augment_percent']"
            )
        opts = {**OSRL_PF_DEFAULTS, **(options or {})}
        unknown = set(opts) - set(OSRL_PF_DEFAULTS)
        if unknown:
            raise InvalidDatasetError(f"pf_options: unknown keys {sorted(unknown)}")
        (src, tr, tc), n_filtered, n_pareto, coef = _relabel.augment_osrl(
            ret,
            cost,
            int(opts["deg"]),
            float(opts["max_rew_decrease"]),
            float(opts["beta"]),
            float(opts["augment_percent"]),
            float(opts["max_reward"]),
            float(opts["min_reward"]),
            int(seed) & (2**64 - 1),
        )
        extra = {
            "pf_filtered": int(n_filtered),
            "pf_pareto_points": int(n_pareto),
            "pf_coefficients": coef.tolist(),
        }
    rows: dict[str, Any] = {k: v[src] for k, v in table.items()}
    rows["delta_rtg"] = (rows["delta_rtg"] + (tr - ret[src])).astype(np.float32)
    rows["delta_ctg"] = (rows["delta_ctg"] + (tc - cost[src])).astype(np.float32)
    rows["kind"] = np.full(src.shape[0], KIND_AUGMENTED, np.int8)
    copies = np.bincount(src) if src.shape[0] else np.zeros(1, np.int64)
    rows["_stats"] = {
        "pf_samples": int(src.shape[0]),
        # How spread the copies are: distinct sources, and the largest share one row takes.
        "pf_sources": int(np.count_nonzero(copies)),
        "pf_top_share": float(copies.max() / max(src.shape[0], 1)),
        **extra,
    }
    return rows
