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
step "cargo test";            cargo test --quiet
step "maturin develop";       maturin develop --release --quiet 2>&1 | tail -n 2
step "ruff check";            ruff check python tests benchmarks
step "ruff format --check";   ruff format --check python tests benchmarks
step "mypy";                  mypy
step "stubtest";              python -m mypy.stubtest cqdt._native cqdt._relabel cqdt._kernels
step "wheel";                 bash scripts/check_wheel.sh
step "pytest";                python -m pytest -q "$@"
# The kernel and learning tests again on the portable numeric path: the Rust kernels'
# portable loops, no bf16 autocast, rayon, and torch's AVX2 kernels, i.e. what an
# AVX2-only CPU computes. On a CPU with no AVX-512 or AMX at all that is what the run
# above already did, so it is not repeated there.
step "pytest (portable numeric path)"
if grep -qE '^flags.* (avx512[a-z0-9_]*|amx[a-z0-9_]*)( |$)' /proc/cpuinfo 2>/dev/null; then
    CQDT_KERNELS=portable ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2 \
        python -m pytest -q -m numeric "$@"
else
    echo "this CPU has no AVX-512 or AMX: its default path is the portable one (tested above)"
fi
