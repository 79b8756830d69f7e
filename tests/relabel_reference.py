"""Slow, obviously-correct pure-Python references for the Rust data path.

Written from the paper's pseudo-code (1-based where the paper is), one step at a time.
"""

from __future__ import annotations

import numpy as np


def offsets_ref(terminals, timeouts):
    out = [0]
    for i, (t, o) in enumerate(zip(terminals, timeouts, strict=True)):
        if t or o:
            out.append(i + 1)
    return np.array(out, dtype=np.int64)


def rtg_ref(values, offsets):
    out = np.zeros(len(values), dtype=np.float32)
    for a, b in zip(offsets[:-1], offsets[1:], strict=True):
        acc = np.float32(0.0)
        for i in range(b - 1, a - 1, -1):
            acc = np.float32(acc + np.float32(values[i]))
            out[i] = acc
    return out


def algorithm2_ref(r, c, qr, qc, mode="joint", ctg_floor="none"):
    """Algorithm 2 for one trajectory, 1-based as printed: R'[T+1] = C'[T+1] = 0.

    `ctg_floor` (the project's deviation): Q_c counts as at least 0 ("zero") or as at least
    the trajectory's own cost-to-go at s_t ("own"), P[t] below.
    """
    T = len(r)
    R = [np.float32(0.0)] * (T + 2)
    C = [np.float32(0.0)] * (T + 2)
    P = [np.float32(0.0)] * (T + 2)  # plain suffix sums of the costs
    # 1-based views: r1[t] = r[t-1]
    for t in range(T + 1, 1, -1):
        R[t - 1] = np.float32(np.float32(r[t - 2]) + R[t])
        C[t - 1] = np.float32(np.float32(c[t - 2]) + C[t])
        P[t - 1] = np.float32(np.float32(c[t - 2]) + P[t])
        if t <= T:  # a critic value exists at s_t (no state after the last step)
            vr, vc = np.float32(qr[t - 1]), np.float32(qc[t - 1])
            if ctg_floor == "zero":
                vc = max(vc, np.float32(0.0))
            elif ctg_floor == "own":
                vc = max(vc, P[t])
            if mode == "joint":
                if vc <= C[t] and vr >= R[t]:
                    R[t - 1] = np.float32(np.float32(r[t - 2]) + vr)
                    C[t - 1] = np.float32(np.float32(c[t - 2]) + vc)
            else:
                if vr >= R[t]:
                    R[t - 1] = np.float32(np.float32(r[t - 2]) + max(R[t], vr))
                if mode == "separate" and vc <= C[t]:
                    C[t - 1] = np.float32(np.float32(c[t - 2]) + min(C[t], vc))
    return np.array(R[1 : T + 1], np.float32), np.array(C[1 : T + 1], np.float32)


def relabel_all_ref(rewards, costs, q_r, q_c, offsets, mode="joint", ctg_floor="none"):
    rtg = np.zeros(len(rewards), np.float32)
    ctg = np.zeros(len(rewards), np.float32)
    for a, b in zip(offsets[:-1], offsets[1:], strict=True):
        rtg[a:b], ctg[a:b] = algorithm2_ref(
            rewards[a:b], costs[a:b], q_r[a:b], q_c[a:b], mode, ctg_floor
        )
    return rtg, ctg


def select_kappa_ref(q_c_first, cost_returns):
    out = []
    for j in range(q_c_first.shape[1]):
        dists = [
            abs(float(np.float32(q_c_first[k, j] - cost_returns[j])))
            for k in range(q_c_first.shape[0])
        ]
        out.append(min(range(len(dists)), key=lambda k: (dists[k], k)))
    return np.array(out, np.int64)


def pf_ref(returns, costs, kappa):
    best = -np.inf
    for r, c in zip(returns, costs, strict=True):
        if c <= kappa and r > best:
            best = float(r)
    return best


def window_ref(rewards, costs, rtg, ctg, offsets, start, K):
    traj = max(j for j in range(len(offsets) - 1) if offsets[j] <= start)
    end = offsets[traj + 1]
    n = min(K, end - start)
    R = np.zeros(K, np.float32)
    C = np.zeros(K, np.float32)
    m = np.zeros(K, np.float32)
    R[n - 1], C[n - 1] = rtg[start + n - 1], ctg[start + n - 1]
    for i in range(n - 2, -1, -1):
        R[i] = np.float32(rewards[start + i] + R[i + 1])
        C[i] = np.float32(costs[start + i] + C[i + 1])
    m[:n] = 1
    return R, C, m


def random_dataset(rng, n_traj=20, max_len=30, obs_dim=3, act_dim=2, min_len=1):
    lens = rng.integers(min_len, max_len + 1, size=n_traj)
    n = int(lens.sum())
    ends = np.cumsum(lens) - 1
    term = np.zeros(n, bool)
    tout = np.zeros(n, bool)
    kinds = rng.random(n_traj) < 0.5
    term[ends[kinds]] = True
    tout[ends[~kinds]] = True
    return {
        "observations": rng.normal(size=(n, obs_dim)).astype(np.float32),
        "actions": rng.uniform(-1, 1, size=(n, act_dim)).astype(np.float32),
        "rewards": rng.uniform(-1, 3, size=n).astype(np.float32),
        "costs": (rng.random(n) < 0.3).astype(np.float32),
        "terminals": term,
        "timeouts": tout,
    }


def near_pick_ref(returns, costs, kappa, u, delta):
    """The δ-band draw: candidates C ≤ κ, R ≥ PF(κ) − δ, sorted by (−R, index), the ⌊u·n⌋-th
    (−1 when no trajectory has C ≤ κ)."""
    pf = pf_ref(returns, costs, kappa)
    if pf == -np.inf:
        return -1
    cand = [
        i
        for i, (r, c) in enumerate(zip(returns, costs, strict=True))
        if c <= kappa and float(r) >= pf - delta
    ]
    cand.sort(key=lambda i: (-float(returns[i]), i))
    return cand[min(int(u * len(cand)), len(cand) - 1)]


def two_trajectories_kappa_case():
    """A hand-worked κ-selection case. A: r = [1, 1], c = [1, 1] (C_0 = 2); B: r = [0, 0],
    c = [5, 5] (C_0 = 10). Critic row 0 reads A's start exactly (error 0); B's closest is
    row 1 (6 against 10, error 4). Both rows fire at step 1 of both trajectories, so
    Algorithm 2 gives A R' = [1 + 3, 1], C' = [1 + 0.5, 1] and B R' = [0 + 3, 0],
    C' = [5 + 0.5, 5]. Returns (dataset, q_r, q_c)."""
    d = {
        "observations": np.zeros((4, 2), np.float32),
        "actions": np.zeros((4, 1), np.float32),
        "rewards": np.array([1, 1, 0, 0], np.float32),
        "costs": np.array([1, 1, 5, 5], np.float32),
        "terminals": np.array([0, 1, 0, 1], bool),
        "timeouts": np.zeros(4, bool),
    }
    q_r = np.array([[0, 3, 0, 3], [0, 3, 0, 3]], np.float32)
    q_c = np.array([[2, 0.5, 3, 0.5], [5, 0.5, 6, 0.5]], np.float32)
    return d, q_r, q_c
