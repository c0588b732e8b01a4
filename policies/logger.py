"""Training logs: one tidy CSV (step, time_s, key, value) and TensorBoard scalars, namespaced keys.

Keys are ``train/...`` (returns, speed), ``eval/...`` (deterministic evaluation) and ``loss/...``.
On resume the rows logged after the checkpoint's step are dropped, so the logs read as one run.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

CSV_NAME = "metrics.csv"


class RunLogger:
    """Appends scalars to ``<run>/metrics.csv`` and, when ``tensorboard``, to ``<run>/tb/``."""

    def __init__(self, run_dir: Path, tensorboard: bool = True, resume_step: int | None = None) -> None:
        self.path = run_dir / CSV_NAME
        if resume_step is not None and self.path.exists():
            text = self.path.read_text()
            if not text.endswith("\n"):  # a run killed mid-write leaves a half row: drop it
                text = text[: text.rfind("\n") + 1]
            rows = list(csv.reader(text.splitlines()))
            keep = [rows[0]] + [r for r in rows[1:] if len(r) == 4 and r[0].isdigit() and int(r[0]) <= resume_step]
            with self.path.open("w", newline="") as f:
                csv.writer(f).writerows(keep)
        new = not self.path.exists()
        self._f = self.path.open("a", newline="")
        self._csv = csv.writer(self._f)
        if new:
            self._csv.writerow(["step", "time_s", "key", "value"])
        self._tb: Any = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            # purge_step drops events written after the checkpoint by an interrupted run
            self._tb = SummaryWriter(str(run_dir / "tb"), purge_step=resume_step)

    def log(self, step: int, time_s: float, values: dict[str, float]) -> None:
        for k, v in values.items():
            if v is None or not math.isfinite(float(v)):
                continue
            self._csv.writerow([step, f"{time_s:.3f}", k, f"{float(v):.6g}"])
            if self._tb is not None:
                self._tb.add_scalar(k, float(v), step)
        self._f.flush()

    def close(self) -> None:
        self._f.close()
        if self._tb is not None:
            self._tb.close()


def read_metrics(run_dir: Path) -> dict[str, list[tuple[int, float]]]:
    """The CSV back as key -> [(step, value), ...]."""
    out: dict[str, list[tuple[int, float]]] = {}
    with (run_dir / CSV_NAME).open(newline="") as f:
        for r in csv.DictReader(f):
            out.setdefault(r["key"], []).append((int(r["step"]), float(r["value"])))
    return out
