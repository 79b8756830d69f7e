"""Process-wide run helpers: device choice, seeding, CPU feature detection, kernel path."""

from __future__ import annotations

import functools
import os
import random
from typing import Any

import numpy as np


def resolve_device(device: str = "auto") -> Any:
    """Return a `torch.device`; "auto" picks CUDA when present, else CPU."""
    import torch

    from cqdt.errors import ConfigError

    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except RuntimeError as err:
        raise ConfigError(f"device {device!r} is not a torch device ({err})") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device {device!r}: this machine has no CUDA GPU (use cpu or auto)")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise ConfigError(f"device {device!r}: only {torch.cuda.device_count()} CUDA GPU(s)")
    return dev


def seed_everything(seed: int) -> None:
    """Seed Python, NumPy's legacy global RNG (pybullet resets use it) and torch."""
    import torch

    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)


#: Selects the numeric path of the CPU code: `auto` (default) or `portable`.
KERNELS_ENV = "CQDT_KERNELS"
_KERNEL_MODES = ("auto", "portable")


def kernels_mode() -> str:
    """`CQDT_KERNELS`: `auto` (default: the fastest path this CPU has) or `portable`.

    Why: the AVX-512/bf16 path and the portable one round differently, so a result can
    depend on the CPU a run lands on. `portable` makes any x86-64 CPU compute what an
    AVX2-only one computes: the Rust kernels' portable loops, no bf16 autocast, and
    rayon in place of torch's OpenMP team. (torch picks its own kernels by ISA too: set
    `ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2` with it, before torch is imported,
    to match torch's side as well; scripts/test.sh does.)
    """
    value = os.environ.get(KERNELS_ENV, "auto").strip().lower() or "auto"
    if value not in _KERNEL_MODES:
        from cqdt.errors import ConfigError

        raise ConfigError(f"{KERNELS_ENV}={value!r}: expected one of {', '.join(_KERNEL_MODES)}")
    return value


def portable_kernels() -> bool:
    """Whether `CQDT_KERNELS=portable` forces the portable numeric path."""
    return kernels_mode() == "portable"


def cpu_flags() -> frozenset[str]:
    """The CPU's feature flags as /proc/cpuinfo spells them (empty where unreadable)."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("flags"):
                    return frozenset(line.split(":", 1)[1].split())
    except OSError:
        pass
    return frozenset()


def cpu_supports_bf16() -> bool:
    """True when this CPU has native bf16 matmul (AMX-BF16 or AVX512-BF16) and the
    portable path is not forced: what `bf16="auto"` and `amp="auto"` autocast on."""
    if portable_kernels():
        return False
    flags = cpu_flags()
    return "amx_bf16" in flags or "avx512_bf16" in flags


def kernel_path() -> str:
    """The loops the Rust training kernels run: "avx512" (every feature they are compiled
    for is present and the portable path is not forced) or "portable"."""
    from cqdt import _kernels

    kernels_mode()  # a bad CQDT_KERNELS value is an error here, not a silent "auto"
    return _kernels.kernel_path()


def numeric_path() -> dict[str, object]:
    """What decides this process's rounding, for benchmark and result records."""
    import torch

    from cqdt import _kernels

    flags = cpu_flags()
    return {
        "kernels_mode": kernels_mode(),
        "rust_kernels": kernel_path(),
        "bf16_autocast": cpu_supports_bf16(),
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "onednn_max_cpu_isa": os.environ.get("ONEDNN_MAX_CPU_ISA", ""),
        "avx512": all(f in flags for f in _kernels.avx512_features()),
    }


def default_num_threads() -> int:
    """Threads for the Rust core: `CQDT_NUM_THREADS` or all cores."""
    env = os.environ.get("CQDT_NUM_THREADS")
    if env:
        return max(1, int(env))
    return os.cpu_count() or 1


# glibc mallopt parameters (malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_KEEP_BYTES = 1 << 30
# The ceiling of glibc's dynamic mmap threshold on 64-bit (DEFAULT_MMAP_THRESHOLD_MAX): where
# a long run's threshold settles by default, with the trim threshold at twice it.
_GLIBC_STEADY_BYTES = 32 << 20


@functools.cache
def _mallopt() -> Any:
    """glibc's `mallopt`, or None where there is none (looked up once: `find_library` may
    run `ldconfig`)."""
    import ctypes
    import ctypes.util

    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        return ctypes.CDLL(name).mallopt
    except (OSError, AttributeError):
        return None


def keep_freed_memory(enabled: bool = True) -> bool:
    """Make glibc keep freed blocks of up to 1 GiB for reuse instead of unmapping them.

    Why: a training step allocates and frees the same large activations every time. By
    default glibc serves blocks over its mmap threshold (at most 32 MiB) with fresh
    mappings and returns freed heap tops to the kernel, so each step faults in and the
    kernel zero-fills its activations again: about 5000 page faults per CDT step at batch
    256, and about 100 with this (measured). The process keeps its peak working set.
    Process-wide. `enabled=False` sets the values glibc's own dynamic thresholds settle at
    in a long run (32 MiB to map, 64 MiB to trim): once `mallopt` has been called glibc
    no longer adjusts them itself, and its initial 128 KiB would be slower than its
    defaults ever are. Returns False where there is no glibc (nothing is changed).
    """
    mallopt = _mallopt()
    if mallopt is None:
        return False
    mmap_threshold = _KEEP_BYTES if enabled else _GLIBC_STEADY_BYTES
    trim_threshold = 2 * (_KEEP_BYTES if enabled else _GLIBC_STEADY_BYTES)
    return bool(mallopt(_M_MMAP_THRESHOLD, mmap_threshold)) and bool(
        mallopt(_M_TRIM_THRESHOLD, trim_threshold)
    )


_team_chosen = False
_team_refusal: str | None = None


def share_openmp_team(enabled: bool = True) -> bool:
    """Run the Rust training kernels (dropout, attention softmax) on torch's OpenMP team.

    Why: after each CPU op torch's OpenMP workers spin for milliseconds waiting for the
    next one. A rayon pool started between two ops shares the cores with them, and on a
    2-core machine the kernels ran about 2x slower inside a training step than alone
    (measured); on torch's own team they find its workers awake. The Rust side finds the
    team through torch's own extension module (`openmp_team_host`), so no function
    address passes through Python; it accepts libgomp, libiomp5 and libomp, and keeps
    rayon when torch has no OpenMP runtime, on other systems than Linux, and when several
    runtimes are loaded (then it cannot know which one torch's code is bound to).
    Process-wide; results are the same either way. Returns whether the team is used.
    Under `CQDT_KERNELS=portable` the kernels keep rayon whatever `enabled` says.
    """
    global _team_chosen, _team_refusal
    from cqdt import _kernels

    _team_chosen = True
    _team_refusal = None
    if enabled and not portable_kernels():
        try:
            _kernels.use_openmp_team(openmp_team_host())
            return True
        except ValueError as err:  # the reason stays readable for logs and tests
            _team_refusal = str(err)
    _kernels.use_rayon()
    return False


def share_openmp_team_unless_chosen() -> None:
    """`share_openmp_team()`, unless the process has already called it (either way)."""
    if not _team_chosen:
        share_openmp_team()


def openmp_team_refusal() -> str | None:
    """Why the last `share_openmp_team(True)` kept rayon (None if it did not refuse)."""
    return _team_refusal


def openmp_team_host() -> str:
    """The library through which the Rust side looks up torch's OpenMP runtime: torch's
    extension module `torch._C`, loaded by `import torch`, whose dependencies include it."""
    import torch

    return str(torch._C.__file__)


def code_commit() -> str | None:
    """The git commit of the cqdt code this process runs (its source tree's HEAD, with
    "+dirty" when tracked files differ from it), or None for an installed package."""
    import subprocess

    here = os.path.dirname(os.path.abspath(__file__))
    try:
        head = subprocess.run(
            ["git", "-C", here, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10
        )
        if head.returncode != 0:
            return None
        dirty = subprocess.run(
            ["git", "-C", here, "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    commit = head.stdout.strip()
    return f"{commit}+dirty" if dirty.stdout.strip() else commit
