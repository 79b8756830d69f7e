"""kill -9 at random points of `collect`, `critics`, `train` and `sweep`, then rerun the same
command: the result must be bit-identical to an uninterrupted run, every file must load,
and no temporary file may be left behind.

    python benchmarks/fault_injection.py --points 24 --seed 0     # prints JSON; exit 1 on a miss

Each target is a small real job (toy or a few thousand CarCircle steps). Kill times are
drawn uniformly over 25-70% of the uninterrupted run's wall time (past the imports), so
they land in the middle of writes and checkpoints. The suite runs a point of two targets.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SRC = str(Path(__file__).resolve().parents[1] / "python")
SWEEP_SPEC = """
[shared]
preset = "toy"
episodes = 1
critics_seed = 0
[shared.overrides]
update_steps = 60
checkpoint_every = 10
cpq_preset = "smoke"
device = "cpu"
[grid]
tasks = ["toy"]
algos = ["cdt", "cqdt"]
seeds = [0]
"""


def _cqdt(*args: str) -> list[str]:
    return [sys.executable, "-m", "cqdt.cli", *args]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = SRC + os.pathsep + env.get("PYTHONPATH", "")
    env["CQDT_NUM_THREADS"] = "1"
    return env


def _model_digest(path: Path, key: str) -> str:
    import torch

    from cqdt.checkpoint import payload_digest

    state = torch.load(path, map_location="cpu", weights_only=True)
    part = state["trainer"] if key == "trainer" else state
    return payload_digest({"model": part["model"], "step": part["step"]})


@dataclass(frozen=True)
class Target:
    """A command that writes into `out`, and the digest of what it finally wrote."""

    name: str
    command: Callable[[Path, Path], list[str]]  # (work dir, out) -> argv
    digest: Callable[[Path], str]


def _toy_file(work: Path) -> Path:
    from cqdt.data import toy
    from cqdt.data.dsrl import save_dsrl

    path = work / "toy.hdf5"
    if not path.exists():
        save_dsrl(path, toy.generate_toy_dataset())
    return path


def _sweep_spec(work: Path) -> Path:
    path = work / "spec.toml"
    path.write_text(SWEEP_SPEC)
    return path


def _file_digest(path: Path) -> str:
    from cqdt.data.dsrl import load_dsrl
    from cqdt.data.fingerprint import content_hash

    return content_hash(load_dsrl(path))


def _train_digest(out: Path) -> str:
    evals = json.loads((out / "eval.json").read_text())["results"]
    return _model_digest(out / "checkpoint.pt", "trainer") + json.dumps(evals, sort_keys=True)


def _sweep_digest(out: Path) -> str:
    from cqdt.sweep.report import load_results, render

    return render(load_results(out))[0]


TARGETS = [
    Target(
        "train",
        lambda work, out: _cqdt(
            "train",
            "--quiet",
            "--preset",
            "toy",
            "--task",
            "toy",
            "--algo",
            "cdt",
            "--update-steps",
            "300",
            "--checkpoint-every",
            "25",
            "--device",
            "cpu",
            "--num-threads",
            "1",
            "--eval-episodes",
            "2",
            "--out",
            str(out),
        ),
        _train_digest,
    ),
    Target(
        "critics",
        lambda work, out: _cqdt(
            "critics",
            "--quiet",
            "--dataset",
            str(_toy_file(work)),
            "--kappas",
            "10",
            "60",
            "--episode-len",
            "5",
            "--preset",
            "cpu-small",
            "--update-steps",
            "400",
            "--vae-steps",
            "100",
            "--checkpoint-every",
            "50",
            "--threads",
            "1",
            "--device",
            "cpu",
            "--out",
            str(out),
        ),
        lambda out: _model_digest(out / "checkpoint.pt", "state"),
    ),
    Target(
        "collect",
        lambda work, out: _cqdt(
            "collect",
            "--quiet",
            "--task",
            "CarCircle",
            "--budget-steps",
            "6000",
            "--chunk-steps",
            "600",
            "--max-trajectories",
            "0",
            "--out",
            str(out / "cc.hdf5"),
        ),
        lambda out: _file_digest(out / "cc.hdf5"),
    ),
    Target(
        "sweep",
        lambda work, out: _cqdt(
            "sweep",
            "--quiet",
            str(_sweep_spec(work)),
            "--out",
            str(out),
            "--runner",
            "local",
            "--no-report",
        ),
        _sweep_digest,
    ),
]


def leftovers(folder: Path) -> list[str]:
    """Temporary files of atomic writes still lying anywhere under `folder`."""
    return sorted(str(p) for p in folder.rglob(".*.tmp"))


def run_to_end(argv: list[str]) -> float:
    t0 = time.monotonic()
    done = subprocess.run(argv, env=_env(), capture_output=True, text=True, timeout=900)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed: {done.stderr[-1500:]}")
    return time.monotonic() - t0


def kill_at(argv: list[str], delay: float) -> bool:
    """Start `argv`, kill -9 it after `delay` s; False if it finished first."""
    proc = subprocess.Popen(argv, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        proc.wait(timeout=delay)
        return False
    except subprocess.TimeoutExpired:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        return True


def inject(points: int, seed: int, targets: list[Target] | None = None) -> dict[str, object]:
    """`points` kills spread round-robin over the targets; returns what each gave."""
    rng = np.random.default_rng(seed)
    targets = targets or TARGETS
    results = []
    with tempfile.TemporaryDirectory(prefix="cqdt-faults-") as tmp:
        root = Path(tmp)
        refs = {}
        for t in targets:
            work = root / t.name
            work.mkdir()
            wall = run_to_end(t.command(work, work / "ref"))
            refs[t.name] = (t.digest(work / "ref"), wall)
        for i in range(points):
            t = targets[i % len(targets)]
            work, out = root / t.name, root / t.name / f"kill{i}"
            ref, wall = refs[t.name]
            delay = float(rng.uniform(0.25, 0.7) * wall)  # past start-up, well before the end
            killed = kill_at(t.command(work, out), delay)
            run_to_end(t.command(work, out))
            same = t.digest(out) == ref
            left = leftovers(out)
            results.append(
                {
                    "target": t.name,
                    "kill_at_s": round(delay, 2),
                    "killed": killed,
                    "identical": same,
                    "leftover_temps": left,
                }
            )
    bad = [r for r in results if not r["identical"] or r["leftover_temps"]]
    return {
        "points": points,
        "killed": sum(bool(r["killed"]) for r in results),
        "identical": sum(bool(r["identical"]) for r in results),
        "failures": bad,
        "reference_wall_s": {k: round(v[1], 1) for k, v in refs.items()},
        "results": results,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description="kill -9 fault injection")
    parser.add_argument("--points", type=int, default=24, help="kill points (round-robin)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill times")
    parser.add_argument("--targets", nargs="+", default=None, help="subset of targets")
    args = parser.parse_args()
    chosen = [t for t in TARGETS if args.targets is None or t.name in args.targets]
    result = inject(args.points, args.seed, chosen)
    print(json.dumps(result, indent=1))
    raise SystemExit(1 if result["failures"] else 0)


if __name__ == "__main__":
    main()
