"""The environment for running `python -m cqdt.cli` in a subprocess from the tests: this
checkout's package first on the path, whatever is installed."""

from __future__ import annotations

import os
from pathlib import Path

import cqdt


def cli_env() -> dict[str, str]:
    env = dict(os.environ)
    src = str(Path(cqdt.__file__).resolve().parents[1])
    env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    return env
