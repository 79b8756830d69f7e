"""Grids of training runs (`cqdt sweep`) and the paper's tables from them (`cqdt report`).

`run_sweep(spec, out)` checks the spec, writes the dataset variants, trains each distinct
critic bank once, then every run, on Ray Tune or in sequence; rerunning it resumes.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from pathlib import Path
from typing import Any

from cqdt.errors import ConfigError
from cqdt.io import atomic_write_text, folder_lock, remove_orphan_temps
from cqdt.sweep.jobs import STATUS, is_done, read_status
from cqdt.sweep.plan import Plan, make_plan
from cqdt.sweep.runners import init_ray, ray_available, run_phase
from cqdt.sweep.spec import SweepSpec, load_spec

__all__ = ["SweepSpec", "load_spec", "make_plan", "run_sweep"]

log = logging.getLogger(__name__)


def _runner(name: str) -> str:
    if name == "auto":
        return "ray" if ray_available() else "local"
    if name == "ray" and not ray_available():
        raise ConfigError("Ray is not installed: pip install -e '.[ray]' (or pass --runner local)")
    if name not in ("ray", "local"):
        raise ConfigError(f"unknown runner {name!r}; choose auto, ray or local")
    return name


def _parallel(runner: str, cpus_per_run: int) -> int:
    if runner != "ray":
        return 1
    import ray

    resources: Any = ray.cluster_resources  # typed in some Ray releases, not in others
    return max(1, int(resources().get("CPU", 1)) // cpus_per_run)


def _check_not_stale(plan: Plan) -> None:
    """A run folder holding another config (the spec changed since) is an error before any
    run starts: its finished result would otherwise stand for the new config."""
    from cqdt.config import load_config
    from cqdt.presets import TrainConfig
    from cqdt.train import CONFIG, comparable_config

    stale = []
    for job in plan.runs:
        saved_path = Path(job["dir"]) / CONFIG
        if not saved_path.exists():
            continue
        saved = comparable_config(load_config(TrainConfig, saved_path).flat())
        wanted = comparable_config(job["config"])
        if saved != wanted:
            fields = sorted(k for k in set(saved) | set(wanted) if saved.get(k) != wanted.get(k))
            stale.append(f"{job['id']} ({', '.join(fields)})")
    if stale:
        raise ConfigError(
            f"{len(stale)} run folder(s) hold results of another config, e.g. {stale[0]}; the "
            "spec changed since they ran: use another --out, or delete those run folders"
        )


def _skip_orphans(plan: Plan) -> list[dict[str, Any]]:
    """Runs whose critic bank failed are recorded failed without running."""
    failed_banks = {
        job["dir"] for job in plan.critics if read_status(job["dir"]).get("state") != "done"
    }
    skipped = []
    for job in plan.runs:
        if job["config"]["critics_dir"] in failed_banks:
            status = {
                "id": job["id"],
                "kind": "train",
                "state": "failed",
                "errors": [f"its critic bank {job['config']['critics_dir']} failed"],
            }
            Path(job["dir"]).mkdir(parents=True, exist_ok=True)
            atomic_write_text(Path(job["dir"]) / STATUS, json.dumps(status, indent=2) + "\n")
            skipped.append(status)
    return skipped


def run_sweep(
    spec_path: str | Path,
    out: str | Path,
    *,
    runner: str = "auto",
    address: str | None = None,
    quiet: bool = False,
) -> dict[str, Any]:
    """Run (or resume) the sweep of `spec_path` into `out`; returns the summary.

    The summary (also `out/summary.json`) counts the runs done, lists the failed ones with
    their errors, and names the run folders of this grid (`run_dirs`, what its report reads).
    """
    spec = load_spec(spec_path)
    runner = _runner(runner)
    folder = Path(out).resolve()
    started = time.time()
    with folder_lock(folder):
        remove_orphan_temps(folder / "datasets")  # a variant file killed mid-write
        plan = make_plan(spec, folder)
        _check_not_stale(plan)
        if Path(spec_path).resolve() != (folder / "spec.toml").resolve():
            shutil.copyfile(spec_path, folder / "spec.toml")
        if runner == "ray":
            init_ray(address)
        parallel = _parallel(runner, spec.cpus_per_run)
        storage = folder / "ray"
        run_phase(
            "critics", plan.critics, runner=runner, parallel=parallel, storage=storage, quiet=quiet
        )
        skipped = _skip_orphans(plan) if plan.critics else []
        skip = {s["id"] for s in skipped}
        runs = [job for job in plan.runs if job["id"] not in skip]
        run_phase("runs", runs, runner=runner, parallel=parallel, storage=storage, quiet=quiet)
        summary = _summary(spec, plan, runner)
        summary["sessions"] = [*_sessions(folder), _session(started)]
        summary["wall_s"] = round(sum(x["wall_s"] for x in summary["sessions"]), 1)
        atomic_write_text(folder / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary


def _sessions(folder: Path) -> list[dict[str, Any]]:
    """The invocations recorded by earlier (resumed) runs of this sweep folder. Only an
    invocation that got to the end writes its record, so the wall time of a killed one
    is not counted."""
    try:
        sessions = json.loads((folder / "summary.json").read_text()).get("sessions", [])
    except (OSError, ValueError, AttributeError):
        return []
    return [x for x in sessions if isinstance(x, dict) and "wall_s" in x]


def _session(started: float) -> dict[str, Any]:
    """This invocation: when it ran, for how long, and which code ran it."""
    from cqdt import __version__
    from cqdt.runtime import code_commit

    now = time.time()
    return {
        "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(started)),
        "wall_s": round(now - started, 1),
        "commit": code_commit(),
        "version": __version__,
    }


def _summary(spec: SweepSpec, plan: Plan, runner: str) -> dict[str, Any]:
    failed = []
    for job in plan.critics + plan.runs:
        if not is_done(job):
            status = read_status(job["dir"])
            failed.append(
                {"id": job["id"], "kind": job["kind"], "errors": status.get("errors", [])}
            )
    return {
        "spec": spec.name,
        "runner": runner,
        "critics": len(plan.critics),
        "runs": len(plan.runs),
        "done": sum(is_done(job) for job in plan.runs),
        "failed": failed,
        "run_dirs": [job["dir"] for job in plan.runs],
    }
