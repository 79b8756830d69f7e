"""Typed stubs of the Rust extension `cqdt._relabel` (see crates/relabel/src/python/)."""

from typing import Any

import numpy as np
import numpy.typing as npt

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
Bool = npt.NDArray[np.bool_]

__version__: str

def episode_offsets(terminals: Bool, timeouts: Bool, drop_tail: bool) -> tuple[I64, int]: ...
def returns_to_go(values: F32, offsets: I64, num_threads: int = 0) -> F32: ...
def label_trajectories(
    rewards: F32,
    costs: F32,
    q_r: F32,
    q_c: F32,
    offsets: I64,
    mode: str,
    num_threads: int = 0,
) -> tuple[F32, F32, I64, I64]: ...
def select_kappa(q_c_first: F32, cost_returns: F32) -> I64: ...
def pareto_frontier(returns: F32, cost_returns: F32, kappas: F64) -> tuple[F64, I64]: ...
def augment_paper(
    returns: F32, cost_returns: F32, n_samples: int, seed: int, num_threads: int = 0
) -> tuple[I64, F64, F64]: ...
def augment_osrl(
    returns: F32,
    cost_returns: F32,
    deg: int,
    max_rew_decrease: float,
    beta: float,
    augment_percent: float,
    max_reward: float,
    min_reward: float,
    seed: int,
) -> tuple[tuple[I64, F64, F64], int, int, F64]: ...
def consistent_windows(
    rewards: F32,
    costs: F32,
    rtg: F32,
    ctg: F32,
    offsets: I64,
    starts: I64,
    k: int,
    num_threads: int = 0,
) -> tuple[F32, F32, F32]: ...
def build_cdf(weights: F64) -> F64: ...
def find_non_finite(values: F32, num_threads: int = 0) -> int | None: ...
def dropout_apply(
    input: npt.NDArray[Any],
    out: npt.NDArray[Any],
    p: float,
    seed: int,
    residual: F32 | None = None,
    num_threads: int = 0,
) -> None: ...
def softmax_dropout(
    scores: npt.NDArray[Any],
    probs: F32,
    n: int,
    p: float,
    seed: int,
    num_threads: int = 0,
) -> None: ...
def softmax_dropout_backward(
    grad: npt.NDArray[Any],
    probs: F32,
    out: npt.NDArray[Any],
    n: int,
    p: float,
    seed: int,
    num_threads: int = 0,
) -> None: ...
def use_openmp_team(gomp_parallel: int) -> None: ...  # ValueError unless a loaded GOMP_parallel
def uses_openmp_team() -> bool: ...
def kernel_path() -> str: ...
def force_portable_kernels(portable: bool) -> None: ...
def avx512_features() -> list[str]: ...
def layer_norm(
    x: F32,
    d: int,
    gamma: F32,
    beta: F32,
    eps: float,
    out: npt.NDArray[Any],
    mean: F32,
    rstd: F32,
    num_threads: int = 0,
) -> None: ...
def layer_norm_backward(
    dy: npt.NDArray[Any],
    x: F32,
    d: int,
    gamma: F32,
    mean: F32,
    rstd: F32,
    dx: F32,
    dgamma: F32,
    dbeta: F32,
    num_threads: int = 0,
) -> None: ...
def validate_sampler(arrays: dict[str, Any]) -> None: ...
def sample_windows_into(
    arrays: dict[str, Any],
    cdf: F64 | None,
    k: int,
    full_windows: bool,
    seed: int,
    batch_index: int,
    out: dict[str, Any],
    num_threads: int = 0,
) -> None: ...
