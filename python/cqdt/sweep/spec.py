"""A sweep spec: a TOML file naming a grid of training runs and what they share.

```toml
name = "stitching"                    # optional; default: the file's stem

[shared]
preset = "cpu-small"                  # TrainConfig preset of every run
eval_kappas = [10, 20, 40]            # evaluation limits (empty or absent: the task's)
episodes = 10                         # evaluation episodes per target
cpus_per_run = 2                      # CPUs (and torch threads) of each run
gpus_per_run = 0                      # GPU fraction of each run (Ray schedules by it)
critics_seed = 0                      # optional: one critic bank for every seed
retries = 1                           # reruns of a failed run before it is recorded failed
overrides = { update_steps = 4000 }   # TrainConfig fields for every run

[shared.datasets]                     # base dataset per task; absent: the task's own
CarCircle = "data/CarCircle.hdf5"

[grid]
tasks = ["CarCircle"]
datasets = ["original", "reward-stitch 0.3"]   # variants of each task's base dataset
algos = ["cdt", "cqdt"]
seeds = [0, 1, 2]

[grid.overrides]                      # more axes, over TrainConfig fields
eval_targets = ["zeroshot", "robust"]
```

One run is one (task, dataset, algo, overrides, seed). Everything is checked here, before
any run starts; an error names the spec field. Relative paths are taken from the current
folder, as everywhere else in the CLI.
"""

from __future__ import annotations

import dataclasses
import itertools
import tomllib
import typing
from pathlib import Path
from typing import Any

from cqdt.config import flat_fields, unwrap_optional
from cqdt.data.tasks import get_task
from cqdt.data.transforms import Variant
from cqdt.errors import ConfigError
from cqdt.pipeline import RELABEL_MODE
from cqdt.presets import BASELINES, PRESETS, TrainConfig, preset

# Fields a sweep sets per run itself; a spec may not override them.
SWEEP_FIELDS = frozenset(
    {"task", "dataset", "algo", "seed", "out", "labels", "critics_dir", "preset", "num_threads"}
)  # num_threads is shared.cpus_per_run
SHARED_KEYS = frozenset(
    {
        "preset",
        "eval_kappas",
        "episodes",
        "cpus_per_run",
        "gpus_per_run",
        "critics_seed",
        "retries",
        "overrides",
        "datasets",
    }
)
GRID_KEYS = frozenset({"tasks", "datasets", "algos", "seeds", "overrides"})


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One run of the grid, before its dataset file and critics are known."""

    task: str
    variant: Variant
    algo: str
    seed: int
    axes: tuple[tuple[str, Any], ...]  # the grid.overrides values of this run
    config: TrainConfig  # without out / dataset / critics_dir yet

    @property
    def run_id(self) -> str:
        """The run's folder name: readable, unique in the grid, safe in a path."""
        extra = "".join(f"-{k}={_slug(v)}" for k, v in self.axes)
        return f"{self.task}-{self.variant.slug}-{self.algo}{extra}-s{self.seed}"

    @property
    def labels(self) -> dict[str, str]:
        """The axes as eval.json labels (what `cqdt report` groups by)."""
        out = {
            "task": self.task,
            "dataset": self.variant.slug,
            "algo": self.algo,
            "seed": str(self.seed),
        }
        out.update({k: _slug(v) for k, v in self.axes})
        return out


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A parsed, checked sweep spec (see the module docstring for the file format)."""

    name: str
    preset: str
    tasks: tuple[str, ...]
    variants: tuple[Variant, ...]
    algos: tuple[str, ...]
    seeds: tuple[int, ...]
    axes: tuple[tuple[str, tuple[Any, ...]], ...]
    overrides: dict[str, Any]
    files: dict[str, Path]
    cpus_per_run: int = 1
    gpus_per_run: float = 0.0
    critics_seed: int | None = None
    retries: int = 1

    def runs(self) -> list[RunSpec]:
        """Every run of the grid, in a fixed order (task, dataset, algo, axes, seed)."""
        names = [k for k, _ in self.axes]
        out = []
        for task, variant, algo, values, seed in itertools.product(
            self.tasks,
            self.variants,
            self.algos,
            list(itertools.product(*(v for _, v in self.axes))),
            self.seeds,
        ):
            axes = tuple(zip(names, values, strict=True))
            cfg = preset(
                self.preset,
                **{**self.overrides, **dict(axes)},
                task=task,
                algo=algo,
                seed=seed,
                num_threads=self.cpus_per_run,
            )
            out.append(RunSpec(task, variant, algo, seed, axes, cfg))
        return out


def _slug(value: Any) -> str:
    """A run id's word for an axis value; an empty list (e.g. `cpq_options = []`, the
    preset's own critics) reads `none`, as the CLI spells an empty tuple."""
    if isinstance(value, list | tuple):
        return "_".join(_slug(v) for v in value) if value else "none"
    text = f"{value:g}" if isinstance(value, float) else str(value)
    return "".join(c if c.isalnum() or c in ".+-" else "_" for c in text)


def _list(section: dict[str, Any], key: str, where: str) -> list[Any]:
    value = section.get(key)
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{where}.{key} must be a non-empty list, got {value!r}")
    if len(set(map(repr, value))) != len(value):
        raise ConfigError(f"{where}.{key} lists a value twice: {value!r}")
    return value


def _unknown(section: dict[str, Any], allowed: frozenset[str], where: str) -> None:
    extra = sorted(set(section) - allowed)
    if extra:
        raise ConfigError(f"{where}: unknown field(s) {extra}; allowed: {sorted(allowed)}")


def check_field_value(name: str, value: Any, where: str) -> Any:
    """`value` as TrainConfig field `name` holds it (lists become tuples); a ConfigError
    names `where` when the field does not exist, is the sweep's own, or has the wrong type."""
    fields = flat_fields(TrainConfig)  # flat names: a spec does not say which part
    if name not in fields:
        raise ConfigError(f"{where}: {name!r} is not a TrainConfig field")
    if name in SWEEP_FIELDS:
        raise ConfigError(f"{where}: {name!r} is set by the sweep itself (use the grid)")
    hint = fields[name][2]
    tp, optional = unwrap_optional(hint)
    origin = typing.get_origin(tp)
    ok: bool
    if value is None:
        ok = optional
    elif origin is typing.Literal:
        ok = value in typing.get_args(tp)
    elif origin is tuple:
        elem = typing.get_args(tp)[0]
        ok = isinstance(value, list) and all(_is(v, elem) for v in value)
        value = tuple(float(v) if elem is float else v for v in value) if ok else value
    else:
        ok = _is(value, tp)
        value = float(value) if ok and tp is float else value
    if not ok:
        raise ConfigError(f"{where}: {value!r} is not a valid {name} ({hint})")
    return value


def _is(value: Any, tp: Any) -> bool:
    if tp is bool:
        return isinstance(value, bool)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if tp is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    return isinstance(value, tp)


def parse_spec(data: dict[str, Any], name: str) -> SweepSpec:
    """Check a spec (as read from TOML) and build the SweepSpec; errors name the field."""
    _unknown(data, frozenset({"name", "shared", "grid"}), "spec")
    shared = data.get("shared", {})
    grid = data.get("grid")
    if not isinstance(grid, dict):
        raise ConfigError("spec: a [grid] table is required")
    if not isinstance(shared, dict):
        raise ConfigError("spec: [shared] must be a table")
    _unknown(shared, SHARED_KEYS, "shared")
    _unknown(grid, GRID_KEYS, "grid")
    preset_name = shared.get("preset", "paper")
    if preset_name not in PRESETS:
        raise ConfigError(
            f"shared.preset: unknown preset {preset_name!r}; choose from {sorted(PRESETS)}"
        )
    tasks = []
    for task in _list(grid, "tasks", "grid"):
        try:
            tasks.append(get_task(str(task)).name)
        except ConfigError as err:
            raise ConfigError(f"grid.tasks: {err}") from None
    algos = _list(grid, "algos", "grid")
    known = sorted([*RELABEL_MODE, *BASELINES])
    for algo in algos:
        if algo not in known:
            raise ConfigError(f"grid.algos: unknown algorithm {algo!r}; choose from {known}")
    seeds = _list(grid, "seeds", "grid")
    if not all(_is(s, int) and s >= 0 for s in seeds):
        raise ConfigError(f"grid.seeds must be integers >= 0, got {seeds!r}")
    try:
        variants = tuple(Variant.parse(str(v)) for v in grid.get("datasets", ["original"]))
    except ConfigError as err:
        raise ConfigError(f"grid.datasets: {err}") from None
    if not variants:
        raise ConfigError("grid.datasets must be a non-empty list")
    overrides = {
        k: check_field_value(k, v, f"shared.overrides.{k}")
        for k, v in dict(shared.get("overrides", {})).items()
    }
    if "eval_kappas" in shared:
        overrides["eval_kappas"] = check_field_value(
            "eval_kappas", shared["eval_kappas"], "shared.eval_kappas"
        )
    if "episodes" in shared:
        overrides["eval_episodes"] = check_field_value(
            "eval_episodes", shared["episodes"], "shared.episodes"
        )
    axes = []
    for key, values in dict(grid.get("overrides", {})).items():
        values = _list(grid["overrides"], key, "grid.overrides")
        axes.append(
            (key, tuple(check_field_value(key, v, f"grid.overrides.{key}") for v in values))
        )
    files = {}
    for task, path in dict(shared.get("datasets", {})).items():
        key = get_task(task).name
        if key not in tasks:
            raise ConfigError(f"shared.datasets.{task}: the task is not in grid.tasks")
        file = Path(str(path)).expanduser()
        if not file.is_file():
            raise ConfigError(f"shared.datasets.{task}: file {path} not found")
        files[key] = file.resolve()
    cpus = shared.get("cpus_per_run", 1)
    if not _is(cpus, int) or cpus < 1:
        raise ConfigError(f"shared.cpus_per_run must be an integer >= 1, got {cpus!r}")
    gpus = shared.get("gpus_per_run", 0)
    if not _is(gpus, float) or gpus < 0:
        raise ConfigError(f"shared.gpus_per_run must be a number >= 0, got {gpus!r}")
    critics_seed = shared.get("critics_seed")
    if critics_seed is not None and not (_is(critics_seed, int) and critics_seed >= 0):
        raise ConfigError(f"shared.critics_seed must be an integer >= 0, got {critics_seed!r}")
    retries = shared.get("retries", 1)
    if not _is(retries, int) or retries < 0:
        raise ConfigError(f"shared.retries must be an integer >= 0, got {retries!r}")
    spec = SweepSpec(
        name=str(data.get("name", name)),
        preset=preset_name,
        tasks=tuple(tasks),
        variants=variants,
        algos=tuple(algos),
        seeds=tuple(seeds),
        axes=tuple(axes),
        overrides=overrides,
        files=files,
        cpus_per_run=cpus,
        gpus_per_run=float(gpus),
        critics_seed=critics_seed,
        retries=retries,
    )
    _check_runs(spec)
    return spec


def _check_runs(spec: SweepSpec) -> None:
    """Every run's TrainConfig must pass `train.validate` before the first one starts."""
    from cqdt.pipeline import run_cpq_config
    from cqdt.train import evaluation_targets, validate

    seen: set[str] = set()
    for run in spec.runs():
        if run.run_id in seen:  # "sparse" and "sparse 10", 0.3 and 0.30: one grid point
            raise ConfigError(
                f"grid: two entries name the same run {run.run_id} (the same value spelled "
                "twice in grid.datasets or grid.overrides?)"
            )
        seen.add(run.run_id)
        task = get_task(run.task)
        try:
            validate(run.config)
            evaluation_targets(run.config, task)
            if run.config.model.seq_len > task.episode_len:
                raise ConfigError(
                    f"seq_len {run.config.model.seq_len} is longer than {task.name}'s episodes "
                    f"({task.episode_len} steps)"
                )
            if RELABEL_MODE.get(run.algo, "none") != "none":
                try:
                    run_cpq_config(run.config)
                except ConfigError as err:
                    raise ConfigError(f"TrainConfig.cpq_preset / cpq_options: {err}") from None
        except ConfigError as err:
            raise ConfigError(f"run {run.run_id}: {err}") from None


def load_spec(path: str | Path) -> SweepSpec:
    """Read and check a TOML sweep spec."""
    file = Path(path)
    if not file.is_file():
        raise ConfigError(f"sweep spec {path} not found")
    try:
        data = tomllib.loads(file.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"sweep spec {path} is not valid TOML: {err}") from None
    return parse_spec(data, file.stem)
