"""Resumable training: kill -9 mid-run, restart, end bit-identical to an uninterrupted run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from cli_env import cli_env

import cqdt
from cqdt.checkpoint import load_checkpoint, save_checkpoint
from cqdt.errors import CheckpointError, ConfigError
from cqdt.presets import preset
from cqdt.train import CHECKPOINT, load_policy, train

STEPS, EVERY = 200, 25
OPTIONS = {
    "task": "toy",
    "algo": "cdt",
    "update_steps": STEPS,
    "checkpoint_every": EVERY,
    "num_threads": 1,
    "device": "cpu",
    "log_every": 25,
}


def _cli(out: Path, algo: str = "cdt") -> list[str]:
    args = [
        sys.executable,
        "-m",
        "cqdt.cli",
        "train",
        "--quiet",
        "--preset",
        "toy",
        "--out",
        str(out),
    ]
    for key, value in {**OPTIONS, "algo": algo}.items():
        args += ["--" + key.replace("_", "-"), str(value)]
    return args


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["cdt", "bcq-lag"])
def test_kill_minus_nine_then_resume_matches_uninterrupted(tmp_path: Path, algo: str) -> None:
    """CDT and a baseline (BCQ-L: VAE, critics, targets, PID state, one generator)."""
    opts = {**OPTIONS, "algo": algo}
    ref = train(preset("toy", out=str(tmp_path / "ref"), **opts), quiet=True, final_eval=False)
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        _cli(out, algo), env=cli_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    ckpt = out / CHECKPOINT
    deadline = time.monotonic() + 120
    while not ckpt.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert proc.poll() is None, "the run finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    mid = load_checkpoint(ckpt)["trainer"]["step"]
    assert 0 < mid < STEPS and mid % EVERY == 0
    done = subprocess.run(
        _cli(out, algo), env=cli_env(), capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-2000:]
    final = load_checkpoint(ckpt)
    assert final["trainer"]["step"] == STEPS
    want = load_checkpoint(ref / CHECKPOINT)["trainer"]
    for key, tensor in want["model"].items():
        assert torch.equal(tensor, final["trainer"]["model"][key]), key
    if algo == "cdt":
        assert final["extra"]["sampler"]["batch_index"] == STEPS
        assert torch.equal(want["log_temperature"], final["trainer"]["log_temperature"])
        model, cfg = load_policy(out)
        assert cfg.optim.update_steps == STEPS and not model.training
    else:
        from cqdt.algos.trainer import load_baseline

        policy, cfg = load_baseline(out)
        assert cfg.optim.update_steps == STEPS and cfg.algo == algo and not policy.training


def test_resume_with_a_different_config_is_refused(tmp_path: Path) -> None:
    opts = {**OPTIONS, "update_steps": 2, "log_every": 1}
    train(preset("toy", out=str(tmp_path), **opts), quiet=True, final_eval=False)
    with pytest.raises(ConfigError, match="different config"):
        train(preset("toy", out=str(tmp_path), **{**opts, "lr": 0.5}), quiet=True)
    # A speed-only field may change: the run resumes (here it is already complete).
    train(preset("toy", out=str(tmp_path), **{**opts, "keep_freed_memory": False}), quiet=True)


def test_a_failed_start_does_not_claim_the_folder(tmp_path: Path) -> None:
    opts = {**OPTIONS, "update_steps": 2, "log_every": 1}
    missing = str(tmp_path / "no_such_file.hdf5")
    with pytest.raises(cqdt.CQDTError):
        train(preset("toy", out=str(tmp_path / "run"), dataset=missing, **opts), quiet=True)
    assert not (tmp_path / "run" / "config.json").exists()
    # The corrected command runs in the same folder (it used to be a "different config").
    train(preset("toy", out=str(tmp_path / "run"), **opts), quiet=True, final_eval=False)


def test_loading_an_unfinished_run_warns(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    import json

    opts = {**OPTIONS, "update_steps": 2, "log_every": 1}
    run = train(preset("toy", out=str(tmp_path), **opts), quiet=True, final_eval=False)
    with caplog.at_level("WARNING", logger="cqdt.train"):
        load_policy(run)
    assert "unfinished" not in caplog.text
    cfg = json.loads((run / "config.json").read_text())  # as if killed after 2 of 5 updates
    cfg["optim"]["update_steps"] = 5
    (run / "config.json").write_text(json.dumps(cfg))
    with caplog.at_level("WARNING", logger="cqdt.train"):
        load_policy(run)
    assert "unfinished: its policy has 2 of 5 updates" in caplog.text


def test_corrupt_checkpoint_is_a_checkpoint_error(tmp_path: Path) -> None:
    bad = tmp_path / CHECKPOINT
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="cannot be read"):
        load_checkpoint(bad)
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")
    save_checkpoint(bad, {"step": 1}, note="x")
    assert load_checkpoint(bad)["extra"] == {"note": "x"}


def test_flipped_bytes_in_tensor_data_are_caught_by_the_checksum(tmp_path: Path) -> None:
    path = tmp_path / CHECKPOINT
    weights = torch.arange(4096, dtype=torch.float32)
    save_checkpoint(path, {"model": {"w": weights}, "step": 3})
    assert torch.equal(load_checkpoint(path)["trainer"]["model"]["w"], weights)
    raw = bytearray(path.read_bytes())
    # the tensor's storage: find its bytes in the zip (stored uncompressed) and flip 64 of them
    at = raw.find(weights[1000:1016].numpy().tobytes())
    assert at > 0
    raw[at : at + 64] = bytes(b ^ 0xFF for b in raw[at : at + 64])
    path.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="checksum mismatch"):
        load_checkpoint(path)


def test_orphan_temp_files_of_a_killed_save_are_removed_on_the_next_run(tmp_path: Path) -> None:
    from cqdt.io import folder_lock

    orphan = tmp_path / ".checkpoint.pt.abc123.tmp"  # what atomic_path leaves after kill -9
    orphan.write_bytes(b"half a checkpoint")
    keep = tmp_path / "notes.tmp"  # not one of ours
    keep.write_text("x")
    with folder_lock(tmp_path):
        assert not orphan.exists() and keep.exists()


def test_a_second_writer_is_refused_with_the_holders_pid(tmp_path: Path) -> None:
    from cqdt.io import folder_lock

    with folder_lock(tmp_path):
        with pytest.raises(
            ConfigError, match=rf"in use by another cqdt process \(PID {os.getpid()}\)"
        ):
            train(preset("toy", out=str(tmp_path), **OPTIONS), quiet=True)
    # released: the same folder trains
    train(
        preset("toy", out=str(tmp_path), **{**OPTIONS, "update_steps": 2}),
        quiet=True,
        final_eval=False,
    )


def test_a_full_disk_during_a_checkpoint_says_disk_full(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import errno

    from cqdt import io

    def failing_save(obj: object, f: object) -> None:
        raise RuntimeError("[enforce fail at inline_container.cc:603] . PytorchStreamWriter failed")

    monkeypatch.setattr(torch, "save", failing_save)
    monkeypatch.setattr(io, "free_bytes", lambda folder: 0)
    with pytest.raises(OSError, match="disk full") as err:
        save_checkpoint(tmp_path / CHECKPOINT, {"step": 1})
    assert err.value.errno == errno.ENOSPC and err.value.filename == str(tmp_path / CHECKPOINT)
    assert list(tmp_path.iterdir()) == []  # no partial file, no orphan


def test_resume_keys_on_the_data_not_on_how_paths_are_spelled(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import shutil

    from cqdt.data import toy
    from cqdt.data.dsrl import save_dsrl

    data = toy.generate_toy_dataset()
    save_dsrl(tmp_path / "toy.hdf5", data)
    opts = {**OPTIONS, "update_steps": 4, "checkpoint_every": 2}
    first = preset("toy", out=str(tmp_path / "run"), dataset=str(tmp_path / "toy.hdf5"), **opts)
    train(first, quiet=True, final_eval=False)
    monkeypatch.chdir(tmp_path)
    # a trailing slash, a relative dataset path, then the whole folder moved: one run
    train(preset("toy", out="run/", dataset="toy.hdf5", **opts), quiet=True, final_eval=False)
    shutil.move(tmp_path / "run", tmp_path / "moved")
    shutil.copy(tmp_path / "toy.hdf5", tmp_path / "copy.hdf5")
    done = train(
        preset("toy", out="moved", dataset="copy.hdf5", **opts),
        quiet=True,
        final_eval=False,
    )
    assert load_checkpoint(done / CHECKPOINT)["trainer"]["step"] == 4
    # the same path with other content (one reward in the middle) is refused
    data["rewards"] = data["rewards"].copy()
    data["rewards"][len(data["rewards"]) // 2] += 1.0
    save_dsrl(tmp_path / "copy.hdf5", data)
    with pytest.raises(ConfigError, match="was trained on other data"):
        train(preset("toy", out="moved", dataset="copy.hdf5", **opts), quiet=True)
