"""From a spec to jobs: dataset variants written once, one critic bank per distinct key,
one `cqdt train` folder per run.

Layout of a sweep folder:

    DIR/spec.toml                    the spec the sweep last ran with
    DIR/datasets/<task>-<variant>.hdf5   variant files (made by `cqdt dataset transform`'s code)
    DIR/critics/<task>-<variant>-<key>/  CPQ banks, shared by every run whose key matches
    DIR/runs/<run id>/               a `cqdt train` folder each (config, checkpoint, eval.json)

A critic bank's key hashes everything CPQ training depends on: the dataset's content,
the κ list, the CPQ config, the episode length, the seed and the device. Runs that agree
on it (CQDT and QDT of one seed, or every seed with `critics_seed`) share one bank, so no
bank is ever trained twice.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from cqdt.config import to_dict
from cqdt.data.fingerprint import content_hash
from cqdt.data.tasks import get_task
from cqdt.data.transforms import Variant
from cqdt.io import atomic_write_text
from cqdt.pipeline import (
    BASELINE_CRITIC_FIELDS,
    RELABEL_MODE,
    baseline_critics_config,
    critic_algorithm,
    critic_kappas,
    load_dataset,
    run_cpq_config,
)
from cqdt.presets import TrainConfig
from cqdt.sweep.spec import SweepSpec

log = logging.getLogger(__name__)

#: JSON-ready, so it crosses into a Ray worker as it is; its "config" is the flat form
#: (`TrainConfig.flat`), what the stale-folder check compares with a saved config.
Job = dict[str, Any]


@dataclasses.dataclass
class Plan:
    """The jobs of a sweep: critic banks first (runs read them), then the runs."""

    out: Path
    critics: list[Job]
    runs: list[Job]


def _base_config(spec: SweepSpec, task: str) -> TrainConfig:
    file = spec.files.get(task)
    return TrainConfig(task=task, dataset=str(file) if file else "")


def _variant_file(
    spec: SweepSpec,
    out: Path,
    task: str,
    variant: Variant,
    base: dict[str, np.ndarray],
    base_hash: str,
) -> Path:
    """Write (once) the variant of `task`'s base dataset (content hash `base_hash`); a
    sidecar keys the file by that hash and the variant."""
    from cqdt.data.dsrl import load_dsrl, save_dsrl

    path = out / "datasets" / f"{task}-{variant.slug}.hdf5"
    key = {"source_hash": base_hash, "variant": dataclasses.asdict(variant)}
    sidecar = path.with_suffix(".json")
    if path.is_file() and sidecar.is_file() and json.loads(sidecar.read_text()) == key:
        return path
    data, _, note = variant.apply(base)
    save_dsrl(path, data, attrs={"transform": note, "source": _base_config(spec, task).dataset})
    load_dsrl(path)  # what the runs will read must be a valid file
    atomic_write_text(sidecar, json.dumps(key, sort_keys=True) + "\n")
    log.info("dataset variant %s: %s", path, note)
    return path


def critics_key(cfg: TrainConfig, data_hash: str, seed: int) -> str:
    """The hash of everything a CPQ bank depends on (see the module docstring)."""
    task = get_task(cfg.task)
    payload = {
        "data": data_hash,
        "kappas": list(critic_kappas(cfg, task)),
        "cpq": to_dict(run_cpq_config(cfg)),
        "critics": critic_algorithm(cfg),
        "episode_len": task.episode_len,
        "seed": seed,
        "device": cfg.device,
    }
    if critic_algorithm(cfg) != "cpq":  # BCQ-L / BEAR-L / CQL critics: their own config
        # Only the fields such a run reads: keyed on the whole TrainConfig, a bank was
        # retrained whenever a field was added or a preset changed a CDT-only setting.
        flat = baseline_critics_config(cfg, task, Path(), seed).flat()
        payload["cpq"] = {k: flat[k] for k in BASELINE_CRITIC_FIELDS if k != "dataset"}
    text = json.dumps(payload, sort_keys=True, default=str)
    return hashlib.blake2b(text.encode(), digest_size=8).hexdigest()


def make_plan(spec: SweepSpec, out: Path) -> Plan:
    """Materialise dataset variants and lay out every job of `spec` under `out`."""
    out = out.resolve()
    datasets: dict[tuple[str, Variant], tuple[str, str]] = {}  # -> (file or "", content hash)
    for task in spec.tasks:
        base_cfg = _base_config(spec, task)
        _, base = load_dataset(base_cfg)
        base_hash = content_hash(base)  # once per task: every variant derives from it
        for variant in spec.variants:
            if variant.kind == "original":
                datasets[task, variant] = (base_cfg.dataset, base_hash)
            else:
                path = _variant_file(spec, out, task, variant, base, base_hash)
                datasets[task, variant] = (str(path), f"{base_hash}/{variant.slug}")
    common = {"cpus": spec.cpus_per_run, "gpus": spec.gpus_per_run, "retries": spec.retries}
    critics: dict[str, Job] = {}
    runs = []
    for run in spec.runs():
        file, data_hash = datasets[run.task, run.variant]
        cfg = run.config.replace(dataset=file)
        critics_dir = ""
        if RELABEL_MODE.get(run.algo, "none") != "none":  # the baselines train their own
            seed = run.seed if spec.critics_seed is None else spec.critics_seed
            key = critics_key(cfg, data_hash, seed)
            folder = out / "critics" / f"{run.task}-{run.variant.slug}-{key}"
            critics_dir = str(folder)
            critics.setdefault(
                key,
                {
                    "kind": "critics",
                    "id": folder.name,
                    "dir": critics_dir,
                    "config": cfg.replace(out=critics_dir).flat(),
                    "critics_seed": seed,
                    **common,
                },
            )
        folder = out / "runs" / run.run_id
        cfg = cfg.replace(
            out=str(folder),
            critics_dir=critics_dir,
            labels=tuple(f"{k}={v}" for k, v in run.labels.items()),
        )
        runs.append(
            {
                "kind": "train",
                "id": run.run_id,
                "dir": str(folder),
                "config": cfg.flat(),
                **common,
            }
        )
    return Plan(out, list(critics.values()), runs)
