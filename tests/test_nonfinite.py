"""NaN and inf are caught at the update where they first appear: the run stops with one line
naming the update and the quantity, and the last good checkpoint stays on disk."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch
from cli_env import cli_env

from cqdt.critics import train_cpq
from cqdt.data import toy
from cqdt.data.dsrl import save_dsrl
from cqdt.errors import NonFiniteError
from cqdt.pipeline import cpq_config
from cqdt.presets import preset
from cqdt.train import CHECKPOINT, train


def _poisoned(tmp_path: Path, key: str, value: float) -> Path:
    data = toy.generate_toy_dataset()
    data[key] = data[key].copy()
    data[key][7] = value  # finite, so the file loader accepts it; training cannot
    path = tmp_path / f"toy_{key}.hdf5"
    save_dsrl(path, data)
    return path


def test_a_huge_action_stops_cdt_at_its_first_nonfinite_update(tmp_path: Path) -> None:
    cfg = preset(
        "toy",
        task="toy",
        algo="cdt",
        dataset=str(_poisoned(tmp_path, "actions", 1e30)),
        out=str(tmp_path / "run"),
        update_steps=400,
        checkpoint_every=1,
        device="cpu",
        num_threads=1,
    )
    with pytest.raises(NonFiniteError, match=r"update \d+: train/(loss|grad_norm) is") as err:
        train(cfg, quiet=True)
    assert "\n" not in str(err.value)
    ckpt = tmp_path / "run" / CHECKPOINT
    if ckpt.exists():  # whatever was saved is a good state
        assert "last good checkpoint" in str(err.value)
        state = torch.load(ckpt, weights_only=True)["trainer"]["model"]
        assert all(bool(v.isfinite().all()) for v in state.values())


def test_a_huge_reward_stops_cpq_instead_of_finishing_with_nan(tmp_path: Path) -> None:
    from cqdt.data.dsrl import load_dsrl

    data = load_dsrl(_poisoned(tmp_path, "rewards", 3e38))
    with pytest.raises(NonFiniteError, match=r"CPQ update \d+: .* is not finite"):
        train_cpq(data, toy.CPQ_KAPPAS, cpq_config("smoke"), tmp_path / "cpq", episode_len=5)


def test_cli_reports_it_in_one_line(tmp_path: Path) -> None:
    path = _poisoned(tmp_path, "actions", 1e30)
    cmd = [sys.executable, "-m", "cqdt.cli", "train", "--quiet", "--preset", "toy"]
    cmd += ["--task", "toy", "--algo", "cdt", "--dataset", str(path), "--out", str(tmp_path / "r")]
    cmd += ["--update-steps", "400", "--device", "cpu", "--num-threads", "1"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=cli_env())
    assert done.returncode == 2
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert lines[-1].startswith("cqdt train: error: update ") and "Traceback" not in done.stderr
