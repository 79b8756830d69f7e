"""Which numeric path a process takes: the kernels' dispatch decision and the portable switch.

The AVX-512 kernels are compiled for avx512f/dq/bw/vl and must run only where the CPU has
all four; `CQDT_KERNELS=portable` must turn off every CPU-specific choice cqdt makes (Rust
loops, bf16 autocast, torch's OpenMP team), so an AVX-512 machine computes what an
AVX2-only one does. Both are process-wide, so the switch is checked in fresh processes.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from cqdt import _kernels
from cqdt.errors import ConfigError
from cqdt.runtime import cpu_flags, kernel_path, kernels_mode, numeric_path

pytestmark = pytest.mark.numeric

PROBE = """
import json, torch
from cqdt import _kernels, runtime, tuning
from cqdt.models import fast_ops
tuning.apply(tuning.Runtime(device="cpu"))  # what the training entry points do first
fast_ops.dropout(torch.ones(64, requires_grad=True), 0.5, True)
print(json.dumps({**runtime.numeric_path(), "team": _kernels.uses_openmp_team(),
                  "gomp": "OpenMP" in torch.__config__.parallel_info()
                  and len(_kernels.loaded_openmp_runtimes()) == 1}))
"""


def _probe(**env: str) -> dict[str, object]:
    full = {k: v for k, v in os.environ.items() if k != "CQDT_KERNELS"} | env
    out = subprocess.run(
        [sys.executable, "-c", PROBE], check=True, capture_output=True, text=True, env=full
    ).stdout
    result: dict[str, object] = json.loads(out.splitlines()[-1])
    return result


def test_avx512_loops_need_every_feature_they_are_compiled_for() -> None:
    features = _kernels.avx512_features()
    assert features == ["avx512f", "avx512dq", "avx512bw", "avx512vl"]
    flags = cpu_flags()
    if not flags:
        pytest.skip("no /proc/cpuinfo flags to compare with")
    expected = "avx512" if all(f in flags for f in features) else "portable"
    if kernels_mode() == "portable":
        expected = "portable"
    assert kernel_path() == expected, sorted(f for f in flags if f.startswith("avx"))


def test_the_portable_switch_turns_off_every_cpu_specific_choice() -> None:
    auto, portable = _probe(), _probe(CQDT_KERNELS="portable")
    assert portable["kernels_mode"] == "portable"
    assert portable["rust_kernels"] == "portable"
    assert portable["bf16_autocast"] is False
    assert portable["team"] is False  # rayon, not torch's OpenMP team
    assert auto["kernels_mode"] == "auto"
    assert auto["team"] == auto["gomp"]  # torch's team wherever torch runs on libgomp
    flags = cpu_flags()
    if flags:
        assert auto["bf16_autocast"] == ("amx_bf16" in flags or "avx512_bf16" in flags)
        assert auto["avx512"] == all(f in flags for f in _kernels.avx512_features())


def test_a_bad_switch_value_is_an_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CQDT_KERNELS", "avx9000")
    with pytest.raises(ConfigError, match="CQDT_KERNELS='avx9000'"):
        kernels_mode()
    with pytest.raises(ConfigError, match="CQDT_KERNELS"):
        numeric_path()


def test_both_kernel_paths_agree_with_a_numpy_softmax_and_layernorm() -> None:
    # In-process switch: on an AVX-512 CPU this compares the two loops; elsewhere both
    # calls take the portable one. Both must match the float64 reference.
    rng = np.random.default_rng(3)
    n, d = 40, 128
    scores = rng.standard_normal(n * 257).astype(np.float32)
    x = rng.standard_normal(d * 300).astype(np.float32)
    gamma, beta = (
        rng.standard_normal(d).astype(np.float32),
        rng.standard_normal(d).astype(np.float32),
    )
    s64 = scores.astype(np.float64).reshape(-1, n)
    want_p = np.exp(s64 - s64.max(1, keepdims=True))
    want_p /= want_p.sum(1, keepdims=True)
    x64 = x.astype(np.float64).reshape(-1, d)
    want_y = (x64 - x64.mean(1, keepdims=True)) / np.sqrt(x64.var(1, keepdims=True) + 1e-5)
    want_y = want_y * gamma + beta
    was = kernel_path()
    # force_portable_kernels(False) detects again and overrides CQDT_KERNELS, so the fast
    # call runs what the CPU has, even in the suite's portable leg.
    native = "avx512" if numeric_path()["avx512"] else "portable"
    try:
        for portable in (False, True):
            _kernels.force_portable_kernels(portable)
            w, p = scores.copy(), np.empty_like(scores)
            _kernels.softmax_dropout(w, p, n, 0.0, 1)
            np.testing.assert_allclose(p.reshape(-1, n), want_p, rtol=2e-6, atol=1e-7)
            y = np.empty_like(x)
            mean, rstd = np.empty(300, np.float32), np.empty(300, np.float32)
            _kernels.layer_norm(x, d, gamma, beta, 1e-5, y, mean, rstd)
            np.testing.assert_allclose(y.reshape(-1, d), want_y, rtol=1e-5, atol=1e-5)
            assert kernel_path() == ("portable" if portable else native)
    finally:
        _kernels.force_portable_kernels(was == "portable")


def test_the_cli_names_a_bad_switch_value_in_one_line(tmp_path) -> None:  # type: ignore[no-untyped-def]
    env = os.environ | {"CQDT_KERNELS": "fast"}
    out = subprocess.run(
        [sys.executable, "-m", "cqdt.cli", "dataset", "info", str(tmp_path / "x.hdf5")],
        capture_output=True,
        text=True,
        env=env,
    )
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [
        "cqdt dataset: error: CQDT_KERNELS='fast': expected one of auto, portable"
    ]
