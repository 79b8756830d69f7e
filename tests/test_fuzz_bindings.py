"""Hostile arguments never panic the Rust core or abort the process: a bounded share of
benchmarks/fuzz_bindings.py (the benchmark runs >= 1M cases), plus the two panics it found."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from cli_env import cli_env

from cqdt import _relabel

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "fuzz_bindings.py"


def test_twenty_thousand_hostile_cases_end_without_a_panic() -> None:
    done = subprocess.run(
        [sys.executable, str(SCRIPT), "--cases", "20000", "--seed", "3"],
        capture_output=True,
        text=True,
        timeout=300,
        env=cli_env(),
    )
    assert done.returncode == 0, done.stderr[-2000:]  # an abort would be a signal code
    result = json.loads(done.stdout)
    assert result["panics"] == 0 and result["cases"] == 20000
    assert result["bindings"] == 22
    reached = {k.split(":")[0] for k, v in result["outcomes"].items() if k.endswith(": ok")}
    assert len(reached) == result["bindings"]  # every binding also ran on valid input


def test_aliased_kernel_buffers_are_an_error_not_a_panic() -> None:
    x = np.ones(16, np.float32)
    shared = np.empty(2, np.float32)
    gamma, beta = np.ones(8, np.float32), np.zeros(8, np.float32)
    with pytest.raises(ValueError, match="shared with another argument"):
        _relabel.layer_norm(x, 8, gamma, beta, 1e-5, np.empty_like(x), shared, shared)
    frozen = np.empty_like(x)
    frozen.flags.writeable = False
    with pytest.raises(ValueError, match="not writable"):
        _relabel.dropout_apply(x, frozen, 0.1, 0)


def test_the_team_bridge_refuses_any_address_but_gomp_parallel() -> None:
    import ctypes

    from cqdt import runtime

    was, chosen = _relabel.uses_openmp_team(), runtime._team_chosen
    try:
        for address in (1, 12345, 2**40, id(object()), ctypes.addressof(ctypes.c_int(0))):
            with pytest.raises(ValueError, match="not the address of a loaded GOMP_parallel"):
                _relabel.use_openmp_team(address)
        libc = ctypes.CDLL(None)
        with pytest.raises(ValueError):  # a real function, but not GOMP_parallel
            _relabel.use_openmp_team(ctypes.cast(libc.malloc, ctypes.c_void_p).value)
        assert _relabel.uses_openmp_team() == was  # refusals change nothing
        _relabel.use_openmp_team(0)  # back to rayon is always allowed
        assert not _relabel.uses_openmp_team()
        if runtime._gomp_parallel() is not None:  # the real address is accepted
            runtime.share_openmp_team(True)
            assert _relabel.uses_openmp_team() == (not runtime.portable_kernels())
    finally:  # leave the process's team as it was
        runtime.share_openmp_team(was)
        runtime._team_chosen = chosen


def test_the_raw_gather_validates_its_table() -> None:
    n = 6
    f = np.zeros(n, np.float32)
    arrays = {
        "observations": np.zeros((n, 2), np.float32),
        "actions": np.zeros((n, 1), np.float32),
        "rewards": f,
        "costs": f,
        "offsets": np.array([0, 3, 6]),
        "rtg_labels": np.zeros(2 * n, np.float32),
        "ctg_labels": np.zeros(2 * n, np.float32),
        "source": np.array([0, 5]),  # raw trajectory 5 does not exist
        "label_start": np.array([0, 3]),
        "delta_rtg": np.zeros(2, np.float32),
        "delta_ctg": np.zeros(2, np.float32),
    }
    b, k = 2, 2
    out = {
        key: np.empty(shape, np.int64 if key == "timesteps" else np.float32)
        for key, shape in {
            "states": (b, k, 2),
            "actions": (b, k, 1),
            "returns_to_go": (b, k),
            "costs_to_go": (b, k),
            "rewards": (b, k),
            "costs": (b, k),
            "timesteps": (b, k),
            "mask": (b, k),
            "episode_cost": (b,),
        }.items()
    }
    from cqdt.errors import InvalidDatasetError

    with pytest.raises(InvalidDatasetError, match="source"):
        _relabel.sample_windows_into(arrays, None, k, False, 0, 0, out, 1)
