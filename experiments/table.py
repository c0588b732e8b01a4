"""Policies x scenarios: the generalisation table (issue 15's bars, the shipped policies' README).

:func:`evaluate_table` flies every policy on every scenario with :func:`experiments.evaluation.evaluate`
(the same episodes and seeds for each policy) and reduces each cell to the figures the learning bars
name, pooled over the cell's episodes and UAVs:

* ``at_target``: share of UAVs whose episode ended at their goal (0..1);
* ``collision_rate``: share of UAVs that crashed (0..1);
* ``uav_collision_rate``: share of UAVs whose first collision was another UAV (0..1; a mid-air pair counts twice);
* ``path_over_astar``: mean over the UAVs that arrived of path flown / A* reference length (P2D;
  None where none arrived or there is no reference);
* ``av_m_s``: mean over all UAVs of their average velocity, m/s (the paper's AV);
* ``completed_mean``: UAVs at target per episode (mean).

A :class:`Table` writes itself as Markdown (one block per figure, policies as rows, scenarios as
columns, plus the mean over scenarios) and as a JSON document.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from experiments.evaluation import Evaluation, Policy, evaluate
from experiments.stats import summarize
from flightsim.formatting import fmt


@dataclass(frozen=True)
class Cell:
    """One policy on one scenario, pooled over its episodes and UAVs."""

    policy: str
    scenario: str
    episodes: int
    uavs: int
    """UAVs per episode."""
    at_target: float
    collision_rate: float
    path_over_astar: float | None
    av_m_s: float
    completed_mean: float
    uav_collision_rate: float | None = None
    """None in tables written before it was kept."""


def cell_of(policy: str, ev: Evaluation) -> Cell:
    """Reduce one evaluation to its :class:`Cell`."""
    uavs = [u for e in ev.episodes for u in e.metrics.uavs]
    n = max(len(uavs), 1)
    arrived = [u.path_over_reference for u in uavs if u.outcome == "done" and u.path_over_reference is not None]
    return Cell(
        policy=policy,
        scenario=ev.scenario.name,
        episodes=len(ev.episodes),
        uavs=ev.n_uavs,
        at_target=sum(u.outcome == "done" for u in uavs) / n,
        collision_rate=sum(u.outcome == "crashed" for u in uavs) / n,
        path_over_astar=(sum(arrived) / len(arrived)) if arrived else None,
        av_m_s=sum(u.av_m_s for u in uavs) / n,
        completed_mean=sum(e.metrics.completed for e in ev.episodes) / max(len(ev.episodes), 1),
        uav_collision_rate=sum(u.hit == "uav" for u in uavs) / n,
    )


FIGURES: dict[str, tuple[str, str]] = {
    "at_target": ("UAVs at target", "%"),
    "collision_rate": ("collision rate", "%"),
    "uav_collision_rate": ("mid-air collision rate (with another UAV)", "%"),
    "path_over_astar": ("path / A* (arrivals)", "x"),
    "av_m_s": ("average velocity (m/s)", ""),
}
"""The figures of a table: key -> (title, unit: '%' shown as percent)."""


@dataclass
class Table:
    """Cells of policies x scenarios, in the order evaluated."""

    cells: list[Cell] = field(default_factory=list)
    episodes: int = 0
    seed: int = 0

    @property
    def policies(self) -> list[str]:
        return list(dict.fromkeys(c.policy for c in self.cells))

    @property
    def scenarios(self) -> list[str]:
        return list(dict.fromkeys(c.scenario for c in self.cells))

    def cell(self, policy: str, scenario: str) -> Cell:
        for c in self.cells:
            if c.policy == policy and c.scenario == scenario:
                return c
        raise KeyError(f"no cell for policy {policy!r} on {scenario!r}")

    def mean(self, policy: str, key: str) -> float | None:
        """Mean over the scenarios of one figure (cells without a value left out)."""
        vals = [getattr(c, key) for c in self.cells if c.policy == policy and getattr(c, key) is not None]
        return sum(vals) / len(vals) if vals else None

    def markdown(self) -> str:
        """One Markdown table per figure: policies as rows, scenarios as columns, then their mean."""
        scns = self.scenarios
        lines: list[str] = []
        for key, (title, unit) in FIGURES.items():
            lines += [f"**{title}**", "", "| policy | " + " | ".join(scns) + " | mean |",
                      "|---|" + "---|" * (len(scns) + 1)]  # fmt: skip
            for pol in self.policies:
                row = [_show(getattr(self.cell(pol, s), key), unit) for s in scns]
                lines.append(f"| {pol} | " + " | ".join(row) + f" | {_show(self.mean(pol, key), unit)} |")
            lines.append("")
        return "\n".join(lines)

    def intervals_markdown(self, level: float = 0.95) -> str:
        """One Markdown table: per policy and figure, the mean over the scenarios with its t confidence interval.

        The scenarios are the samples (n = the policy's cells with a value), so the interval says how much
        the figure varies from one map to another, not within a map's episodes.
        """
        keys = list(FIGURES)
        lines = ["| policy | n | " + " | ".join(FIGURES[k][0] for k in keys) + " |", "|---|---|" + "---|" * len(keys)]
        for pol in self.policies:
            cells = [c for c in self.cells if c.policy == pol]
            row = []
            for k in keys:
                sm = summarize((getattr(c, k) for c in cells), level)
                unit = FIGURES[k][1]
                mean = _show(sm.mean, unit, 1)
                if sm.ci_low is None or sm.ci_high is None:
                    row.append(mean)
                else:
                    # a share's interval is cut to the shares that can be (0..1)
                    lo, hi = (max(sm.ci_low, 0.0), min(sm.ci_high, 1.0)) if unit == "%" else (sm.ci_low, sm.ci_high)
                    row.append(f"{mean} [{_show(lo, unit, 1)}, {_show(hi, unit, 1)}]")
            lines.append(f"| {pol} | {len(cells)} | " + " | ".join(row) + " |")
        return "\n".join(lines) + f"\n\n*Mean over the maps [{level:.0%} t interval over the maps].*\n"

    def to_json(self) -> dict[str, Any]:
        return {
            "episodes": self.episodes,
            "seed": self.seed,
            "cells": [asdict(c) for c in self.cells],
            "means": {p: {k: self.mean(p, k) for k in FIGURES} for p in self.policies},
        }

    @classmethod
    def read(cls, out_dir: Path) -> Table:
        """The table :meth:`write` wrote as out_dir/table.json."""
        js = json.loads((out_dir / "table.json").read_text())
        return cls(cells=[Cell(**c) for c in js["cells"]], episodes=js["episodes"], seed=js["seed"])

    def write(self, out_dir: Path) -> tuple[Path, Path]:
        """table.md and table.json in ``out_dir``; returns their paths."""
        out_dir.mkdir(parents=True, exist_ok=True)
        md, js = out_dir / "table.md", out_dir / "table.json"
        md.write_text(self.markdown())
        js.write_text(json.dumps(self.to_json(), indent=2) + "\n")
        return md, js


def _show(v: float | None, unit: str, pct_digits: int = 0) -> str:
    if v is None or not math.isfinite(v):
        return fmt(None, "")
    if unit == "%":
        return f"{100.0 * v:.{pct_digits}f} %"
    return f"{v:.2f}"


def evaluate_table(
    env: str,
    policies: Mapping[str, Policy],
    scenarios: Sequence[str | Path],
    episodes: int,
    seed: int,
    *,
    count: int | None = None,
    progress: bool = False,
    on_cell: Callable[[Cell, Evaluation], None] | None = None,
) -> Table:
    """Fly every policy (name -> policy object or 'scripted') on every scenario, ``episodes`` episodes
    with seeds seed, seed + 1, ...; ``on_cell(cell, evaluation)`` is called after each cell."""
    table = Table(episodes=episodes, seed=seed)
    for name, pol in policies.items():
        for scn in scenarios:
            ev = evaluate(env, scn, pol, episodes, seed, count=count, progress=progress, policy_name=name)
            c = cell_of(name, ev)
            table.cells.append(c)
            if on_cell is not None:
                on_cell(c, ev)
    return table
