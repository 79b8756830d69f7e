"""`cqdt collect` and `cqdt dataset`: DSRL layout, resume after interruption, PPO-Lag path,
the CLI round trip (info plot, transforms, errors)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from cqdt import cli
from cqdt.data import collect as collect_mod
from cqdt.data.collect import CollectConfig, collect
from cqdt.data.dsrl import DSRL_KEYS, load_dsrl, read_attrs
from cqdt.data.trajectories import offsets_of, trajectory_returns
from cqdt.errors import ConfigError

pytestmark = pytest.mark.bullet

SMALL = CollectConfig(
    task="CarRun", budget_steps=800, chunk_steps=200, seed=4, max_cost=float("inf")
)


def test_scripted_collect_writes_dsrl_layout(tmp_path: Path) -> None:
    out = tmp_path / "carrun.hdf5"
    report = collect(dataclasses.replace(SMALL, budget_steps=600), out, progress=False)
    assert report["episodes"] == 3 and report["steps"] == 600 and report["kept"] == 3
    assert not (tmp_path / "carrun.hdf5.work").exists()  # work folder removed on success
    with h5py.File(out) as fh:
        assert sorted(fh) == sorted(DSRL_KEYS)
        assert {k: fh[k].dtype.str for k in fh} == {
            "observations": "<f4",
            "next_observations": "<f4",
            "actions": "<f4",
            "rewards": "<f4",
            "costs": "<f4",
            "terminals": "|b1",
            "timeouts": "|b1",
        }
    data = load_dsrl(out, obs_dim=7, act_dim=2)
    off = offsets_of(data)
    assert off.tolist() == [0, 200, 400, 600]  # Car never terminates: T rows, timeout last
    assert data["timeouts"].sum() == 3 and not data["terminals"].any()
    inner = np.ones(600, dtype=bool)
    inner[off[1:] - 1] = False
    np.testing.assert_array_equal(
        data["next_observations"][inner], data["observations"][1:][inner[:-1]]
    )
    assert set(np.unique(data["costs"])) <= {0.0, 1.0}
    assert np.abs(data["actions"]).max() <= 1.0
    rewards, _ = trajectory_returns(data)
    assert np.ptp(rewards) > 20  # random parameters spread the episodes
    attrs = read_attrs(out)
    assert attrs["method"] == "scripted" and attrs["collected_steps"] == 600


def test_interrupted_collect_resumes_to_the_same_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    whole = tmp_path / "whole.hdf5"
    collect(SMALL, whole, progress=False)
    part = tmp_path / "part.hdf5"
    real_commit = collect_mod._Run.commit
    calls = {"n": 0}

    def crash_after_two(self, *args, **kwargs):
        if calls["n"] == 2:
            raise KeyboardInterrupt
        calls["n"] += 1
        return real_commit(self, *args, **kwargs)

    monkeypatch.setattr(collect_mod._Run, "commit", crash_after_two)
    with pytest.raises(KeyboardInterrupt):
        collect(SMALL, part, progress=False)
    monkeypatch.setattr(collect_mod._Run, "commit", real_commit)
    work = tmp_path / "part.hdf5.work"
    assert json.loads((work / "state.json").read_text())["chunks"] == 2 and not part.exists()
    (work / "chunk_000002.hdf5").write_text("half-written chunk from a crash")
    collect_mod._Run(work, SMALL, "scripted", fresh=False)  # what a resume does first
    assert not (work / "chunk_000002.hdf5").exists()  # uncommitted chunk discarded
    report = collect(SMALL, part, progress=False)
    assert report["steps"] == 800
    a, b = load_dsrl(whole), load_dsrl(part)
    for key in DSRL_KEYS:
        assert a[key].tobytes() == b[key].tobytes(), key


def test_mismatched_work_folder_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "d.hdf5"
    cfg = dataclasses.replace(SMALL, budget_steps=200)
    collect(cfg, out, progress=False, keep_work=True)
    with pytest.raises(ConfigError, match="remove it or pass --fresh"):
        collect(dataclasses.replace(cfg, seed=99), out, progress=False)
    collect(dataclasses.replace(cfg, seed=99), out, progress=False, fresh=True)


def test_ppo_lag_collect_checkpoints_policy(tmp_path: Path) -> None:
    out = tmp_path / "drone.hdf5"
    cfg = CollectConfig(
        task="DroneRun",
        budget_steps=300,
        chunk_steps=150,
        seed=0,
        max_cost=float("inf"),
        max_trajectories=0,
    )
    report = collect(cfg, out, progress=False, keep_work=True)
    assert report["method"] == "ppo_lag" and report["steps"] >= 300
    state = json.loads((tmp_path / "drone.hdf5.work" / "state.json").read_text())
    assert state["policy"] and (tmp_path / "drone.hdf5.work" / state["policy"]).is_file()
    assert len(list((tmp_path / "drone.hdf5.work").glob("policy_*.pt"))) == 1
    # DroneRun's limit falls from 100 to 5 over the run (Table 2, rescaled to the budget)
    assert 5.0 < report["final_cost_limit"] < 100.0
    more = collect(dataclasses.replace(cfg, budget_steps=450), out, progress=False)
    assert more["steps"] >= 450 and more["episodes"] > report["episodes"]
    data = load_dsrl(out, obs_dim=17, act_dim=4)
    assert offsets_of(data).size - 1 == more["episodes"]


def test_cli_collect_info_transform(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "c.hdf5"
    assert (
        cli.main(
            [
                "collect",
                "--task",
                "CarRun",
                "--out",
                str(out),
                "--budget-steps",
                "600",
                "--seed",
                "1",
                "--max-cost",
                "inf",
                "--quiet",
            ]
        )
        == 0
    )
    png = tmp_path / "c.png"
    assert cli.main(["dataset", "info", str(out), "--plot", str(png)]) == 0
    text = capsys.readouterr().out
    assert "trajectories  3" in text and "safe fraction" in text
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    stitched = tmp_path / "r.hdf5"
    assert (
        cli.main(["dataset", "transform", str(out), str(stitched), "--reward-stitch", "0.34"]) == 0
    )
    r0, _ = trajectory_returns(load_dsrl(out))
    r1, _ = trajectory_returns(load_dsrl(stitched))
    assert sorted(r1.tolist()) == sorted(r0.tolist())[:2]  # the best of 3 is gone
    sparse = tmp_path / "s.hdf5"
    assert cli.main(["dataset", "transform", str(out), str(sparse), "--sparse-reward"]) == 0
    s = load_dsrl(sparse)
    np.testing.assert_allclose(trajectory_returns(s)[0], r0, rtol=1e-5)
    assert np.count_nonzero(s["rewards"]) <= 60
    assert "sparse_reward" in read_attrs(sparse)["transform"]
    before = out.read_bytes()
    same = str(tmp_path / "." / out.name)  # the same file, spelled differently
    assert cli.main(["dataset", "transform", str(out), same, "--sparse-reward"]) == 2
    assert "is the input file" in capsys.readouterr().err
    assert out.read_bytes() == before
    (tmp_path / "junk.hdf5").write_text("junk")
    assert cli.main(["dataset", "info", str(tmp_path / "junk.hdf5"), "--no-plot"]) == 2
    assert "not an HDF5 file" in capsys.readouterr().err
    assert cli.main(["collect", "--task", "Nope", "--out", str(tmp_path / "n.hdf5")]) == 2
