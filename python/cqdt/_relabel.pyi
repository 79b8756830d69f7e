"""Typed stubs of the Rust extension `cqdt._relabel` (see crates/relabel/src/python/)."""

from typing import Any

import numpy as np
import numpy.typing as npt

_F32 = npt.NDArray[np.float32]
_F64 = npt.NDArray[np.float64]
_I64 = npt.NDArray[np.int64]
_Bool = npt.NDArray[np.bool_]

__all__ = [
    "__version__",
    "augment_osrl",
    "augment_paper",
    "avx512_features",
    "build_cdf",
    "consistent_windows",
    "dropout_apply",
    "episode_offsets",
    "find_non_finite",
    "force_portable_kernels",
    "kernel_path",
    "label_trajectories",
    "layer_norm",
    "layer_norm_backward",
    "pareto_frontier",
    "returns_to_go",
    "sample_windows_into",
    "select_kappa",
    "softmax_dropout",
    "softmax_dropout_backward",
    "use_openmp_team",
    "uses_openmp_team",
    "validate_sampler",
]
__version__: str

def episode_offsets(terminals: _Bool, timeouts: _Bool, drop_tail: bool) -> tuple[_I64, int]: ...
def returns_to_go(values: _F32, offsets: _I64, num_threads: int = 0) -> _F32: ...
def label_trajectories(
    rewards: _F32,
    costs: _F32,
    q_r: _F32,
    q_c: _F32,
    offsets: _I64,
    mode: str,
    num_threads: int = 0,
) -> tuple[_F32, _F32, _I64, _I64]: ...
def select_kappa(q_c_first: _F32, cost_returns: _F32) -> _I64: ...
def pareto_frontier(returns: _F32, cost_returns: _F32, kappas: _F64) -> tuple[_F64, _I64]: ...
def augment_paper(
    returns: _F32, cost_returns: _F32, n_samples: int, seed: int, num_threads: int = 0
) -> tuple[_I64, _F64, _F64]: ...
def augment_osrl(
    returns: _F32,
    cost_returns: _F32,
    deg: int,
    max_rew_decrease: float,
    beta: float,
    augment_percent: float,
    max_reward: float,
    min_reward: float,
    seed: int,
) -> tuple[tuple[_I64, _F64, _F64], int, int, _F64]: ...
def consistent_windows(
    rewards: _F32,
    costs: _F32,
    rtg: _F32,
    ctg: _F32,
    offsets: _I64,
    starts: _I64,
    k: int,
    num_threads: int = 0,
) -> tuple[_F32, _F32, _F32]: ...
def build_cdf(weights: _F64) -> _F64: ...
def find_non_finite(values: _F32, num_threads: int = 0) -> int | None: ...
def dropout_apply(
    input: npt.NDArray[Any],
    out: npt.NDArray[Any],
    p: float,
    seed: int,
    residual: _F32 | None = None,
    num_threads: int = 0,
) -> None: ...
def softmax_dropout(
    scores: npt.NDArray[Any],
    probs: _F32,
    n: int,
    p: float,
    seed: int,
    num_threads: int = 0,
) -> None: ...
def softmax_dropout_backward(
    grad: npt.NDArray[Any],
    probs: _F32,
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
    x: _F32,
    d: int,
    gamma: _F32,
    beta: _F32,
    eps: float,
    out: npt.NDArray[Any],
    mean: _F32,
    rstd: _F32,
    num_threads: int = 0,
) -> None: ...
def layer_norm_backward(
    dy: npt.NDArray[Any],
    x: _F32,
    d: int,
    gamma: _F32,
    mean: _F32,
    rstd: _F32,
    dx: _F32,
    dgamma: _F32,
    dbeta: _F32,
    num_threads: int = 0,
) -> None: ...
def validate_sampler(arrays: dict[str, Any]) -> None: ...
def sample_windows_into(
    arrays: dict[str, Any],
    cdf: _F64 | None,
    k: int,
    full_windows: bool,
    seed: int,
    batch_index: int,
    out: dict[str, Any],
    num_threads: int = 0,
) -> None: ...
