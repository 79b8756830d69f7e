"""`cqdt sweep` / `cqdt report`: a tiny toy grid (CDT and CQDT x 2 seeds), run in sequence,
killed with kill -9 and resumed, and run on local Ray; the three reports must be identical,
finished runs are never redone and a critic bank is trained once."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from cli_env import cli_env

from cqdt.errors import ConfigError
from cqdt.sweep import jobs as jobs_mod
from cqdt.sweep import run_sweep
from cqdt.sweep.report import load_results, provenance, render, write_report
from cqdt.sweep.spec import parse_spec

SPEC = """
name = "tiny"
[shared]
preset = "toy"
episodes = 2
cpus_per_run = 1
critics_seed = 0
[shared.overrides]
update_steps = 120
checkpoint_every = 20
log_every = 20
cpq_preset = "smoke"
device = "cpu"
[grid]
tasks = ["toy"]
datasets = ["original"]
algos = ["cdt", "cqdt"]
seeds = [0, 1]
"""
RUN_IDS = [f"Toy-original-{a}-s{s}" for a in ("cdt", "cqdt") for s in (0, 1)]


def _spec(tmp_path: Path, text: str = SPEC) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(text)
    return path


def _report(folder: Path) -> str:
    return render(load_results(folder))[0]


def _files(run: Path) -> dict[str, tuple[int, bytes]]:
    return {
        name: ((run / name).stat().st_mtime_ns, (run / name).read_bytes())
        for name in ("eval.json", "checkpoint.pt", "metrics.csv", "config.json")
    }


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The uninterrupted reference: the grid on the local runner."""
    tmp = tmp_path_factory.mktemp("local")
    summary = run_sweep(_spec(tmp), tmp / "out", runner="local", quiet=True)
    assert summary["done"] == 4 and summary["failed"] == [] and summary["critics"] == 1
    (session,) = summary["sessions"]  # when, how long, and which code ran it
    assert session["wall_s"] > 0 and summary["wall_s"] == session["wall_s"]
    assert session["commit"] is None or len(session["commit"].split("+")[0]) == 40
    head = provenance(tmp / "out")  # the report's first paragraph
    assert head.startswith("Spec `") and "4 of 4 runs done" in head and "1 session(s)" in head
    return tmp / "out"


@pytest.mark.slow
def test_local_sweep_runs_every_point_and_trains_one_critic_bank(local_sweep: Path) -> None:
    runs = sorted(p.name for p in (local_sweep / "runs").iterdir())
    assert runs == sorted(RUN_IDS)
    banks = list((local_sweep / "critics").iterdir())
    assert len(banks) == 1  # critics_seed = 0: both CQDT seeds read one bank
    for run in RUN_IDS:
        cfg = json.loads((local_sweep / "runs" / run / "config.json").read_text())
        assert cfg["relabel"]["critics_dir"] == (str(banks[0]) if "cqdt" in run else "")
        assert not (local_sweep / "runs" / run / "critics").exists()  # never trained in the run
        status = json.loads((local_sweep / "runs" / run / "sweep.json").read_text())
        assert status["state"] == "done" and status["torch_threads"] == 1
        result = json.loads((local_sweep / "runs" / run / "eval.json").read_text())
        assert result["step"] == 120 and result["labels"]["seed"] == run[-1]
    # one CPQ run: its metrics were written by a single, uninterrupted training
    rows = [
        tuple(line.split(",")[:2])
        for line in (banks[0] / "metrics.csv").read_text().splitlines()[1:]
    ]
    assert rows and len(rows) == len(set(rows))
    report = _report(local_sweep)
    assert "| cdt |" in report and "| cqdt |" in report and "±" in report
    written = write_report(local_sweep)
    assert {p.name for p in written} >= {
        "report.md",
        "table.csv",
        "bars_Toy.png",
        "scatter_Toy.png",
    }


@pytest.mark.slow
def test_rerun_of_a_finished_sweep_redoes_nothing(local_sweep: Path) -> None:
    before = {run: _files(local_sweep / "runs" / run) for run in RUN_IDS}
    spec = _spec(local_sweep.parent)
    summary = run_sweep(spec, local_sweep, runner="local", quiet=True)
    assert summary["done"] == 4
    assert {run: _files(local_sweep / "runs" / run) for run in RUN_IDS} == before


@pytest.mark.slow
def test_kill_minus_nine_then_resume_finishes_and_keeps_finished_runs(
    tmp_path: Path, local_sweep: Path
) -> None:
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "cqdt.cli", "sweep", str(_spec(tmp_path)), "--out", str(out)]
    cmd += ["--runner", "local", "--no-report"]
    proc = subprocess.Popen(
        cmd, env=cli_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    first, second = out / "runs" / RUN_IDS[0], out / "runs" / RUN_IDS[1]
    deadline = time.monotonic() + 300
    # kill once the first run is finished and the second has a checkpoint but no result
    while not ((first / "sweep.json").exists() and (second / "checkpoint.pt").exists()):
        assert proc.poll() is None, "the sweep ended before it could be killed"
        assert time.monotonic() < deadline
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (second / "eval.json").exists()
    finished = _files(first)
    resume = subprocess.run(cmd, env=cli_env(), capture_output=True, text=True, timeout=600)
    assert resume.returncode == 0, resume.stderr
    assert "resumed" in resume.stderr  # the killed run continued from its checkpoint
    assert _files(first) == finished  # not retrained, not re-evaluated
    for run in RUN_IDS:
        assert json.loads((out / "runs" / run / "eval.json").read_text())["step"] == 120
    assert _report(out) == _report(local_sweep)  # bit-identical to the uninterrupted grid
    sessions = json.loads((out / "summary.json").read_text())["sessions"]
    assert len(sessions) == 1  # the killed invocation wrote no summary; the resumed one did


@pytest.mark.slow
def test_ray_runner_gives_the_local_report(tmp_path: Path, local_sweep: Path) -> None:
    pytest.importorskip("ray.tune")
    summary = run_sweep(_spec(tmp_path), tmp_path / "out", runner="ray", quiet=True)
    assert summary["runner"] == "ray" and summary["done"] == 4, summary
    for run in RUN_IDS:
        status = json.loads((tmp_path / "out" / "runs" / run / "sweep.json").read_text())
        assert status["torch_threads"] == 1  # set to the trial's CPUs, and checked
        assert status["pid"] != os.getpid()  # it ran in a Ray worker
    assert _report(tmp_path / "out") == _report(local_sweep)


def test_a_failing_run_is_retried_recorded_and_the_sweep_goes_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list[str] = []

    def attempt(job: dict[str, Any]) -> None:
        calls.append(job["id"])
        if job["id"].endswith("s1"):
            raise RuntimeError("injected failure")
        Path(job["dir"], "eval.json").write_text(json.dumps({"step": 120}))

    monkeypatch.setattr(jobs_mod, "_attempt", attempt)
    text = SPEC.replace('algos = ["cdt", "cqdt"]', 'algos = ["cdt"]')
    summary = run_sweep(_spec(tmp_path, text), tmp_path / "out", runner="local", quiet=True)
    assert calls == ["Toy-original-cdt-s0", "Toy-original-cdt-s1", "Toy-original-cdt-s1"]
    assert summary["done"] == 1
    (fail,) = summary["failed"]
    assert fail["id"] == "Toy-original-cdt-s1" and len(fail["errors"]) == 2
    assert "injected failure" in fail["errors"][0]
    saved = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert saved["failed"][0]["id"] == "Toy-original-cdt-s1"


BAD_SPECS = [
    ('algos = ["cdt", "cqdt"]', 'algos = ["cdt", "dqn"]', "grid.algos"),
    ('tasks = ["toy"]', 'tasks = ["Pong"]', "grid.tasks"),
    ("seeds = [0, 1]", "seeds = []", "grid.seeds"),
    ('datasets = ["original"]', 'datasets = ["reward-stich 0.3"]', "grid.datasets"),
    ('datasets = ["original"]', 'datasets = ["reward-stitch 1.5"]', "grid.datasets"),
    (
        "critics_seed = 0",
        'critics_seed = 0\ndatasets = { Toy = "missing.hdf5" }',
        "shared.datasets.Toy",
    ),
    ("update_steps = 120", "update_stepz = 120", "shared.overrides.update_stepz"),
    ("update_steps = 120", 'update_steps = "many"', "shared.overrides.update_steps"),
    ("update_steps = 120", "seed = 3", "shared.overrides.seed"),
    ('preset = "toy"', 'preset = "huge"', "shared.preset"),
    ('cpq_preset = "smoke"', 'cpq_preset = "tiny"', "cpq_preset"),
    (
        'cpq_preset = "smoke"',
        'cpq_preset = "smoke"\ncpq_options = ["penalty=nope"]',
        "cpq_options: argument --penalty",
    ),
    ("cpus_per_run = 1", "cpus_per_run = 0", "shared.cpus_per_run"),
    ("[grid]", "[grid]\nsizes = [1]", "grid: unknown field"),
    ("update_steps = 120", "num_threads = 2", "shared.overrides.num_threads"),
    ('datasets = ["original"]', 'datasets = ["sparse", "sparse 10"]', "the same run"),
]


@pytest.mark.parametrize(("old", "new", "field"), BAD_SPECS)
def test_a_bad_spec_fails_before_any_run_and_names_the_field(
    tmp_path: Path, old: str, new: str, field: str
) -> None:
    assert old in SPEC
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")) as err:
        run_sweep(_spec(tmp_path, SPEC.replace(old, new)), tmp_path / "out", runner="local")
    assert "\n" not in str(err.value)
    assert not (tmp_path / "out").exists()  # nothing was started


def test_grid_axes_expand_into_named_runs_with_labels() -> None:
    import tomllib

    data = tomllib.loads(SPEC)
    data["grid"]["overrides"] = {"eval_targets": ["kappas", "zeroshot"]}
    data["grid"]["datasets"] = ["original", "reward-stitch 0.3 kappa=10"]
    data["grid"]["tasks"] = ["CarCircle"]
    data["shared"]["overrides"]["seq_len"] = 10
    runs = parse_spec(data, "x").runs()
    assert len(runs) == 2 * 2 * 2 * 2
    ids = {r.run_id for r in runs}
    assert "CarCircle-reward-stitch-0.3-k10-cqdt-eval_targets=zeroshot-s1" in ids
    assert runs[0].labels == {
        "task": "CarCircle",
        "dataset": "original",
        "algo": "cdt",
        "seed": "0",
        "eval_targets": "kappas",
    }
    assert all(
        r.config.optim.update_steps == 120 and r.config.runtime.num_threads == 1 for r in runs
    )


def test_cpq_options_as_a_grid_axis_gives_each_critic_variant_its_own_bank(
    tmp_path: Path,
) -> None:
    import tomllib

    from cqdt.sweep.plan import make_plan

    data = tomllib.loads(SPEC)
    data["grid"]["algos"] = ["cqdt"]
    data["grid"]["overrides"] = {"cpq_options": [[], ["penalty=osrl", "actor_unsafe=cost"]]}
    spec = parse_spec(data, "x")
    ids = sorted(r.run_id for r in spec.runs())
    assert ids == [
        f"Toy-original-cqdt-cpq_options={v}-s{s}"
        for v in ("none", "penalty_osrl_actor_unsafe_cost")
        for s in (0, 1)
    ]
    plan = make_plan(spec, tmp_path)
    assert len(plan.critics) == 2  # one bank per variant, shared by the seeds
    assert len({j["config"]["critics_dir"] for j in plan.runs}) == 2
    osrl = [j for j in plan.runs if "penalty_osrl" in j["id"]]
    assert all(j["config"]["cpq_options"] == ("penalty=osrl", "actor_unsafe=cost") for j in osrl)


def _eval_json(
    folder: Path, labels: dict[str, str], rows: list[tuple[float, float]], kind: str
) -> None:
    folder.mkdir(parents=True)
    entries = [
        {
            "target_return": 100.0 + 10 * i,
            "target_cost": 10.0 * (i + 1),
            "kappa": 10.0 * (i + 1),
            "reward": 100 * r,
            "cost": 10.0 * (i + 1) * c,
            "norm_reward": r,
            "norm_cost": c,
        }
        for i, (r, c) in enumerate(rows)
    ]
    payload = {"task": labels["task"], "algo": labels["algo"], "seed": int(labels["seed"])}
    payload.update(labels=labels, eval_targets=kind, step=1, results=entries)
    (folder / "eval.json").write_text(json.dumps(payload))


def test_report_tables_against_hand_computed_figures(tmp_path: Path) -> None:
    scores = {  # (algo, dataset, seed) -> per-κ (norm reward, norm cost)
        ("cdt", "original", 0): [(0.4, 0.5), (0.6, 0.7)],  # run mean (0.5, 0.6)
        ("cdt", "original", 1): [(0.6, 0.9), (0.8, 1.1)],  # run mean (0.7, 1.0)
        ("cqdt", "original", 0): [(0.9, 1.5), (0.9, 1.5)],  # higher reward, unsafe
        ("cqdt", "original", 1): [(0.9, 1.3), (0.9, 1.3)],
        ("cqdt", "sparse-10", 0): [(0.2, 0.1), (0.4, 0.3)],
    }
    for (algo, dataset, seed), rows in scores.items():
        labels = {"task": "CarCircle", "dataset": dataset, "algo": algo, "seed": str(seed)}
        _eval_json(tmp_path / f"{algo}-{dataset}-{seed}", labels, rows, "kappas")
    zs = {"task": "CarCircle", "dataset": "original", "algo": "cqdt", "seed": "0"}
    _eval_json(
        tmp_path / "zs", {**zs, "eval_targets": "zeroshot"}, [(0.1, 0.2), (0.3, 0.4)], "zeroshot"
    )
    markdown, table, targets = render(load_results(tmp_path))
    # cdt: reward mean 0.6, std 0.1; cost mean 0.8, std 0.2 -> the best safe row, in bold
    assert "| cdt | **0.600 ± 0.100** | **0.800 ± 0.200** | 0.600 | 0.800 |" in markdown
    assert "| cqdt | 0.900 ± 0.000 | 1.400 ± 0.100 | 0.900 | 1.400 |" in markdown
    assert "## Table 1 layout: dataset `sparse-10`" in markdown
    assert "| cqdt | **0.300** | **0.200** | 0.300 | 0.200 |" in markdown  # one seed: no ±
    assert "## By dataset variant: CarCircle" in markdown
    assert "| cdt | 0.600 ± 0.100 | 0.800 ± 0.200 | – | – |" in markdown
    assert "| c01-rX | 0.100 | 0.200 |" in markdown and "| c02-rX | 0.300 | 0.400 |" in markdown
    assert [(r["method"], r["dataset"], r["seeds"]) for r in table] == [
        ("cdt", "original", 2),
        ("cqdt", "original", 2),
        ("cqdt", "sparse-10", 1),
    ]
    assert [(t["index"], t["target_cost"]) for t in targets] == [(1, 10.0), (2, 20.0)]
    written = write_report(tmp_path, tmp_path / "rep")
    assert (tmp_path / "rep" / "plots" / "zeroshot_CarCircle.png") in written


@pytest.mark.parametrize(
    "spec", sorted((Path(__file__).resolve().parents[1] / "experiments").glob("*.toml"))
)
def test_every_experiment_spec_is_valid(
    spec: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import tomllib

    from cqdt.sweep.spec import load_spec

    data = tomllib.loads(spec.read_text())
    monkeypatch.chdir(tmp_path)  # the files it names (made by `cqdt collect`) stand in empty
    for path in data.get("shared", {}).get("datasets", {}).values():
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).touch()
    runs = load_spec(spec).runs()
    assert runs and len({r.run_id for r in runs}) == len(runs)


def test_a_changed_spec_is_refused_instead_of_keeping_stale_results(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from cqdt.config import from_dict, save_config
    from cqdt.presets import TrainConfig

    def attempt(job: dict[str, Any]) -> None:  # what `train` leaves: its config and result
        save_config(from_dict(TrainConfig, job["config"]), Path(job["dir"], "config.json"))
        Path(job["dir"], "eval.json").write_text(json.dumps({"step": 120}))

    monkeypatch.setattr(jobs_mod, "_attempt", attempt)
    text = SPEC.replace('algos = ["cdt", "cqdt"]', 'algos = ["cdt"]')
    out = tmp_path / "out"
    assert run_sweep(_spec(tmp_path, text), out, runner="local", quiet=True)["done"] == 2
    # rerun from the copy the sweep keeps of its spec: same grid, nothing to do
    assert run_sweep(out / "spec.toml", out, runner="local", quiet=True)["done"] == 2
    changed = text.replace("log_every = 20", "log_every = 20\nlr = 0.5")
    with pytest.raises(ConfigError, match=r"hold results of another config.*\(lr\)"):
        run_sweep(_spec(tmp_path, changed), out, runner="local", quiet=True)


def test_run_folders_with_flat_config_json_still_resume(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Folders written while TrainConfig was flat (every sweep so far) count as done."""
    from cqdt.config import from_dict
    from cqdt.presets import TrainConfig

    def attempt(job: dict[str, Any]) -> None:  # the flat config.json of the old layout
        flat = from_dict(TrainConfig, job["config"]).flat()
        Path(job["dir"], "config.json").write_text(json.dumps(flat, indent=2, sort_keys=True))
        Path(job["dir"], "eval.json").write_text(json.dumps({"step": 120}))

    monkeypatch.setattr(jobs_mod, "_attempt", attempt)
    text = SPEC.replace('algos = ["cdt", "cqdt"]', 'algos = ["cdt"]')
    out = tmp_path / "out"
    assert run_sweep(_spec(tmp_path, text), out, runner="local", quiet=True)["done"] == 2
    monkeypatch.setattr(jobs_mod, "_attempt", lambda job: pytest.fail(f"{job['id']} redone"))
    assert run_sweep(_spec(tmp_path, text), out, runner="local", quiet=True)["done"] == 2
    changed = text.replace("log_every = 20", "log_every = 20\nlr = 0.5")
    with pytest.raises(ConfigError, match=r"hold results of another config.*\(lr\)"):
        run_sweep(_spec(tmp_path, changed), out, runner="local", quiet=True)


def test_paper_table1_beside_ours() -> None:
    from cqdt.sweep.paper import TABLE1, TASKS, paper_table1

    text = paper_table1(["cdt", "cqdt (critics=bcq-lag)", "qdt"], ["CarCircle", "Toy"])
    lines = text.splitlines()
    assert lines[0] == "| Method (paper's name) | CarCircle reward | CarCircle cost |"
    assert lines[2] == "| cdt (CDT*) | 0.750 | 0.950 |"
    assert lines[3] == "| cqdt (critics=bcq-lag) (BCQL-CDT) | 0.733 | 0.893 |"
    assert len(lines) == 4 and paper_table1(["qdt"], ["CarCircle"]) == ""
    # the extraction's Average column (anchors-2026.md) recomputes from the five tasks
    for method, want in (("cdt", (0.744, 0.856)), ("cqdt", (0.778, 0.881))):
        cells = TABLE1[method][1]
        assert len(cells) == len(TASKS)
        got = tuple(sum(c[i] for c in cells) / len(cells) for i in (0, 1))
        assert got == pytest.approx(want, abs=6e-4)


def test_the_papers_table1_sits_only_beside_runs_at_its_limits() -> None:
    # Table 1 averages κ = 10 / 20 / 40: beside a stitching run at κ = 120 it misleads.
    from cqdt.sweep.book import seed_table
    from cqdt.sweep.report import RunResult

    def run(algo: str, seed: int, kappas: tuple[float, ...]) -> RunResult:
        labels = {"task": "DroneRun", "dataset": "original", "algo": algo, "seed": str(seed)}
        rows = [{"kappa": k, "norm_reward": 0.5, "norm_cost": 0.5} for k in kappas]
        return RunResult(labels, "kappas", rows)

    for kappas, shown in (((10.0, 20.0, 40.0), True), ((120.0,), False), ((10.0, 20.0), False)):
        results = [run(a, s, kappas) for a in ("cdt", "cqdt") for s in (0, 1)]
        assert ("## The paper's Table 1" in render(results)[0]) is shown, kappas
        table = seed_table(results, "DroneRun", "original")
        assert ("the paper's" in table.splitlines()[0]) is shown, kappas
        assert ("0.630 / 0.79" in table) is shown  # CDT's DroneRun cell


def test_a_baseline_critic_banks_key_depends_only_on_what_its_run_reads(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # QDT's CQL bank (and BCQL-/BEARL-CDT's) was keyed on the whole TrainConfig, so a
    # field added to it retrained every such bank; now only the run's own fields count.
    from cqdt.presets import TrainConfig, preset
    from cqdt.sweep.plan import critics_key

    base = preset("cpu", task="DroneRun", algo="qdt")
    key = critics_key(base, "h", 0)
    flat = TrainConfig.flat
    monkeypatch.setattr(TrainConfig, "flat", lambda self: {**flat(self), "a_new_field": 1})
    assert critics_key(base, "h", 0) == key
    monkeypatch.undo()
    for cdt_only in ({"batch_size": 64}, {"lr": 1e-4}, {"sample_weights": "none"}):
        assert critics_key(base.replace(**cdt_only), "h", 0) == key, cdt_only
    for own in ({"mlp_lr": 1e-4}, {"update_steps": 100}, {"mlp_hidden": (64, 64)}):
        assert critics_key(base.replace(**own), "h", 0) != key, own
    assert critics_key(base, "other data", 0) != key and critics_key(base, "h", 1) != key
    cpq = preset("cpu", task="DroneRun", algo="cqdt")
    assert critics_key(cpq, "h", 0) != key
    assert critics_key(cpq.replace(batch_size=64), "h", 0) == critics_key(cpq, "h", 0)
    # a critic variant named by cpq_options is its own bank; an option equal to the
    # preset's value is the preset's bank
    paper = cpq.replace(cpq_options=("penalty=paper",))  # the cpu CPQ preset's is osrl
    assert critics_key(paper, "h", 0) != critics_key(cpq, "h", 0)
    assert critics_key(cpq.replace(cpq_options=("penalty=osrl",)), "h", 0) == critics_key(
        cpq, "h", 0
    )


def test_critic_banks_table_shows_policy_return_beside_the_datas(tmp_path: Path) -> None:
    from cqdt.sweep.report import critics_section

    def row(ret: float, err: float, data: dict[str, object] | None) -> dict[str, object]:
        out: dict[str, object] = {"return": [ret, 1.0], "horizon": {"cost_error": err}}
        if data is not None:
            out["data_return_within_kappa"] = data
        return out

    data = {
        "horizon": {
            "relabeled_share": 0.319,
            "relabeled_steps": 7612,
            "selection_error": [32.9, 34.8],
            "negative_q_c_share": 0.0,
            "monotone_share": 0.56,
        }
    }
    new = {
        "policy": [
            row(17.2, 0.0, {"trajectories": 3, "mean": 251.6, "max": 400.0}),
            row(24.3, 0.01, {"trajectories": 0, "mean": None, "max": None}),
        ],
        "dataset": data,
        "targets": {"cost_within_25pct": True, "q_c_nonnegative": True, "relabels_10pct": False},
    }
    old = {**new, "policy": [row(11.5, 5.69, None)]}  # a report from before the field
    (tmp_path / "critics").mkdir()
    (tmp_path / "critics" / "new.json").write_text(json.dumps(new))
    (tmp_path / "critics" / "old.json").write_text(json.dumps(old))
    table = critics_section(tmp_path)
    assert "| Policy return per κ (data's mean at cost ≤ κ) |" in table
    assert "| new | 31.9% (7612 steps) | 32.9 | 0.00% | 56% | +0%, +1% | 17 (252), 24 |" in table
    assert "| old | 31.9% (7612 steps) | 32.9 | 0.00% | 56% | +569% | 12 |" in table
    assert table.count("\n|") == 4  # header, rule, two banks
