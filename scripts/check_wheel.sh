#!/usr/bin/env bash
# Build the release wheel and check that it works without the source tree or Rust: install
# it (no deps, no index) into a fresh venv that borrows only the third-party packages of
# the dev venv, then import the package from there, relabel the shipped dataset and run
# one CLI command on it. Called by scripts/test.sh; run it alone with the dev venv active.
set -euo pipefail
cd "$(dirname "$0")/.."
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
maturin build --release --quiet --out "$tmp/dist" 2>&1 | tail -n 1
wheel="$(ls "$tmp"/dist/cqdt-*.whl)"
case "$wheel" in *abi3*) ;; *) echo "wheel: $wheel is not abi3" >&2; exit 1 ;; esac
python -m venv "$tmp/venv"
"$tmp/venv/bin/python" -m pip install --quiet --no-deps --no-index "$wheel"
# third-party packages (numpy, torch, ...) from the dev venv; its cqdt is not on this path
# (the editable install's .pth file is not read for a directory added by another .pth)
deps="$(python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
site="$("$tmp/venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
echo "$deps" > "$site/_dev_deps.pth"
cd "$tmp"  # away from the source tree
"$tmp/venv/bin/python" - "$tmp" <<'PY'
import sys
import cqdt
from cqdt.data.dsrl import load_dsrl
from cqdt.pipeline import packaged_dataset

assert cqdt.__file__.startswith(sys.argv[1]), f"imported {cqdt.__file__}, not the wheel"
out = cqdt.relabel_dataset(load_dsrl(packaged_dataset("carcircle_small.hdf5")), mode="none")
print(f"wheel: cqdt {cqdt.__version__} from {cqdt.__file__}; {out.n_traj} trajectories after Algorithm 4")
PY
"$tmp/venv/bin/cqdt" dataset info "$("$tmp/venv/bin/python" -c \
    'from cqdt.pipeline import packaged_dataset; print(packaged_dataset("carcircle_small.hdf5"))')" \
    --no-plot > "$tmp/info.txt"  # (not piped into head: a closed pipe fails the CLI)
head -n 2 "$tmp/info.txt"
