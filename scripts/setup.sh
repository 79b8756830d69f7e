#!/usr/bin/env bash
# Set up cqdt on a fresh machine: a virtual environment (created once per machine, so the
# large torch wheel is downloaded once) with cqdt installed editable, Rust extension built.
# CQDT_VENV overrides the environment's location.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${CQDT_VENV:-$HOME/.cache/cqdt/venv}"
if ! command -v cargo >/dev/null 2>&1; then
    echo "setup: cargo (Rust toolchain) is required to build the extension" >&2
    exit 1
fi
if [ ! -x "$VENV/bin/python" ]; then
    echo "setup: creating $VENV"
    python3 -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install --quiet --upgrade pip
"$VENV/bin/python" -m pip install --quiet -e ".[dev,ray]"
# DSRL's own reader, only to check in the tests that our files load in it. Its declared
# dependencies (safety-gymnasium, pygame 2.1) do not install on Python 3.11, and it needs
# none of them for bullet tasks, so it goes in without them.
"$VENV/bin/python" -m pip install --quiet --no-deps "dsrl==0.1.0"
"$VENV/bin/python" -c "import cqdt, cqdt._relabel, cqdt._kernels; print('setup: cqdt', cqdt.__version__, 'ready in', '$VENV')"
