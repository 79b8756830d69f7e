"""A bounded share of benchmarks/fault_injection.py: kill -9 at a random point of `critics`
and of `collect`, rerun, and the result is bit-identical with no temporary file left
(train and sweep have their own kill tests; the benchmark runs >= 20 points over all four)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "fault_injection.py"


@pytest.mark.slow
def test_kill_minus_nine_then_rerun_is_bit_identical() -> None:
    spec = importlib.util.spec_from_file_location("fault_injection", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["fault_injection"] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    chosen = [t for t in module.TARGETS if t.name in ("critics", "collect")]
    result = module.inject(2, seed=1, targets=chosen)
    assert result["failures"] == [], result
    assert result["identical"] == 2
    assert result["killed"] == 2  # both runs were really interrupted, not finished first
