"""Process-wide run helpers: device choice, seeding, CPU feature detection."""

from __future__ import annotations

import os
import random
from typing import Any

import numpy as np


def resolve_device(device: str = "auto") -> Any:
    """Return a `torch.device`; "auto" picks CUDA when present, else CPU."""
    import torch

    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def seed_everything(seed: int) -> None:
    """Seed Python, NumPy's legacy global RNG (pybullet resets use it) and torch."""
    import torch

    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)


def cpu_supports_bf16() -> bool:
    """True when this CPU has native bf16 matmul (AMX-BF16 or AVX512-BF16); detected."""
    try:
        with open("/proc/cpuinfo") as fh:
            flags = fh.read()
    except OSError:
        return False
    return "amx_bf16" in flags or "avx512_bf16" in flags


def default_num_threads() -> int:
    """Threads for the Rust core: `CQDT_NUM_THREADS` or all cores."""
    env = os.environ.get("CQDT_NUM_THREADS")
    if env:
        return max(1, int(env))
    return os.cpu_count() or 1
