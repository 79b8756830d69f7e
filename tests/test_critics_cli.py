"""`cqdt critics` end to end on a tiny file: trains, resumes idempotently, reports bad input."""

from __future__ import annotations

from test_critics_cmdp import lane_cmdp, single_thread  # noqa: F401

from cqdt.cli import main
from cqdt.critics import CriticBank


def test_cli_trains_and_rejects_bad_kappas(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    from cqdt.data.dsrl import save_dsrl

    path = save_dsrl(tmp_path / "lane.hdf5", lane_cmdp(8, 5, end="timeout"))
    out = tmp_path / "run"
    small = [
        "--preset",
        "cpu-small",
        "--update-steps",
        "3",
        "--vae-steps",
        "2",
        "--batch-size",
        "16",
        "--actor-hidden",
        "16",
        "--critic-hidden",
        "16",
        "--vae-hidden",
        "16",
        "--amp",
        "off",
        "--quiet",
    ]
    args = ["critics", "--dataset", str(path), "--kappas", "2", "5", "--out", str(out), *small]
    assert main(args) == 0
    bank = CriticBank.load(out)
    assert bank.kappas == (2.0, 5.0) and bank.episode_len == 5  # longest trajectory
    assert bank.config.critic_hidden == (16,) and bank.config.penalty == "paper"
    assert main(args) == 0  # finished run: resumes as a no-op
    capsys.readouterr()
    bad = [
        "critics",
        "--dataset",
        str(path),
        "--kappas",
        "-3",
        "--out",
        str(tmp_path / "b"),
        *small,
    ]
    assert main(bad) == 2
    assert "kappas[0] = -3.0" in capsys.readouterr().err
    assert main(["critics", "--dataset", str(path), "--out", str(tmp_path / "c"), *small]) == 2
    assert "--kappas" in capsys.readouterr().err
