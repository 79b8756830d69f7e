"""`cqdt evaluate --out`: the files it writes keep a run name's dots."""

from __future__ import annotations

from pathlib import Path

import pytest

from cqdt.commands.evaluate import output_paths
from cqdt.errors import ConfigError


@pytest.mark.parametrize(
    ("out", "stem"),
    [
        ("res/variant-cdt-s0.json", "res/variant-cdt-s0"),
        ("res/variant-cdt-s0.PNG", "res/variant-cdt-s0"),
        ("res/variant-cdt-s0", "res/variant-cdt-s0"),
        # the name that lost "3-k120-cdt-s0" to with_suffix and overwrote another run's file
        (
            "res/DroneRun-reward-stitch-0.3-k120-cdt-s0",
            "res/DroneRun-reward-stitch-0.3-k120-cdt-s0",
        ),
    ],
)
def test_output_paths_keep_the_whole_name(out: str, stem: str) -> None:
    assert output_paths(out) == (Path(stem + ".json"), Path(stem + ".png"))


def test_output_paths_reject_a_folder() -> None:
    with pytest.raises(ConfigError, match="folder"):
        output_paths("/")
