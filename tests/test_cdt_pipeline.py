"""Pipeline wiring per algo, presets + CLI options, and the plots."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from cqdt.commands import train as train_cmd
from cqdt.config import from_namespace
from cqdt.errors import ConfigError
from cqdt.metrics import MetricsLogger
from cqdt.pipeline import make_sampler, prepare
from cqdt.plots import plot_learning_curves, plot_target_sweep
from cqdt.presets import PRESETS, TrainConfig, preset
from cqdt.train_loop import lr_factor


def test_cdt_pipeline_uses_osrl_pf_and_no_relabel(tmp_path: Path) -> None:
    data = prepare(preset("toy", task="toy", algo="cdt"), tmp_path)
    assert data.stats["mode"] == "none" and data.stats["pf_method"] == "osrl"
    assert data.relabeled.n_traj > data.stats["trajectories_in"]  # augmented copies added
    batch = make_sampler(data, preset("toy"), seed=0).sample(8)
    assert batch["states"].shape == (8, 5, 15) and batch["mask"].dtype == np.float32
    nopf = prepare(preset("toy", task="toy", algo="cdt", pf=False), tmp_path)
    assert nopf.relabeled.n_traj == nopf.stats["trajectories_in"]
    paper = prepare(preset("toy", task="toy", algo="cdt", pf_method="paper"), tmp_path)
    assert paper.stats["pf_method"] == "paper"
    assert paper.relabeled.n_traj == nopf.stats["trajectories_in"] + round(0.2 * 300)


def test_separate_needs_cqdt_and_presets_are_checked(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cqdt only"):
        prepare(preset("toy", task="toy", algo="cdt", separate=True), tmp_path)
    with pytest.raises(ConfigError, match="--ctg-floor .* cqdt only"):
        prepare(preset("toy", task="toy", algo="qdt", ctg_floor="own"), tmp_path)
    with pytest.raises(ConfigError, match="unknown TrainConfig preset 'gpu-huge'"):
        preset("gpu-huge")
    with pytest.raises(ConfigError, match="unknown TrainConfig fields"):
        preset("toy", not_a_field=1)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("clip_grad", -1.0),
        ("clip_grad", float("nan")),
        ("init_temperature", float("nan")),
        ("lr", float("inf")),
        ("target_return", float("nan")),
        ("augment_percent", -0.1),
        ("augment_percent", float("nan")),
        ("ema_decay", 1.0),
        ("ema_decay", float("nan")),
    ],
)
def test_train_refuses_non_finite_or_negative_settings(
    tmp_path: Path, field: str, value: float
) -> None:
    from cqdt.train import train

    cfg = preset("toy", task="toy", algo="cdt", out=str(tmp_path / "run"), **{field: value})
    with pytest.raises(ConfigError, match=f"TrainConfig.{field} must be finite"):
        train(cfg, quiet=True)
    assert not (tmp_path / "run").exists()  # refused before anything was written


def test_length_checks_come_before_the_critics(tmp_path: Path) -> None:
    from cqdt.data.dsrl import save_dsrl
    from cqdt.data.toy import generate_toy_dataset

    with pytest.raises(ConfigError, match="seq_len 6 is longer than Toy's episodes"):
        prepare(preset("toy", task="toy", algo="cqdt", seq_len=6), tmp_path / "a")
    data = generate_toy_dataset()
    data["timeouts"][:-1] = False  # one 1500-step trajectory in a 5-step task
    save_dsrl(tmp_path / "long.hdf5", data)
    cfg = preset("toy", task="toy", algo="cqdt", dataset=str(tmp_path / "long.hdf5"))
    with pytest.raises(ConfigError, match="a trajectory has 1500 steps"):
        prepare(cfg, tmp_path / "b")
    assert not (tmp_path / "a" / "critics").exists() and not (tmp_path / "b" / "critics").exists()


def test_paper_preset_is_table5() -> None:
    cfg = preset("paper")
    model, opt = cfg.model, cfg.optim
    assert (model.embedding_dim, model.num_layers, model.num_heads, model.seq_len) == (
        128,
        3,
        8,
        10,
    )
    assert (opt.batch_size, opt.update_steps, opt.lr, opt.weight_decay) == (
        2048,
        100_000,
        1e-4,
        1e-4,
    )
    assert model.attention_dropout == model.residual_dropout == model.embedding_dropout == 0.1
    assert set(PRESETS) >= {"paper", "cpu-small", "toy"}


def test_cpu_preset_is_the_measured_recipe() -> None:
    """The `cpu` preset is cpu-small's model and critics with the recipe of issue 14's
    measurements: a 2-step context, O(1) tokens, capped-balanced trajectory weights, a
    cosine decay over 12k updates of 256 windows (docs/RESULTS.md, "The cpu preset" and the
    batch-256 section), and critics that relabel on CarCircle ("Critics that relabel")."""
    cpu, small = preset("cpu"), preset("cpu-small")
    assert cpu.preset == "cpu"
    assert (cpu.model.embedding_dim, cpu.model.num_layers, cpu.model.num_heads) == (64, 1, 4)
    assert (cpu.model.seq_len, cpu.model.reward_scale, cpu.model.cost_scale) == (2, 0.002, 0.02)
    assert not cpu.model.cost_transform
    assert (cpu.optim.batch_size, cpu.optim.update_steps, cpu.optim.lr) == (256, 12_000, 3e-4)
    assert (cpu.optim.lr_schedule, cpu.optim.sample_weights) == ("cosine", "cost_balanced_capped")
    # its critics: the cpu CPQ preset (cpu-small's 20k updates and four named deviations)
    assert cpu.relabel == dataclasses.replace(small.relabel, cpq_preset="cpu")
    assert cpu.baselines == small.baselines
    assert cpu.eval.eval_every == 2000 and cpu.eval.eval_episodes == small.eval.eval_episodes
    # the whole budget's lr schedule: warmup to 3e-4, then down to 3e-5 at the last update
    factor = lr_factor(cpu)
    assert factor(199) == 1.0 and factor(11_999) == pytest.approx(0.1)


def test_cli_options_override_the_chosen_preset() -> None:
    parser = argparse.ArgumentParser()
    train_cmd.add_arguments(parser)
    ns = parser.parse_args(["--preset", "cpu-small", "--lr", "0.5", "--algo", "qdt", "--no-pf"])
    cfg = from_namespace(TrainConfig, ns, base=preset(ns.preset))
    assert cfg.optim.lr == 0.5 and cfg.algo == "qdt" and not cfg.relabel.pf
    assert cfg.preset == "cpu-small"
    assert cfg.model.embedding_dim == PRESETS["cpu-small"]["embedding_dim"]


def test_plots_write_pngs(tmp_path: Path) -> None:
    with MetricsLogger(tmp_path / "run", tensorboard=False) as log:
        for step in range(1, 4):
            log.log(step, {"train/loss": 1.0 / step, "train/entropy": 0.1 * step})
    rows = [{"target_cost": c, "reward": 10.0 + c, "cost": c, "cost_std": 1.0} for c in (0.0, 10.0)]
    for path in (
        plot_learning_curves({"A": tmp_path / "run" / "metrics.csv"}, tmp_path / "c.png"),
        plot_target_sweep({"A": rows}, tmp_path / "s.png", kappa=10.0),
    ):
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_keep_unchanged_decides_whether_untouched_copies_join_the_data(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Critics that never dominate (Q_r far below any RTG) relabel nothing; the paper's
    # T ∪ {τ'} then adds a copy of every trajectory, the set reading adds none.
    import cqdt.pipeline as pipeline

    def no_gain(cfg, task, dataset, out, quiet):  # type: ignore[no-untyped-def]
        n = dataset["rewards"].shape[0]
        return np.full((2, n), -1e3, np.float32), np.zeros((2, n), np.float32), None

    monkeypatch.setattr(pipeline, "critic_values", no_gain)
    counts = {}
    for keep in (True, False):
        cfg = preset("toy", task="toy", algo="cqdt", pf=False, keep_unchanged=keep)
        data = prepare(cfg, tmp_path)
        assert data.stats["relabeled_steps"] == 0
        counts[keep] = data.relabeled.n_traj
    assert counts[True] == 2 * counts[False] == 2 * 300


def test_ctg_floor_reaches_the_relabel_and_keeps_the_ctg_honest(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Critics that promise more reward at a negative cost everywhere: the published rule
    # writes negative CTG labels; under `own` the relabeled CTG is the plain one and the
    # RTG is still raised, so the floor passes from the config to the Rust core.
    import cqdt.pipeline as pipeline

    def optimistic(cfg, task, dataset, out, quiet):  # type: ignore[no-untyped-def]
        n = dataset["rewards"].shape[0]
        return np.full((2, n), 1e3, np.float32), np.full((2, n), -5.0, np.float32), None

    monkeypatch.setattr(pipeline, "critic_values", optimistic)
    runs = {}
    for floor in ("none", "own"):
        cfg = preset("toy", task="toy", algo="cqdt", pf=False, ctg_floor=floor)
        runs[floor] = data = prepare(cfg, tmp_path)
        assert data.stats["ctg_floor"] == floor and data.stats["relabeled_steps"] > 0
    n = runs["own"].relabeled.rewards.shape[0]
    for floor, data in runs.items():
        plain_ctg, new_ctg = data.relabeled.ctg_labels[:n], data.relabeled.ctg_labels[n:]
        assert (data.relabeled.rtg_labels[n:] > data.relabeled.rtg_labels[:n]).any()
        if floor == "own":
            np.testing.assert_array_equal(new_ctg, plain_ctg)
        else:
            assert (new_ctg < 0).any()
    with pytest.raises(ConfigError, match="ctg_floor"):
        prepare(preset("toy", task="toy", algo="cqdt", ctg_floor="below"), tmp_path)


def test_a_run_with_a_weight_average_deploys_the_average(tmp_path: Path) -> None:
    import torch

    from cqdt.checkpoint import load_checkpoint
    from cqdt.train import CHECKPOINT, load_policy, train

    cfg = preset(
        "toy", task="toy", algo="cdt", out=str(tmp_path / "run"), update_steps=30, ema_decay=0.9
    )
    run = train(cfg, quiet=True, final_eval=False)
    state = load_checkpoint(run / CHECKPOINT)["trainer"]
    model, loaded = load_policy(run)
    assert loaded.optim.ema_decay == 0.9
    for name, tensor in model.state_dict().items():
        assert torch.equal(tensor, state["ema_model"][name]), name
    assert any(not torch.equal(state["ema_model"][n], t) for n, t in state["model"].items())
