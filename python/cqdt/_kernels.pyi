"""Typed stubs of `cqdt._kernels`: the CDT trainer's fused CPU kernels (crates/kernels, bound
in crates/python/src/kernels.rs), a submodule of the extension `cqdt._native`."""

from typing import Any

import numpy as np
import numpy.typing as npt

_F32 = npt.NDArray[np.float32]

__all__ = [
    "avx512_features",
    "dropout_apply",
    "force_portable_kernels",
    "kernel_path",
    "layer_norm",
    "layer_norm_backward",
    "loaded_openmp_runtimes",
    "softmax_dropout",
    "softmax_dropout_backward",
    "use_openmp_team",
    "use_rayon",
    "uses_openmp_team",
]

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
def use_openmp_team(host: str) -> str: ...  # the runtime's path; ValueError if refused
def use_rayon() -> None: ...
def loaded_openmp_runtimes() -> list[str]: ...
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
