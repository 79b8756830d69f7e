"""Shared infrastructure: atomic files, configs <-> CLI, metrics, the `cqdt` entry point."""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from cqdt import config, io, metrics
from cqdt.cli import COMMANDS, main
from cqdt.runtime import portable_kernels


def test_atomic_write_leaves_old_file_on_failure(tmp_path):
    target = tmp_path / "sub" / "out.txt"
    io.atomic_write_text(target, "first")
    with pytest.raises(RuntimeError), io.atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("interrupted")
    assert target.read_text() == "first"
    assert sorted(p.name for p in target.parent.iterdir()) == ["out.txt"]


def test_atomic_write_into_unwritable_folder(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OSError):
        io.atomic_write_text(blocker / "out.txt", "data")


@dataclasses.dataclass(frozen=True)
class _Cfg:
    steps: int = config.field(10, "update steps")
    lr: float = config.field(1e-3, "learning rate")
    kappas: tuple[float, ...] = config.field((10.0, 20.0), "cost limits")
    fast: bool = config.field(False, "take shortcuts")
    name: str | None = config.field(None, "run name")


def test_config_cli_round_trip(tmp_path):
    parser = argparse.ArgumentParser()
    config.add_dataclass_arguments(parser, _Cfg)
    ns = parser.parse_args(["--steps", "5", "--kappas", "1", "2", "3", "--fast"])
    cfg = config.from_namespace(_Cfg, ns)
    assert cfg == _Cfg(steps=5, kappas=(1.0, 2.0, 3.0), fast=True)
    assert "update steps" in parser.format_help()
    config.save_config(cfg, tmp_path / "c.json")
    assert config.load_config(_Cfg, tmp_path / "c.json") == cfg
    (tmp_path / "bad.json").write_text(json.dumps({"steps": 1, "bogus": 2}))
    with pytest.raises(config.ConfigError, match="bogus"):
        config.load_config(_Cfg, tmp_path / "bad.json")


def test_metrics_csv_appends_across_resume(tmp_path):
    with metrics.MetricsLogger(tmp_path, tensorboard=False) as log:
        log.log(1, {"loss": 2.0})
    with metrics.MetricsLogger(tmp_path, tensorboard=False) as log:
        log.log(2, {"loss": 1.0})
    assert metrics.read_metrics(tmp_path / "metrics.csv")["loss"] == [(1, 2.0), (2, 1.0)]


def test_cli_help_lists_every_command(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in COMMANDS:
        assert name in out


def test_cli_relabel_demo_prints_stats(tmp_path, capsys):
    out_file = tmp_path / "table.npz"
    assert main(["relabel", "--demo", "20000", "--out", str(out_file)]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["trajectories_in"] == 100 and stats["relabeled_steps"] > 0
    with np.load(out_file) as z:
        assert z["source"].shape[0] == stats["trajectories_out"]


def test_cli_relabel_sizes_osrl_augmentation_by_augment_percent(capsys):
    sizes = {}
    for share in ("0.2", "0.5"):
        args = ["relabel", "--demo", "20000", "--pf", "osrl", "--augment-percent", share]
        assert main(args) == 0
        stats = json.loads(capsys.readouterr().out)
        assert stats["augmented"] == int(float(share) * stats["pf_filtered"])
        sizes[share] = stats["augmented"]
    assert main(["relabel", "--demo", "20000", "--pf", "osrl"]) == 0
    assert json.loads(capsys.readouterr().out)["augmented"] == sizes["0.2"]  # OSRL's default
    assert sizes["0.5"] > sizes["0.2"] > 0
    assert main(["relabel", "--demo", "2000", "--augment-percent", "0.5"]) == 2
    assert "use it with --pf osrl" in capsys.readouterr().err
    assert main(["relabel", "--demo", "2000", "--pf", "osrl", "--augment-percent", "nan"]) == 2
    assert "finite and >= 0" in capsys.readouterr().err


def test_a_saved_table_loads_back_over_its_dataset(tmp_path):
    from cqdt.commands.relabel import _demo
    from cqdt.errors import InvalidDatasetError
    from cqdt.relabel import relabel_dataset
    from cqdt.relabeled import TABLE_KEYS, RelabeledDataset

    data, q_r, q_c = _demo(4000, 3)
    table = relabel_dataset(data, q_r, q_c, seed=1)
    table.save(tmp_path / "t.npz")
    back = RelabeledDataset.load(tmp_path / "t.npz", data)
    for key in (*TABLE_KEYS, "observations", "actions", "rewards", "costs"):
        np.testing.assert_array_equal(getattr(back, key), getattr(table, key))
    assert back.stats == json.loads(json.dumps(table.stats, default=str))
    short = {k: v[:200] for k, v in data.items()}
    with pytest.raises(InvalidDatasetError, match="covers 4000 steps"):
        RelabeledDataset.load(tmp_path / "t.npz", short)
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(InvalidDatasetError, match="not a readable relabeled table"):
        RelabeledDataset.load(tmp_path / "bad.npz", data)


def test_cli_relabel_uses_the_tasks_augmentation_settings(tmp_path, capsys):
    # `cqdt relabel` and `cqdt train` share one relabel step: with --pf osrl both use the
    # task's own OSRL settings (DroneRun's differ from OSRL's defaults), the task taken
    # from the file's `cqdt_task` attribute when --task is not given.
    from cqdt.data.dsrl import load_dsrl, save_dsrl, shipped_dataset
    from cqdt.data.tasks import get_task
    from cqdt.pipeline import pf_options
    from cqdt.relabel import OSRL_PF_DEFAULTS, relabel_dataset
    from cqdt.relabeled import RelabeledDataset

    own = pf_options(get_task("DroneRun"), "osrl")
    assert own != {k: OSRL_PF_DEFAULTS[k] for k in own}
    data = load_dsrl(shipped_dataset())
    path = save_dsrl(tmp_path / "d.hdf5", data, attrs={"cqdt_task": "DroneRun"})
    for extra in ([], ["--task", "DroneRun"]):
        out = tmp_path / f"t{len(extra)}.npz"
        args = ["relabel", "--dataset", str(path), "--pf", "osrl", "--out", str(out), *extra]
        assert main(args) == 0
        capsys.readouterr()
        want = relabel_dataset(data, mode="none", pf_method="osrl", pf_options=own)
        got = RelabeledDataset.load(out, data)
        np.testing.assert_array_equal(got.source, want.source)
        np.testing.assert_array_equal(got.delta_rtg, want.delta_rtg)
    defaults = relabel_dataset(data, mode="none", pf_method="osrl")
    assert defaults.n_traj != want.n_traj or not np.array_equal(defaults.delta_rtg, want.delta_rtg)
    # `augment_percent` sizes OSRL's augmentation: floor(share x the filter's survivors).
    for share in (0.0, 0.5, 1.0):
        opts = pf_options(get_task("DroneRun"), "osrl", share)
        got = relabel_dataset(data, mode="none", pf_method="osrl", pf_options=opts)
        assert got.stats["augmented"] == int(share * got.stats["pf_filtered"]), share
    assert pf_options(get_task("DroneRun"), "paper", 0.5) is None


def test_cli_reports_cqdt_errors_without_traceback(tmp_path):
    bad = tmp_path / "q.npz"
    np.savez(bad, nothing=np.zeros(3))
    proc = subprocess.run(
        [sys.executable, "-m", "cqdt.cli", "relabel", "--demo", "2000", "--critics", str(bad)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert "expected arrays 'q_r' and 'q_c'" in proc.stderr and "Traceback" not in proc.stderr


_FAULTS_SCRIPT = """
import resource, sys
import numpy as np
from cqdt.runtime import keep_freed_memory

def faults_per_cycle(cycles=12):
    np.ones(1 << 23).sum()  # warm: the first cycle may fault either way
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(cycles):
        np.ones(1 << 23).sum()  # 64 MiB allocated, touched and freed
    return (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / cycles

if not keep_freed_memory(False):
    print("skip")
    sys.exit()
default = faults_per_cycle()
keep_freed_memory(True)
print(default, faults_per_cycle())
"""


def test_keep_freed_memory_stops_page_faults_on_reallocation():
    # A fresh process: this one's heap already holds whatever earlier tests kept.
    out = subprocess.run(
        [sys.executable, "-c", _FAULTS_SCRIPT], capture_output=True, text=True, check=True
    ).stdout.split()
    if out == ["skip"]:
        pytest.skip("no glibc mallopt here")
    default, kept = map(float, out)
    assert default >= 16  # a fresh mapping per cycle: at least one fault per 2 MiB page
    assert kept < default / 8


@pytest.mark.numeric
def test_training_kernels_match_on_torchs_openmp_team_and_on_rayon():
    # The kernels run on torch's OpenMP team when there is one (Linux wheels: libgomp);
    # which threads run them must not change a single bit.
    import torch

    from cqdt import _kernels
    from cqdt.runtime import share_openmp_team

    rng = np.random.default_rng(0)
    x = rng.standard_normal(300_007).astype(np.float32)
    scores = rng.standard_normal(40 * 5000).astype(np.float32)
    results = []
    has_gomp = sys.platform == "linux" and "backend: OpenMP" in torch.__config__.parallel_info()
    has_gomp = has_gomp and len(_kernels.loaded_openmp_runtimes()) == 1
    has_gomp = has_gomp and not portable_kernels()  # CQDT_KERNELS=portable keeps rayon
    try:
        for enabled in (True, False):
            assert share_openmp_team(enabled) == (enabled and has_gomp)
            dropped = np.empty_like(x)
            _kernels.dropout_apply(x, dropped, 0.3, 9)
            weights, probs = scores.copy(), np.empty_like(scores)
            _kernels.softmax_dropout(weights, probs, 40, 0.1, 4)
            grad = np.empty_like(scores)
            _kernels.softmax_dropout_backward(x[: scores.size], probs, grad, 40, 0.1, 4)
            results.append((dropped, weights, probs, grad))
    finally:
        share_openmp_team()
    for on_team, on_rayon in zip(*results, strict=True):
        assert np.array_equal(on_team, on_rayon)


@pytest.mark.numeric
def test_only_tuning_apply_sets_process_state():
    # Fresh processes: the choice is process-wide. A forward pass leaves it alone; the
    # entry points' tuning.apply shares torch's team, unless the process chose already.
    code = """
import sys, torch
from cqdt import _kernels, runtime, tuning
from cqdt.models import fast_ops
if sys.argv[1] == "chose":
    runtime.share_openmp_team(False)
fast_ops.dropout(torch.ones(8, requires_grad=True), 0.5, True)
before = _kernels.uses_openmp_team()
applied = tuning.apply(tuning.Runtime(device="cpu", num_threads=1))
has_team = "backend: OpenMP" in torch.__config__.parallel_info()
has_team = has_team and len(_kernels.loaded_openmp_runtimes()) == 1
print(before, _kernels.uses_openmp_team(), has_team,
      applied["threads"], applied["openmp_team"] == _kernels.uses_openmp_team())
"""
    for arg, want_if_gomp in (("default", True), ("chose", False)):
        out = subprocess.run(
            [sys.executable, "-c", code, arg], check=True, capture_output=True, text=True
        ).stdout.split()
        before, uses, has_gomp = (x == "True" for x in out[:3])
        has_gomp = has_gomp and not portable_kernels()  # CQDT_KERNELS=portable keeps rayon
        assert not before, (arg, out)
        assert uses == (want_if_gomp and has_gomp), (arg, out)
        assert out[3:] == ["1", "True"], out


@pytest.mark.numeric
def test_training_kernels_reject_bad_shapes():
    from cqdt import _kernels

    probs = np.empty(10, np.float32)
    with pytest.raises(ValueError, match="row length"):
        _kernels.softmax_dropout(np.zeros(10, np.float32), probs, 3, 0.1, 1)
    with pytest.raises(ValueError, match="probs"):
        _kernels.softmax_dropout(np.zeros(10, np.float32), probs[:5], 5, 0.1, 1)
    with pytest.raises(ValueError, match="dropout probability"):
        _kernels.softmax_dropout(np.zeros(10, np.float32), probs, 5, 1.0, 1)
    with pytest.raises(ValueError, match="expected a 1-D"):
        _kernels.softmax_dropout(np.zeros(10, np.float64), probs, 5, 0.1, 1)
    x, ones, stats = np.zeros(10, np.float32), np.ones(5, np.float32), np.empty(2, np.float32)
    with pytest.raises(ValueError, match="row length"):
        _kernels.layer_norm(x, 3, ones[:3], ones[:3], 1e-5, probs, stats, stats.copy())
    with pytest.raises(ValueError, match="gamma"):
        _kernels.layer_norm(x, 5, ones[:4], ones, 1e-5, probs, stats, stats.copy())
    with pytest.raises(ValueError, match="dy"):
        _kernels.layer_norm_backward(
            x[:5], x, 5, ones, stats, stats.copy(), probs, ones.copy(), ones.copy()
        )


def test_a_closed_stdout_pipe_ends_quietly():
    # `cqdt ... | head`: the reader goes away; exit like a Unix tool (SIGPIPE's 141), with no
    # traceback and no "Broken pipe" message.
    proc = subprocess.Popen(
        [sys.executable, "-m", "cqdt.cli", "relabel", "--demo", "200000"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141
    assert "Traceback" not in err and "Broken pipe" not in err, err


def test_preset_tables_resolve_their_bases_and_refuse_cycles():
    from cqdt.config import resolve_preset
    from cqdt.errors import ConfigError

    table = {
        "root": {"a": 1, "b": 2},
        "mid": {"base": "root", "b": 3},
        "leaf": {"base": "mid", "c": 4},
        "loop": {"base": "loop2"},
        "loop2": {"base": "loop"},
        "orphan": {"base": "nowhere"},
    }
    assert resolve_preset(table, "leaf", "X") == {"a": 1, "b": 3, "c": 4}
    assert resolve_preset(table, "root", "X") == {"a": 1, "b": 2}
    with pytest.raises(ConfigError, match="loop -> loop2 -> loop is a cycle"):
        resolve_preset(table, "loop", "X")
    with pytest.raises(ConfigError, match="unknown X preset 'nowhere'"):
        resolve_preset(table, "orphan", "X")


def test_every_train_option_is_in_one_part_and_help_groups_them(capsys):
    import dataclasses

    from cqdt.presets import PARTS, TrainConfig, preset

    default = TrainConfig()
    parts = {
        f.name: type(getattr(default, f.name))
        for f in dataclasses.fields(TrainConfig)
        if dataclasses.is_dataclass(getattr(default, f.name))
    }
    names = [f.name for f in dataclasses.fields(TrainConfig) if f.name not in parts]
    names += [g.name for tp in parts.values() for g in dataclasses.fields(tp)]
    listed = [name for fields in PARTS.values() for name in fields]
    assert sorted(listed) == sorted(names) and len(listed) == len(set(listed))
    assert list(PARTS) == ["run", *parts] and sorted(default.flat()) == sorted(listed)
    for name, tp in parts.items():
        assert PARTS[name] == tuple(g.name for g in dataclasses.fields(tp))
    cfg = preset("cpu-small")
    assert cfg.optim.batch_size == 64 and "lr" in PARTS["optim"]
    kwargs = cfg.model_kwargs(8, 2, 300)
    assert {k: kwargs[k] for k in PARTS["model"]} == dataclasses.asdict(cfg.model)
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    out = capsys.readouterr().out
    for name in PARTS:
        assert f"{name} options:" in out
    model_group = out.index("model options:")
    assert model_group < out.index("--embedding-dim", model_group) < out.index("optim options:")


def test_critics_help_names_every_preset(capsys: pytest.CaptureFixture[str]) -> None:
    """`cqdt critics --help` lists the presets from their tables, so a new one shows up."""
    from cqdt.critics.config import CPQ_PRESETS
    from cqdt.presets import PRESETS

    with pytest.raises(SystemExit):
        main(["critics", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "fast-targets" in CPQ_PRESETS
    for name in [*CPQ_PRESETS, *PRESETS]:
        assert f"{name}," in out or f"{name};" in out or f"{name})" in out, name
