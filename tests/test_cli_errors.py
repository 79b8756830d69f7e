"""Every user error of the CLI is one line naming the problem, with a non-zero exit code and
no traceback; Ctrl-C ends with a "resume" line and exit code 130."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from cli_env import cli_env

from cqdt.data import toy
from cqdt.data.dsrl import save_dsrl


def _cqdt(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "cqdt.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env or cli_env())


TOY_TRAIN = ["train", "--quiet", "--preset", "toy", "--task", "toy", "--algo", "cdt"]


def _cases(tmp: Path) -> dict[str, tuple[list[str], str]]:
    """name -> (arguments, what the one line must say)."""
    data = tmp / "toy.hdf5"
    save_dsrl(data, toy.generate_toy_dataset())
    (tmp / "bad.npz").write_bytes(b"PK\x03\x04 not really a zip")
    (tmp / "a_file").write_text("x")
    run = tmp / "corrupt_run"
    run.mkdir()
    (run / "config.json").write_text("{ not json")
    work = tmp / "broken.hdf5.work"
    work.mkdir()
    (work / "state.json").write_text("{}")
    spec = tmp / "bad.toml"
    spec.write_text('[grid]\ntasks = ["toy"]\nalgos = ["dqn"]\nseeds = [0]\n')
    cases = {
        "bad npz for --critics": (
            ["relabel", "--dataset", str(data), "--critics", str(tmp / "bad.npz")],
            "not a readable .npz",
        ),
        "unwritable --out": ([*TOY_TRAIN, "--out", str(tmp / "a_file" / "run")], "Not a directory"),
        "cuda without CUDA": ([*TOY_TRAIN, "--out", str(tmp / "r1"), "--device", "cuda"], "CUDA"),
        "corrupt config.json": ([*TOY_TRAIN, "--out", str(run)], "unreadable config"),
        "missing dataset": (
            [*TOY_TRAIN, "--out", str(tmp / "r2"), "--dataset", "nope.hdf5"],
            "nope",
        ),
        "unknown task": (["train", "--task", "Pong", "--out", str(tmp / "r3")], "unknown task"),
        "transform onto itself": (
            ["dataset", "transform", str(data), str(data), "--sparse-reward"],
            "is the input file",
        ),
        "bad sweep spec": (["sweep", str(spec), "--out", str(tmp / "sw")], "grid.algos"),
        "critics report of no run": (
            ["critics", "report", str(tmp), "--task", "toy"],
            "not a CPQ run directory",
        ),
        "evaluate no run": (["evaluate", str(tmp / "nothing")], "nothing"),
        "broken collect work folder": (
            [
                "collect",
                "--task",
                "CarCircle",
                "--out",
                str(tmp / "broken.hdf5"),
                "--budget-steps",
                "10",
            ],
            "--fresh",
        ),
        "non-finite option": ([*TOY_TRAIN, "--out", str(tmp / "r4"), "--lr", "nan"], "lr"),
        "negative clip": ([*TOY_TRAIN, "--out", str(tmp / "r5"), "--clip-grad", "-1"], "clip_grad"),
    }
    import torch

    if torch.cuda.is_available():  # then --device cuda is no error
        del cases["cuda without CUDA"]
    return cases


@pytest.mark.slow
def test_every_user_error_is_one_line(tmp_path: Path) -> None:
    failures = []
    for name, (args, needle) in _cases(tmp_path).items():
        done = _cqdt(*args)
        lines = [line for line in done.stderr.splitlines() if line.strip()]
        ok = (
            done.returncode == 2
            and "Traceback" not in done.stderr
            and bool(lines)
            and lines[-1].startswith(f"cqdt {args[0]}")
            and needle in lines[-1]
        )
        if not ok:
            failures.append(f"{name}: rc {done.returncode}, stderr tail {done.stderr[-400:]!r}")
    assert not failures, "\n".join(failures)


@pytest.mark.slow
def test_ctrl_c_says_resume_and_exits_130(tmp_path: Path) -> None:
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "cqdt.cli", *TOY_TRAIN, "--out", str(out)]
    cmd += ["--update-steps", "100000", "--checkpoint-every", "10", "--device", "cpu"]
    # SIGINT's default disposition in the child, whoever started the suite: a shell runs a
    # background job with SIGINT ignored, and Python then installs no Ctrl-C handler.
    proc = subprocess.Popen(
        cmd,
        env=cli_env(),
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        deadline = time.monotonic() + 120
        while not (out / "checkpoint.pt").exists():
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:  # a failed test must not leave a 100k-update run behind
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130
    assert "Traceback" not in err
    assert (
        err.strip().splitlines()[-1].startswith("cqdt train: interrupted; rerun the same command")
    )
    json.loads((out / "config.json").read_text())  # the run folder is intact
