"""One edge for process-wide state: torch's thread count, glibc's allocator thresholds and the
OpenMP team the Rust training kernels run on.

Why one place: these settings outlive any run and change every other user of the process.
Set from a trainer's constructor or from a forward pass's first kernel call, they surprised
whoever built a model or a trainer by hand (a notebook, a benchmark). Now the entry points
(`cqdt.train`, `cqdt.train_cpq`, and so the CLI and sweep jobs) call `apply` once, before
any work, and nothing below them touches process state. A model or trainer built by hand
gets torch's defaults and the kernels' own thread pool (the same results, at the speed of
those defaults) unless its caller applies a `Runtime` itself.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from cqdt import runtime
from cqdt.config import flatten


@dataclasses.dataclass(frozen=True)
class Runtime:
    """The process settings of one run: the fields of TrainConfig / CPQConfig that say them."""

    device: str = "auto"
    num_threads: int = 0  # 0: leave torch's own choice
    keep_freed_memory: bool = True  # CPU: glibc keeps freed blocks (runtime.keep_freed_memory)
    openmp_team: bool = True  # CPU: the Rust kernels run on torch's OpenMP team

    @classmethod
    def of(cls, cfg: Any, device: str | None = None) -> Runtime:
        """The settings a config (a dataclass, flat or nested) names; fields it lacks keep
        their defaults."""
        values = flatten(cfg)
        return cls(
            device=str(device if device is not None else values.get("device", "auto")),
            num_threads=int(values.get("num_threads", 0)),
            keep_freed_memory=bool(values.get("keep_freed_memory", True)),
        )


def apply(settings: Runtime) -> dict[str, Any]:
    """Set the process-wide state `settings` asks for; what was set, for logs and tests,
    with "device" the resolved `torch.device` (the run's device: callers use it).

    Threads are set when `num_threads` > 0. On CPU, the allocator keeps freed blocks when
    asked (never undone here: another run in the process may rely on it), and the Rust
    kernels join torch's OpenMP team unless the process has chosen already.
    """
    import torch

    from cqdt import _kernels

    device = runtime.resolve_device(settings.device)
    if settings.num_threads > 0:
        torch.set_num_threads(settings.num_threads)
    kept = False
    if device.type == "cpu":
        if settings.keep_freed_memory:
            kept = runtime.keep_freed_memory()
        if settings.openmp_team:
            runtime.share_openmp_team_unless_chosen()
    return {
        "device": device,
        "threads": torch.get_num_threads(),
        "keep_freed_memory": kept,
        "openmp_team": _kernels.uses_openmp_team(),
    }
