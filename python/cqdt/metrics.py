"""A small metrics logger: CSV always, TensorBoard when available."""

from __future__ import annotations

import csv
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from cqdt.errors import NonFiniteError

log = logging.getLogger(__name__)


class MetricsLogger:
    """Append scalar metrics per step to `<dir>/metrics.csv` and TensorBoard event files.

    The CSV is appended to on resume, so one run's curve survives interruptions; each row
    is flushed, so a killed run loses at most the row being written.
    """

    def __init__(self, out_dir: str | Path, tensorboard: bool = True) -> None:
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.csv_path = self.dir / "metrics.csv"
        self._fh = open(self.csv_path, "a", newline="")
        self._writer = csv.writer(self._fh)
        if self.csv_path.stat().st_size == 0:
            self._writer.writerow(["step", "key", "value"])
        self._tb: Any = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self._tb = SummaryWriter(log_dir=str(self.dir / "tb"))
            except Exception as err:  # tensorboard missing or broken: CSV still works
                log.info("TensorBoard disabled: %s", err)

    def log(self, step: int, values: dict[str, float]) -> None:
        """Record `values` at `step`."""
        for key, value in values.items():
            self._writer.writerow([step, key, f"{float(value):.6g}"])
            if self._tb is not None:
                self._tb.add_scalar(key, float(value), step)
        self._fh.flush()

    def close(self) -> None:
        """Flush and close all back ends."""
        self._fh.close()
        if self._tb is not None:
            self._tb.close()

    def __enter__(self) -> MetricsLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_metrics(path: str | Path) -> dict[str, list[tuple[int, float]]]:
    """Read a metrics.csv back as {key: [(step, value), ...]} (for plots and tests)."""
    out: dict[str, list[tuple[int, float]]] = {}
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            out.setdefault(row["key"], []).append((int(row["step"]), float(row["value"])))
    return out


def kappa_scalars(metrics: Mapping[str, torch.Tensor], kappas: Sequence[float]) -> dict[str, float]:
    """Per-κ metric tensors [m] → {"key": mean over κ, "key/k=κ": value}."""
    out: dict[str, float] = {}
    for key, value in metrics.items():
        v = value.detach().float().cpu().reshape(-1)
        out[key] = float(v.mean())
        if v.numel() == len(kappas) and len(kappas) > 1:
            out.update(
                {f"{key}/k={k:g}": float(x) for k, x in zip(kappas, v.tolist(), strict=True)}
            )
    return out


def check_finite(
    metrics: Mapping[str, torch.Tensor], step: int, run_dir: Path, *, what: str
) -> None:
    """Stop at the first update whose losses (or α) are NaN or infinite (one sync per step);
    the checkpoint on disk predates it and is kept."""
    flat = torch.cat([v.detach().float().reshape(-1) for v in metrics.values()])
    if bool(torch.isfinite(flat).all()):
        return
    bad = next(k for k, v in metrics.items() if not bool(torch.isfinite(v).all()))
    raise NonFiniteError(
        f"{what} update {step}: {bad} is not finite; {run_dir / 'checkpoint.pt'} (if any) is "
        "the last good state"
    )
