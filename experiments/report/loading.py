"""The comparison study's results loaded for its report: finished cells, training runs and their logs."""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from experiments.stats import Summary, summarize
from experiments.study import RESULT, StudyPreset, Unit

PAPER_ALGO_ORDER = ("ddpg", "sac", "ppo", "trpo", "maddpg")


@dataclass
class Cell:
    """One finished evaluation cell."""

    unit: Unit
    doc: dict[str, Any]
    """Its metrics document (:func:`experiments.evaluation.metrics_document`)."""
    folder: Path

    def value(self, key: str) -> float | None:
        """The cell's mean over episodes of the swarm value ``key``."""
        v = self.doc["summary"].get(key, {}).get("mean")
        return None if v is None else float(v)


@dataclass
class Train:
    """One finished training unit and its eval/return curve."""

    unit: Unit
    result: dict[str, Any]
    curves: dict[str, list[tuple[int, float]]]
    """Training log key -> [(step, value)] (eval/return, eval/length, ...)."""
    wall_time_s: float
    """Training time from the log, seconds."""


class StudyData:
    """Every finished unit of a study, for the tables and figures."""

    def __init__(self, out: Path, preset: StudyPreset, units: list[Unit]) -> None:
        self.out = out
        self.preset = preset
        self.units = units
        self.cells: list[Cell] = []
        self.trains: list[Train] = []
        for u in units:
            p = out / u.key / RESULT
            if not p.is_file():
                continue
            res = json.loads(p.read_text())
            if u.kind == "eval":
                self.cells.append(Cell(u, res["metrics"], out / u.key))
            else:
                self.trains.append(Train(u, res, *_read_log(out / u.key / "metrics.csv")))
        self.algos = [a for a in preset.algos]

    def select(
        self, env: str, map_no: int | None = None, size: int | None = None, algo: str | None = None
    ) -> list[Cell]:
        return [
            c
            for c in self.cells
            if c.unit.env == env
            and (map_no is None or c.unit.map == map_no)
            and (size is None or c.unit.size == size)
            and (algo is None or c.unit.algo == algo)
        ]

    def over_seeds(self, key: str, env: str, map_no: int | None, size: int | None, algo: str) -> Summary:
        return summarize([c.value(key) for c in self.select(env, map_no, size, algo)])


def _read_log(path: Path) -> tuple[dict[str, list[tuple[int, float]]], float]:
    out: dict[str, list[tuple[int, float]]] = {}
    t = 0.0
    if not path.is_file():
        return out, t
    with path.open(newline="") as fh:
        for r in csv.DictReader(fh):
            out.setdefault(r["key"], []).append((int(r["step"]), float(r["value"])))
            t = max(t, float(r["time_s"]))
    return out, t
