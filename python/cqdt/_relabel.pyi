"""Typed stubs of `cqdt._relabel`: the data path's bindings (crates/python/src/relabel.rs,
over crates/relabel), a submodule of the extension `cqdt._native`."""

from typing import Any, final

import numpy as np
import numpy.typing as npt

_F32 = npt.NDArray[np.float32]
_F64 = npt.NDArray[np.float64]
_I64 = npt.NDArray[np.int64]
_Bool = npt.NDArray[np.bool_]

__all__ = [
    "WindowSampler",
    "__version__",
    "augment_osrl",
    "augment_paper",
    "consistent_windows",
    "discounted_returns_to_go",
    "episode_offsets",
    "find_non_finite",
    "label_trajectories",
    "near_frontier_pick",
    "pareto_frontier",
    "returns_to_go",
    "select_kappa",
]
__version__: str

def episode_offsets(terminals: _Bool, timeouts: _Bool, drop_tail: bool) -> tuple[_I64, int]: ...
def returns_to_go(values: _F32, offsets: _I64, num_threads: int = 0) -> _F32: ...
def discounted_returns_to_go(
    values: _F32, offsets: _I64, gamma: float, num_threads: int = 0
) -> _F64: ...
def label_trajectories(
    rewards: _F32,
    costs: _F32,
    q_r: _F32,
    q_c: _F32,
    offsets: _I64,
    mode: str,
    num_threads: int = 0,
    ctg_floor: str = "none",
) -> tuple[_F32, _F32, _I64, _I64]: ...
def select_kappa(q_c_first: _F32, cost_returns: _F32) -> _I64: ...
def pareto_frontier(returns: _F32, cost_returns: _F32, kappas: _F64) -> tuple[_F64, _I64]: ...
def augment_paper(
    returns: _F32,
    cost_returns: _F32,
    n_samples: int,
    seed: int,
    num_threads: int = 0,
    delta: float | None = None,
) -> tuple[_I64, _F64, _F64]: ...
def near_frontier_pick(
    returns: _F32, cost_returns: _F32, kappas: _F64, u: _F64, delta: float
) -> _I64: ...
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
def find_non_finite(values: _F32, num_threads: int = 0) -> int | None: ...

@final
class WindowSampler:
    """The trajectory table validated once; batches gathered into caller buffers."""

    def __new__(
        cls,
        arrays: dict[str, Any],
        k: int,
        full_windows: bool,
        seed: int,
        weights: _F64 | None = None,
    ) -> WindowSampler: ...
    @property
    def n_traj(self) -> int: ...
    def sample_into(self, batch_index: int, out: dict[str, Any], num_threads: int = 0) -> None: ...
