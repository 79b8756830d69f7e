"""One job of a sweep, run where the runner puts it: the driver (local runner) or a Ray
worker. A job never raises: it retries, then records its error in `<dir>/sweep.json` and
returns a result saying it failed, so one bad run never stops the sweep.
"""

from __future__ import annotations

import json
import logging
import os
import time
import traceback
from pathlib import Path
from typing import Any

from cqdt.io import atomic_write_text

log = logging.getLogger(__name__)

STATUS = "sweep.json"


def read_status(folder: str | Path) -> dict[str, Any]:
    """The job's last recorded status ({} if it never finished an attempt)."""
    path = Path(folder) / STATUS
    try:
        data: dict[str, Any] = json.loads(path.read_text())
        return data
    except (FileNotFoundError, json.JSONDecodeError):
        return {}


def is_done(job: dict[str, Any]) -> bool:
    """True when the job's outputs are complete: a train run's eval.json at its last
    update, a critic bank's finished status. Nothing else is trusted."""
    folder = Path(job["dir"])
    if job["kind"] == "train":
        try:
            result = json.loads((folder / "eval.json").read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            return False
        from cqdt.config import from_dict
        from cqdt.presets import TrainConfig
        from cqdt.train import final_step

        return bool(result.get("step") == final_step(from_dict(TrainConfig, job["config"])))
    return read_status(folder).get("state") == "done"


def use_cpus(cpus: int) -> int:
    """Give torch (and the Rust pool) exactly the CPUs the job was granted, and check it.

    Ray sets OMP_NUM_THREADS to a trial's CPU count (1 when fractional), and the CDT
    kernels run on torch's OpenMP team, so a run must set its threads itself.
    """
    import torch

    os.environ["CQDT_NUM_THREADS"] = str(cpus)
    torch.set_num_threads(cpus)
    got = torch.get_num_threads()
    if got != cpus:
        raise RuntimeError(f"torch runs {got} threads, the job was granted {cpus} CPUs")
    return got


def _attempt(job: dict[str, Any]) -> None:
    from cqdt.config import from_dict
    from cqdt.presets import TrainConfig

    cfg = from_dict(TrainConfig, job["config"])
    if job["kind"] == "train":
        from cqdt.train import train

        train(cfg, quiet=True)
        return
    from cqdt.critics.report import REPORT_JSON, write_critics_report
    from cqdt.pipeline import load_dataset, train_critics

    task, dataset = load_dataset(cfg)
    folder = train_critics(
        cfg, task, dataset, Path(job["dir"]), seed=job["critics_seed"], quiet=True
    )
    from cqdt.pipeline import critic_algorithm

    # A CPQ bank's calibration report, once (the report reads CPQ banks only).
    if critic_algorithm(cfg) == "cpq" and not (folder / REPORT_JSON).exists():
        try:  # a diagnostic: its failure is recorded, the bank itself stays good
            write_critics_report(
                folder, dataset, task, seed=cfg.seed + 10_000, num_envs=cfg.eval.eval_envs
            )
        except Exception as err:
            log.warning("critics report of %s failed: %s", folder, err)
            atomic_write_text(folder / "critics_report_error.txt", f"{type(err).__name__}: {err}\n")


def run_job(job: dict[str, Any]) -> dict[str, Any]:
    """Run `job` (resuming its folder), retrying `job["retries"]` times; never raises."""
    folder = Path(job["dir"])
    folder.mkdir(parents=True, exist_ok=True)
    start = time.monotonic()
    errors: list[str] = []
    status: dict[str, Any] = {
        "id": job["id"],
        "kind": job["kind"],
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        "pid": os.getpid(),
    }
    for attempt in range(int(job["retries"]) + 1):
        try:
            status["torch_threads"] = use_cpus(int(job["cpus"]))
            _attempt(job)
        except Exception as err:  # recorded, retried, then reported: the sweep goes on
            errors.append(f"attempt {attempt + 1}: {type(err).__name__}: {err}")
            log.warning("%s failed (%s)\n%s", job["id"], err, traceback.format_exc())
            continue
        status.update(state="done", attempts=attempt + 1)
        break
    else:
        status.update(state="failed", attempts=len(errors))
    status.update(errors=errors, wall_s=round(time.monotonic() - start, 3))
    atomic_write_text(folder / STATUS, json.dumps(status, indent=2) + "\n")
    return status


def tune_trainable(config: dict[str, Any]) -> dict[str, Any]:
    """The Ray Tune function trainable: one grid point is one job."""
    return run_job(config["job"])
