"""The comparison study's figures: the paper's Figs 6-9 and the training curves, from the finished cells."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from experiments.paper_data import load_table
from experiments.report.loading import Cell, StudyData, column_label
from experiments.report.tables import P2D_MAP_TABLES, table7_trains

# --- figures ------------------------------------------------------------------------------------------


def _npz(cell: Cell) -> Any:
    return np.load(cell.folder / "trajectories.npz")


def figures(data: StudyData, fig_dir: Path) -> dict[str, Path | None]:
    """Figs 6-9 and the training curves (None where the study has no data for one)."""
    from experiments.evaluation import episode_paths, references
    from experiments.plots import course3d_comparison, map_bars, p2d_panels, training_curves
    from flightsim.scenario import load_scenario

    figs: dict[str, Path | None] = {"fig6": None, "fig7": None, "fig8": None, "fig9": None, "training": None}
    p, c = data.preset.p2d, data.preset.course3d
    if p is not None:
        size = p.swarm_sizes[0]
        panels: list[tuple[str, list[np.ndarray], list[str]]] = []
        refs: list[np.ndarray] = []
        scn = None
        for a in data.columns:
            cells = sorted(data.select("p2d", p.table_map, size, a), key=lambda x: x.unit.seed)
            if not cells:
                continue
            arr = _npz(cells[0])
            paths, outcomes = episode_paths(arr, 0)
            title = f"({chr(ord('a') + len(panels))}) {column_label(a, 'p2d')}"
            panels.append((title, [x[:, :2] for x in paths], outcomes))
            refs = references(arr)
            scn = scn or load_scenario(cells[0].unit.scenario_path())
        if panels and scn is not None:
            figs["fig6"] = p2d_panels(
                scn, panels, refs, fig_dir / "fig6_p2d_trajectories.png", f"P2D map {p.table_map}, {size} UAVs, seed 0"
            )
        ms = sorted(set(p.maps))
        bars, paper_bars = [], []
        for name, key, label, _, _ in P2D_MAP_TABLES:
            pt = load_table(name)
            bars.append(
                (
                    label,
                    {
                        m: {
                            a: (s.mean, s.std)
                            for a in data.columns
                            for s in [data.over_seeds(key, "p2d", m, p.map_sizes[0], a)]
                        }
                        for m in ms
                    },
                )
            )
            paper_bars.append({m: {a: pt.number(a, map=m) for a in data.algos} for m in ms})
        if data.select("p2d"):
            figs["fig7"] = map_bars(
                bars,
                data.columns,
                fig_dir / "fig7_p2d_maps.png",
                paper_bars,
                f"P2D, {p.map_sizes[0]} UAVs",
                labels={a: column_label(a, "p2d") for a in data.columns},
            )
    if c is not None:
        per_algo = {}
        for a in data.columns:
            cells = sorted(data.select("course3d", algo=a), key=lambda x: x.unit.seed)
            if cells:
                per_algo[a] = episode_paths(_npz(cells[0]), 0)[0]
        if per_algo:
            top, side = course3d_comparison(
                load_scenario(c.scenario),
                per_algo,
                fig_dir / "fig8_course3d_top.png",
                fig_dir / "fig9_course3d_side.png",
                "Course3D",
                labels={a: column_label(a, "course3d") for a in per_algo},
            )
            figs["fig8"], figs["fig9"] = top, side
    panels_t = []
    for env in ("p2d", "course3d"):
        trains = table7_trains(data, env)
        if trains:
            curves: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
            for t in trains:
                ret = t.curves.get("eval/return", [])
                if ret:
                    curves.setdefault(t.unit.algo, []).append(
                        (np.array([s for s, _ in ret]), np.array([v for _, v in ret]))
                    )
            if curves:
                if any(t.unit.procedural for t in trains):
                    fixed = sorted({t.unit.size for t in trains if t.unit.size})
                    where = "procedural worlds" + (f"; MADDPG {', '.join(map(str, fixed))} UAVs" if fixed else "")
                else:
                    where = f"{trains[0].unit.size} UAVs"
                panels_t.append((f"{env} ({where})", curves))
    if panels_t:
        figs["training"] = training_curves(panels_t, fig_dir / "training_curves.png")
    return figs
