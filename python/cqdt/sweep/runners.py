"""Who runs the jobs: Ray Tune (default; local Ray or a cluster at `address`) or, without
Ray, the same jobs one after another in this process. Both call `jobs.run_job` on the same
job dicts, so they write the same folders and the same results.

The driver keeps no state of its own: what is done is read back from the job folders, so a
driver killed at any point is restarted with the same command and redoes nothing finished.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from cqdt.errors import ConfigError
from cqdt.sweep.jobs import is_done, run_job

Job = dict[str, Any]


class Progress:
    """`sweep runs: 3/8 done · 1 running · 0 failed · ETA 2m10s` on stderr, per change."""

    def __init__(self, phase: str, total: int, done: int, parallel: int, quiet: bool) -> None:
        self.phase, self.total, self.done, self.parallel = phase, total, done, max(1, parallel)
        self.quiet = quiet
        self.running = 0
        self.failed: list[str] = []
        self.walls: list[float] = []
        self.show()

    def start(self) -> None:
        self.running += 1
        self.show()

    def finish(self, result: dict[str, Any]) -> None:
        self.running = max(0, self.running - 1)
        if result.get("state") == "done":
            self.done += 1
            self.walls.append(float(result.get("wall_s", 0.0)))
        else:
            self.failed.append(str(result.get("id")))
        self.show()

    def eta(self) -> str:
        left = self.total - self.done - len(self.failed)
        if not self.walls or left <= 0:
            return "?" if left > 0 else "0s"
        seconds = int(sum(self.walls) / len(self.walls) * left / self.parallel)
        return f"{seconds // 60}m{seconds % 60:02d}s" if seconds >= 60 else f"{seconds}s"

    def show(self) -> None:
        if not self.quiet:
            print(
                f"sweep {self.phase}: {self.done}/{self.total} done · {self.running} running · "
                f"{len(self.failed)} failed · ETA {self.eta()}",
                file=sys.stderr,
                flush=True,
            )


def run_local(jobs: Sequence[Job], progress: Progress) -> list[dict[str, Any]]:
    """The jobs in sequence, in this process."""
    results = []
    for job in jobs:
        progress.start()
        result = run_job(job)
        progress.finish(result)
        results.append(result)
    return results


def ray_available() -> bool:
    try:
        import ray  # noqa: F401
        from ray import tune  # noqa: F401
    except ImportError:
        return False
    return True


def init_ray(address: str | None) -> None:
    """Join the cluster at `address`, or start a local Ray on this machine's CPUs."""
    import ray

    if ray.is_initialized():
        return
    kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
    if address:
        ray.init(address=address, **kwargs)
    else:
        ray.init(**kwargs)


def run_ray(jobs: Sequence[Job], progress: Progress, storage: Path) -> list[dict[str, Any]]:
    """The jobs as one Tune grid, each trial asking for its job's CPUs and GPU fraction."""
    from ray import tune

    from cqdt.sweep.jobs import tune_trainable

    class Report(tune.Callback):
        def on_trial_start(self, iteration: int, trials: Any, trial: Any, **info: Any) -> None:
            progress.start()

        def on_trial_complete(self, iteration: int, trials: Any, trial: Any, **info: Any) -> None:
            progress.finish(dict(trial.last_result or {}))

        def on_trial_error(self, iteration: int, trials: Any, trial: Any, **info: Any) -> None:
            progress.finish({"id": trial.config["job"]["id"], "state": "failed"})

    first = jobs[0]
    resources = {"cpu": int(first["cpus"]), "gpu": float(first["gpus"])}
    tuner = tune.Tuner(
        tune.with_resources(tune_trainable, resources),
        param_space={"job": tune.grid_search(list(jobs))},
        run_config=tune.RunConfig(
            name=f"{progress.phase}-{time.strftime('%Y%m%d-%H%M%S')}",
            storage_path=str(storage.resolve()),
            verbose=0,
            callbacks=[Report()],
            # a worker that dies (not an exception: run_job catches those) is retried once
            failure_config=tune.FailureConfig(max_failures=1),
        ),
    )
    grid = tuner.fit()
    results = []
    for i in range(len(grid)):
        res = grid[i]
        if res.error is not None or not res.metrics:
            job = res.config["job"] if res.config else {}
            results.append({"id": job.get("id"), "state": "failed", "errors": [str(res.error)]})
        else:
            results.append(dict(res.metrics))
    return results


def run_phase(
    phase: str,
    jobs: Sequence[Job],
    *,
    runner: str,
    parallel: int,
    storage: Path,
    quiet: bool,
) -> list[dict[str, Any]]:
    """Run the unfinished `jobs` with `runner`; finished ones are skipped, not redone."""
    pending = [job for job in jobs if not is_done(job)]
    progress = Progress(phase, len(jobs), len(jobs) - len(pending), parallel, quiet)
    if not pending:
        return []
    if runner == "ray":
        return run_ray(pending, progress, storage)
    if runner == "local":
        return run_local(pending, progress)
    raise ConfigError(f"unknown runner {runner!r}; choose ray or local")
