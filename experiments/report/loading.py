"""The comparison study's results loaded for its report: finished cells, training runs and their logs."""

from __future__ import annotations

import csv
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from experiments.stats import Summary, summarize
from experiments.study import RESULT, SOURCE_ROOT, StudyPreset, Unit

PAPER_ALGO_ORDER = ("ddpg", "sac", "ppo", "trpo", "maddpg")
BASELINE_LABELS = {("scripted", "p2d"): "scripted (A*)", ("scripted", "course3d"): "scripted (rays)"}
"""The baselines' column names: P2D's scripted pilot flies the A* path with reactive avoidance, Course3D's
checkpoint guidance with avoidance from the rays."""


def column_label(name: str, env: str) -> str:
    """A table column / figure legend name: DDPG, ..., or 'scripted (A*)' / 'scripted (rays)' for the baseline."""
    return BASELINE_LABELS.get((name, env), name.upper())


def describe_training(meta: dict[str, Any], env: str) -> str:
    """Where a policy trained, from its run.json or sidecar (``scenario``, ``env_options``, ``num_agents``):
    'procedural worlds (...)' or 'map 1 (map01_n6.toml, 6 UAVs)'."""
    opts = meta.get("env_options") or {}
    scenario = meta.get("scenario")
    # a P2D training without a scenario can only have flown procedural worlds (sidecars written before
    # they recorded env_options)
    worlds = opts.get("worlds") or ("procedural" if env == "p2d" and not scenario else "scenario")
    if worlds == "procedural":
        sizes = opts.get("swarm_sizes")
        if env != "p2d":
            return f"procedural courses (template {Path(str(scenario)).name})" if scenario else "procedural courses"
        if sizes:
            return f"procedural worlds with {', '.join(str(n) for n in sizes)} UAVs"
        try:
            from flightsim.envs.p2d_worlds import default_world_params

            drawn = list(default_world_params().swarm_sizes)
            what = f"swarm size drawn from {drawn[0]}..{drawn[-1]} every episode"
        except (ImportError, OSError, ValueError):
            what = f"up to {meta.get('num_agents', '?')} UAVs"
        return f"procedural worlds ({what})"
    if not scenario:
        return "unknown (no scenario recorded)"
    name = Path(str(scenario)).name
    n = meta.get("num_agents")
    m = re.fullmatch(r"map(\d+)_n\d+\.toml", name)
    if m:
        return f"map {int(m.group(1))} ({name}" + (f", {n} UAVs)" if n else ")")
    return f"{name} ({n} UAVs)" if n else name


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
        """The trained algorithms (ranked against the paper)."""
        self.baselines = [b for b in preset.baselines]
        """The baselines flown beside them (no training; not ranked: the paper has no such column)."""
        self.columns = self.algos + self.baselines
        """Every column of the per-algorithm tables and figures: the algorithms, then the baselines."""

    def training_meta(self, unit: Unit) -> dict[str, Any] | None:
        """The metadata of the policy an eval unit flies: its training's run.json (trained in this
        study) or the shipped policy's sidecar (``--reuse``); None for a baseline or when not there."""
        if unit.depends:
            path = self.out / unit.depends / "run.json"
        elif unit.policy_file:
            path = Path(unit.policy_file)
            path = (path if path.is_absolute() else SOURCE_ROOT / path).with_name(path.name + ".json")
        else:
            return None
        try:
            meta = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            return None
        return meta if isinstance(meta, dict) else None

    def training_origins(self) -> dict[str, dict[str, list[str]]]:
        """env -> algo -> where the policies its cells fly were trained (:func:`describe_training`),
        read from the run metadata and sidecars, not from the preset."""
        out: dict[str, dict[str, list[str]]] = {}
        seen: set[str] = set()
        for u in self.units:
            if u.kind != "eval" or u.algo not in self.algos:
                continue
            src = u.depends or u.policy_file
            if src in seen:
                continue
            seen.add(src)
            meta = self.training_meta(u)
            if meta is None:
                continue
            where = describe_training(meta, u.env)
            lst = out.setdefault(u.env, {}).setdefault(u.algo, [])
            if where not in lst:
                lst.append(where)
        return out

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
