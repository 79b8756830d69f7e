"""Drive every binding of the Rust extension (`cqdt._relabel`, `cqdt._kernels`) with hostile
arguments and count
panics. A case starts from valid arguments for a small random dataset and replaces one to
three of them with hostile values: other dtypes and shapes, empty, non-contiguous,
read-only or aliased arrays, NaN/inf, huge and negative sizes, wrong types. Every case
must end in a result or an ordinary exception (TypeError, ValueError, OverflowError, the
project's errors); a `PanicException` is a defect, and an abort kills the process (the
suite runs this script in a subprocess and checks its exit code).

    python benchmarks/fuzz_bindings.py --cases 1000000 --seed 0   # prints JSON

All 23 bindings: the sampler's constructor and its `sample_into` among them, and
`use_openmp_team(host)`, which takes the name of a loaded library and must refuse anything
that is not one linking an OpenMP runtime (the system's libgomp, loaded here when
installed, is its valid case).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import ctypes
import json
import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from cqdt import _kernels, _relabel

warnings.filterwarnings("ignore", category=RuntimeWarning)  # hostile casts overflow on purpose

HOSTILE_INTS = [0, 1, 2, 3, 7, -1, -(2**31), 2**31, 2**40, 2**62, 2**63 - 1, -(2**63), 2**64 + 5]
HOSTILE_FLOATS = [0.0, -1.0, 0.5, 1.0, 1.5, float("nan"), float("inf"), -float("inf"), 1e308]


# The valid host of `use_openmp_team`: the system's libgomp, loaded here where installed
# (where it is not, every call of it is a refusal).
_GOMP = "libgomp.so.1"
with contextlib.suppress(OSError):
    ctypes.CDLL(_GOMP)
DTYPES = [np.float32, np.float64, np.int64, np.int32, np.uint8, np.bool_, np.float16]


def _dataset(rng: np.random.Generator) -> dict[str, Any]:
    """Valid arguments: a few trajectories, m critic rows, dims S and A."""
    lengths = rng.integers(1, 6, size=int(rng.integers(1, 5)))
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    n, m, s, a = int(offsets[-1]), int(rng.integers(1, 4)), int(rng.integers(1, 4)), 2
    f32 = lambda *shape: rng.normal(size=shape).astype(np.float32)  # noqa: E731
    flags = np.zeros(n, bool)
    flags[offsets[1:] - 1] = True
    return {
        "n": n,
        "m": m,
        "s": s,
        "a": a,
        "offsets": offsets,
        "flags": flags,
        "f32n": f32(n),
        "q": f32(m, n),
        "ret": f32(len(lengths)),
        "obs": f32(n, s),
        "act": f32(n, a),
    }


def _sampler_arrays(d: dict[str, Any], rng: np.random.Generator) -> dict[str, Any]:
    n_traj = d["offsets"].size - 1
    return {
        "observations": d["obs"],
        "actions": d["act"],
        "rewards": d["f32n"],
        "costs": d["f32n"].copy(),
        "offsets": d["offsets"],
        "rtg_labels": np.concatenate([d["f32n"], d["f32n"]]),
        "ctg_labels": np.concatenate([d["f32n"], d["f32n"]]),
        "source": np.arange(n_traj, dtype=np.int64),
        "label_start": d["offsets"][:-1].copy(),
        "delta_rtg": np.zeros(n_traj, np.float32),
        "delta_ctg": np.zeros(n_traj, np.float32),
    }


def _out(d: dict[str, Any], b: int, k: int) -> dict[str, np.ndarray]:
    f = np.float32
    return {
        "states": np.empty((b, k, d["s"]), f),
        "actions": np.empty((b, k, d["a"]), f),
        "returns_to_go": np.empty((b, k), f),
        "costs_to_go": np.empty((b, k), f),
        "rewards": np.empty((b, k), f),
        "costs": np.empty((b, k), f),
        "timesteps": np.empty((b, k), np.int64),
        "mask": np.empty((b, k), f),
        "episode_cost": np.empty((b,), f),
    }


def valid_calls(
    d: dict[str, Any], rng: np.random.Generator
) -> dict[str, tuple[Callable[..., Any], list[Any]]]:
    """binding name -> (function, valid positional arguments)."""
    n = d["n"]
    rows = int(rng.integers(1, 4))
    x = rng.normal(size=rows * 8).astype(np.float32)  # rows of 8, flat as the kernels take them
    arrays = _sampler_arrays(d, rng)
    k, b = int(rng.integers(1, 4)), int(rng.integers(1, 4))
    n_traj = d["offsets"].size - 1
    r, kk = _relabel, _kernels
    return {
        "episode_offsets": (r.episode_offsets, [d["flags"], np.zeros(n, bool), False]),
        "returns_to_go": (r.returns_to_go, [d["f32n"], d["offsets"], 1]),
        "label_trajectories": (
            r.label_trajectories,
            [d["f32n"], d["f32n"], d["q"], d["q"].copy(), d["offsets"], "joint", 1],
        ),
        "select_kappa": (r.select_kappa, [d["q"][:, :1].copy(), d["ret"][:1].copy()]),
        "pareto_frontier": (r.pareto_frontier, [d["ret"], d["ret"].copy(), np.array([1.0, 2.0])]),
        "augment_paper": (r.augment_paper, [d["ret"], d["ret"].copy(), 3, 0, 1]),
        "augment_osrl": (
            r.augment_osrl,
            [d["ret"], d["ret"].copy(), 2, 10.0, 1.0, 0.2, 5.0, -5.0, 0],
        ),
        "consistent_windows": (
            r.consistent_windows,
            [d["f32n"], d["f32n"], d["f32n"], d["f32n"], d["offsets"], np.array([0]), k, 1],
        ),
        "find_non_finite": (r.find_non_finite, [d["f32n"], 1]),
        "dropout_apply": (kk.dropout_apply, [x, np.empty_like(x), 0.1, 0, None, 1]),
        "softmax_dropout": (kk.softmax_dropout, [x, np.empty_like(x), 8, 0.1, 0, 1]),
        "softmax_dropout_backward": (
            kk.softmax_dropout_backward,
            [x, np.abs(x), np.empty_like(x), 8, 0.1, 0, 1],
        ),
        "layer_norm": (
            kk.layer_norm,
            [
                x,
                8,
                np.ones(8, np.float32),
                np.zeros(8, np.float32),
                1e-5,
                np.empty_like(x),
                np.empty(rows, np.float32),
                np.empty(rows, np.float32),
                1,
            ],
        ),
        "layer_norm_backward": (
            kk.layer_norm_backward,
            [
                x,
                x.copy(),
                8,
                np.ones(8, np.float32),
                np.zeros(rows, np.float32),
                np.ones(rows, np.float32),
                np.empty_like(x),
                np.empty(8, np.float32),
                np.empty(8, np.float32),
                1,
            ],
        ),
        "WindowSampler": (
            r.WindowSampler,
            [arrays, k, bool(rng.integers(2)), 0, np.abs(rng.normal(size=n_traj)) + 0.1],
        ),
        "WindowSampler.sample_into": (
            r.WindowSampler(arrays, k, bool(rng.integers(2)), 0).sample_into,
            [0, _out(d, b, k), 1],
        ),
        "uses_openmp_team": (kk.uses_openmp_team, []),
        "kernel_path": (kk.kernel_path, []),
        "avx512_features": (kk.avx512_features, []),
        "force_portable_kernels": (kk.force_portable_kernels, [bool(rng.integers(2))]),
        "use_openmp_team": (kk.use_openmp_team, [_GOMP]),
        "use_rayon": (kk.use_rayon, []),
        "loaded_openmp_runtimes": (kk.loaded_openmp_runtimes, []),
    }


def hostile(value: Any, pool: list[Any], rng: np.random.Generator) -> Any:
    """A hostile replacement for one argument (sometimes another argument: aliasing)."""
    kind = int(rng.integers(10))
    if isinstance(value, dict):
        out = dict(value)
        key = list(out)[int(rng.integers(len(out)))]
        if kind < 3:
            del out[key]
        elif kind < 6:
            out[key] = hostile(out[key], pool, rng)
        else:  # two keys share one array (a writable buffer aliased), or a wrong type
            other = list(out)[int(rng.integers(len(out)))]
            out[key] = out[other] if kind < 9 else 3
        return out
    if kind == 0 and pool:
        return pool[int(rng.integers(len(pool)))]
    if isinstance(value, bool) or kind == 1:
        return [True, False, None, "x", 2.5][int(rng.integers(5))]
    if isinstance(value, int) or (kind == 2 and not isinstance(value, np.ndarray)):
        return HOSTILE_INTS[int(rng.integers(len(HOSTILE_INTS)))]
    if isinstance(value, float):
        return HOSTILE_FLOATS[int(rng.integers(len(HOSTILE_FLOATS)))]
    if isinstance(value, str):
        return ["joint", "separate", "reward_only", "none", "", "bogus"][int(rng.integers(6))]
    arr = np.asarray(value) if value is not None else np.zeros(3, np.float32)
    if kind == 3:  # another dtype
        return arr.astype(DTYPES[int(rng.integers(len(DTYPES)))])
    if kind == 4:  # another shape (empty included)
        size = int(rng.integers(0, 9))
        shape = [(size,), (size, 1), (1, size), (2, size), (0, 0)][int(rng.integers(5))]
        return rng.normal(size=shape).astype(arr.dtype if arr.dtype != object else np.float32)
    if kind == 5:  # non-contiguous
        big = np.repeat(arr, 2, axis=0) if arr.ndim else arr
        return big[::2] if arr.ndim else big
    if kind == 6:  # read-only
        ro = arr.copy()
        ro.flags.writeable = False
        return ro
    if kind == 7 and arr.dtype.kind == "f":  # NaN / inf / huge
        bad = arr.copy()
        if bad.size:
            bad.reshape(-1)[int(rng.integers(bad.size))] = HOSTILE_FLOATS[int(rng.integers(5, 9))]
        return bad
    if kind == 8 and arr.dtype.kind in "iu":  # out-of-range indices
        bad = arr.copy()
        if bad.size:
            info = np.iinfo(bad.dtype)
            value = HOSTILE_INTS[int(rng.integers(5, 13))]
            bad.reshape(-1)[int(rng.integers(bad.size))] = min(max(value, info.min), info.max)
        return bad
    return arr[: max(0, arr.shape[0] - 1)] if arr.ndim else arr  # one row short


def run(cases: int, seed: int, trace: bool = False) -> dict[str, Any]:
    """Run `cases` cases; count outcomes per binding and exception type."""
    rng = np.random.default_rng(seed)
    outcomes: collections.Counter[str] = collections.Counter()
    panics: list[str] = []
    names: list[str] = []
    slowest = (0.0, "")
    t0 = time.perf_counter()
    for case in range(cases):
        d = _dataset(rng)
        calls = valid_calls(d, rng)
        if not names:
            names = sorted(calls)
        name = names[case % len(names)]
        if trace:
            print(case, name, flush=True)
        fn, args = calls[name]
        args = list(args)
        if args and rng.random() < 0.9:
            for _ in range(int(rng.integers(1, 4))):
                i = int(rng.integers(len(args)))
                args[i] = hostile(args[i], args, rng)
        start = time.perf_counter()
        try:
            fn(*args)
            outcomes[f"{name}: ok"] += 1
        except BaseException as err:  # a panic is a BaseException in PyO3
            kind = type(err).__name__
            if kind == "PanicException" or not isinstance(err, Exception):
                panics.append(f"{name}: {kind}: {err} (case {case})")
            outcomes[f"{name}: {kind}"] += 1
        took = time.perf_counter() - start
        if took > slowest[0]:
            slowest = (took, f"{name} (case {case})")
    return {
        "cases": cases,
        "seed": seed,
        "panics": len(panics),
        "first_panics": panics[:10],
        "seconds": round(time.perf_counter() - t0, 1),
        "bindings": len(names),
        "slowest_case": f"{slowest[1]}: {slowest[0]:.3f} s",
        "outcomes": dict(sorted(outcomes.items())),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description="fuzz the Rust bindings")
    parser.add_argument("--cases", type=int, default=1_000_000, help="number of cases")
    parser.add_argument("--seed", type=int, default=0, help="seed of the case generator")
    parser.add_argument("--trace", action="store_true", help="print each case before it runs")
    args = parser.parse_args()
    result = run(args.cases, args.seed, args.trace)
    print(json.dumps(result, indent=1))
    raise SystemExit(1 if result["panics"] else 0)


if __name__ == "__main__":
    main()
