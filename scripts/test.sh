#!/usr/bin/env bash
# Run every check: Rust format/lint/tests, Python lint/format/types, and the pytest suite.
# Rebuilds the extension first so the Python tests exercise the current Rust code.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${CQDT_VENV:-$HOME/.cache/cqdt/venv}"
if [ ! -x "$VENV/bin/python" ]; then
    echo "test: no environment at $VENV; run scripts/setup.sh first" >&2
    exit 1
fi
# shellcheck disable=SC1091
source "$VENV/bin/activate"
export PYO3_PYTHON="$VENV/bin/python"
step() { printf '\n== %s\n' "$*"; }
step "cargo fmt --check";     cargo fmt --all --check
step "cargo clippy";          cargo clippy --all-targets -- -D warnings
step "cargo clippy (python)"; cargo clippy --features python -- -D warnings
step "cargo test";            cargo test --quiet
step "maturin develop";       maturin develop --release --quiet 2>&1 | tail -n 2
step "ruff check";            ruff check python tests benchmarks
step "ruff format --check";   ruff format --check python tests benchmarks
step "mypy";                  mypy
step "pytest";                python -m pytest -q "$@"
