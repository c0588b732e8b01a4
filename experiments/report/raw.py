"""The comparison study's raw output: every table and the statistics over seeds as CSV and JSON."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

from experiments.report.loading import StudyData
from experiments.report.tables import training_stats
from flightsim.formatting import fmt

# --- raw data -----------------------------------------------------------------------------------------

STAT_KEYS = (
    "completion_time_s",
    "steps",
    "ohp",
    "dtg_m",
    "tdc_m",
    "av_m_s",
    "path_over_reference",
    "completed",
    "crashed",
    "return",
)


def write_raw(
    data: StudyData,
    raw_dir: Path,
    tables: dict[str, list[dict[str, Any]]],
    extra: dict[str, Any] | None = None,
) -> dict[str, Path]:
    """raw/cells.csv (cell x episode x UAV), raw/summary.csv (over seeds, with CIs), raw/training.csv,
    raw/results.json (everything, plus each table's numbers and ``extra``)."""
    raw_dir.mkdir(parents=True, exist_ok=True)
    paths = {
        "cells": raw_dir / "cells.csv",
        "summary": raw_dir / "summary.csv",
        "training": raw_dir / "training.csv",
        "json": raw_dir / "results.json",
    }
    with paths["cells"].open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "env",
                "map",
                "size",
                "algo",
                "seed",
                "episode",
                "episode_seed",
                "uav",
                "outcome",
                "completion",
                "steps",
                "dtg_m",
                "tdc_m",
                "av_m_s",
                "ohp",
                "path_over_reference",
                "collisions",
                "return",
            ]
        )
        for c in data.cells:
            u0 = c.unit
            for k, e in enumerate(c.doc["episodes"]):
                for i, u in enumerate(e["metrics"]["uavs"]):
                    r = e["returns"][i]
                    w.writerow(
                        [
                            u0.env,
                            u0.map,
                            u0.size,
                            u0.algo,
                            u0.seed,
                            k,
                            e["seed"],
                            i + 1,
                            u["outcome"],
                            u["completion_mark"],
                            u["steps"],
                            f"{u['dtg_m']:.4f}",
                            f"{u['tdc_m']:.4f}",
                            f"{u['av_m_s']:.4f}",
                            fmt(u["ohp"], ".6f"),
                            fmt(u["path_over_reference"], ".4f"),
                            u["collisions"],
                            fmt(r, ".4f"),
                        ]
                    )
    groups = sorted({(c.unit.env, c.unit.map, c.unit.size, c.unit.algo) for c in data.cells})
    summary_rows = []
    with paths["summary"].open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["env", "map", "size", "algo", "metric", "n_seeds", "mean", "std", "ci95_low", "ci95_high"])
        for env, m, n, a in groups:
            for key in STAT_KEYS:
                s = data.over_seeds(key, env, m, n, a)
                w.writerow(
                    [
                        env,
                        m,
                        n,
                        a,
                        key,
                        s.n,
                        fmt(s.mean, ".6g"),
                        fmt(s.std, ".6g"),
                        fmt(s.ci_low, ".6g"),
                        fmt(s.ci_high, ".6g"),
                    ]
                )
                summary_rows.append(
                    {
                        "env": env,
                        "map": m,
                        "size": n,
                        "algo": a,
                        "metric": key,
                        "n": s.n,
                        "mean": s.mean,
                        "std": s.std,
                        "ci95": [s.ci_low, s.ci_high],
                    }
                )
    with paths["training"].open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["env", "algo", "size", "seed", "step", "key", "value"])
        for t in data.trains:
            for key in ("eval/return", "eval/length", "train/episode_return"):
                for step, v in t.curves.get(key, []):
                    w.writerow([t.unit.env, t.unit.algo, t.unit.size, t.unit.seed, step, key, f"{v:.6g}"])
    doc = {
        "preset": data.preset.as_dict(),
        "cells": [{"unit": c.unit.as_dict(), "summary": c.doc["summary"]} for c in data.cells],
        "training": [
            {"unit": t.unit.as_dict(), "stats": training_stats(t), "summary": t.result.get("summary")}
            for t in data.trains
        ],
        "over_seeds": summary_rows,
        "tables": tables,
        **(extra or {}),
    }
    paths["json"].write_text(json.dumps(doc, indent=1, default=float) + "\n")
    return paths
