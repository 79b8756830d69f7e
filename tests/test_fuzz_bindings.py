"""Hostile arguments never panic the Rust core or abort the process: a bounded share of
benchmarks/fuzz_bindings.py (the benchmark runs >= 1M cases), plus the two panics it found."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from cli_env import cli_env

from cqdt import _kernels, _relabel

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
    assert result["bindings"] == 23
    reached = {k.split(":")[0] for k, v in result["outcomes"].items() if k.endswith(": ok")}
    # every binding also ran on valid input (the team bridge's needs a system libgomp)
    assert len(reached) == result["bindings"] - (_installed("gomp") is None)


def test_aliased_kernel_buffers_are_an_error_not_a_panic() -> None:
    x = np.ones(16, np.float32)
    shared = np.empty(2, np.float32)
    gamma, beta = np.ones(8, np.float32), np.zeros(8, np.float32)
    with pytest.raises(ValueError, match="shared with another argument"):
        _kernels.layer_norm(x, 8, gamma, beta, 1e-5, np.empty_like(x), shared, shared)
    frozen = np.empty_like(x)
    frozen.flags.writeable = False
    with pytest.raises(ValueError, match="not writable"):
        _kernels.dropout_apply(x, frozen, 0.1, 0)


def test_the_team_bridge_takes_a_library_never_an_address() -> None:
    from cqdt import runtime

    was, chosen = _kernels.uses_openmp_team(), runtime._team_chosen
    try:
        for host, why in (
            ("libcqdt-no-such-library.so", "not loaded"),
            ("libc.so.6", "links no OpenMP runtime"),
            ("", "must name a library"),
        ):
            with pytest.raises(ValueError, match=why):
                _kernels.use_openmp_team(host)
        with pytest.raises(ValueError, match="NUL"):
            _kernels.use_openmp_team("lib\0gomp")
        with pytest.raises(TypeError):  # an address is not a library
            _kernels.use_openmp_team(12345)  # type: ignore[arg-type]
        assert _kernels.uses_openmp_team() == was  # refusals change nothing
        _kernels.use_rayon()
        assert not _kernels.uses_openmp_team()
        if runtime.share_openmp_team(True):  # torch's own runtime, found through torch._C
            assert _kernels.uses_openmp_team() and not runtime.portable_kernels()
            assert runtime.openmp_team_refusal() is None
    finally:  # leave the process's team as it was
        runtime.share_openmp_team(was)
        runtime._team_chosen = chosen


TEAM_PROBE = """
import ctypes, json, sys
from cqdt import _kernels
host, load = sys.argv[1], sys.argv[2:]
if host == "torch":
    import torch
    from cqdt.runtime import openmp_team_host
    host = openmp_team_host()
for path in load:
    ctypes.CDLL(path)
try:
    found = _kernels.use_openmp_team(host)
except ValueError as err:
    found = "refused: " + str(err)
print(json.dumps({"found": found, "uses": _kernels.uses_openmp_team(),
                  "loaded": _kernels.loaded_openmp_runtimes()}))
"""


def _team_probe(host: str, *load: str) -> dict[str, Any]:
    """A fresh process loads `load`, asks for the team of `host` ("torch": torch's)."""
    done = subprocess.run(
        [sys.executable, "-c", TEAM_PROBE, host, *load],
        capture_output=True,
        text=True,
        check=True,
        env={**cli_env(), "CQDT_KERNELS": "auto"},
    )
    result: dict[str, Any] = json.loads(done.stdout.splitlines()[-1])
    return result


def _installed(name: str) -> str | None:
    """Full path of the system's lib<name> (ldconfig's cache), so that loading it maps that
    file even where a library of the same soname is loaded already."""
    try:
        cache = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True).stdout
    except OSError:
        return None
    for line in cache.splitlines():
        if line.strip().startswith(f"lib{name}.so") and "=>" in line:
            return line.split("=>")[-1].strip()
    return None


@pytest.mark.parametrize("name", ["gomp", "iomp5", "omp"])
def test_each_openmp_runtime_lends_its_team_where_installed(name: str) -> None:
    # libgomp, and libiomp5 / libomp through their GOMP_ compatibility layer.
    path = _installed(name)
    if path is None:
        pytest.skip(f"lib{name} is not installed here")
    result = _team_probe(path, path)
    assert result["uses"] is True, result
    assert result["found"] == path or Path(result["found"]).resolve() == Path(path).resolve()


def test_two_openmp_runtimes_keep_rayon_rather_than_guess() -> None:
    # torch's libgomp and a second one from another file: which one torch's code is bound
    # to cannot be read from outside, so the kernels keep rayon and say why.
    system = _installed("gomp")
    alone = _team_probe("torch")
    if system is None or not alone["uses"]:
        pytest.skip(f"needs torch on libgomp and a system libgomp ({alone})")
    result = _team_probe("torch", system)
    if len(result["loaded"]) < 2:
        pytest.skip(f"the system's libgomp is torch's own file here: {result['loaded']}")
    assert result["uses"] is False, result
    assert "several OpenMP runtimes are loaded" in result["found"], result


def test_the_sampler_validates_and_owns_its_table() -> None:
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
        _relabel.WindowSampler(arrays, k, False, 0)
    arrays["source"] = np.array([0, 1])
    sampler = _relabel.WindowSampler(arrays, k, False, 0)
    arrays["source"][1] = 5  # the sampler owns its copy of the table
    sampler.sample_into(0, out, 1)
    assert out["mask"].sum() > 0
    with pytest.raises(ValueError, match="shared with another buffer"):
        sampler.sample_into(0, {**out, "costs": out["rewards"]}, 1)
