"""The comparison study's report: the paper's Tables 4-7 and A1-A7 with its numbers beside ours, Figs 6-9,
training curves, statistics over seeds and a generated summary; plus the raw CSV and JSON.

Ours are means over seeds of per-seed values (each the mean over a cell's evaluation episodes of
the swarm mean), ± the sample std over seeds; 95% intervals use the t distribution with
(seeds - 1) degrees of freedom (:mod:`ground_station.stats`). Every table cell reads
``ours (paper)``.
"""

from __future__ import annotations

import csv
import json
import math
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ground_station.paper_data import PaperTable, load_table
from ground_station.stats import Summary, kendall_tau, mean, ranks, summarize
from ground_station.study import RESULT, StudyPreset, StudyRun, Unit

PAPER_ALGO_ORDER = ("ddpg", "sac", "ppo", "trpo", "maddpg")


@dataclass
class Cell:
    """One finished evaluation cell."""

    unit: Unit
    doc: dict[str, Any]
    """Its metrics document (:func:`ground_station.evaluation.metrics_document`)."""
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


# --- formatting ------------------------------------------------------------------------------------


def _f(x: float | None, spec: str) -> str:
    return "–" if x is None or not math.isfinite(x) else format(x, spec)


def _paper(v: Any, sd: Any = None, spec: str = ".10g") -> str:
    if v is None:
        return "–"
    if isinstance(v, str):
        return v
    s = format(float(v), spec)
    return f"{s} ± {format(float(sd), spec)}" if isinstance(sd, int | float) else s


def _cell(ours: str, paper: str) -> str:
    return f"{ours} ({paper})"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(r) + " |" for r in rows]


def _pnum(t: PaperTable | None, col: str, **match: Any) -> float | None:
    return None if t is None else t.number(col, **match)


# --- P2D tables ------------------------------------------------------------------------------------


def _uav_stats(cells: list[Cell], i: int) -> tuple[Summary, Summary, str]:
    """UAV i over seeds: completion time and steps (per seed: the mean over episodes it completed),
    and the mark to show when it never completed ('X' mostly crashed, else '∞')."""
    times, steps, outcomes = [], [], []
    for c in cells:
        ct, st = [], []
        for e in c.doc["episodes"]:
            uavs = e["metrics"]["uavs"]
            if i >= len(uavs):
                continue
            u = uavs[i]
            outcomes.append(u["outcome"])
            if u["completion_time_s"] is not None:
                ct.append(u["completion_time_s"])
                st.append(u["steps"])
        times.append(mean(ct))
        steps.append(mean(st))
    common = Counter(outcomes).most_common(1)
    mark = "X" if common and common[0][0] == "crashed" else "∞"
    return summarize(times), summarize(steps), mark


def p2d_uav_table(data: StudyData, size: int, paper_name: str) -> tuple[list[str], list[dict[str, Any]]]:
    """Tables 4 (6 UAVs, paper with std), A3 (10), A4 (20): per UAV time and steps, and OHP."""
    p = data.preset.p2d
    assert p is not None
    paper = load_table(paper_name)
    ohp = load_table("p2d_ohp")
    tag = {"table4": "4", "tableA3": "A3", "tableA4": "A4"}[paper_name]
    algos = data.algos
    rows: list[list[str]] = []
    raw: list[dict[str, Any]] = []
    by_algo = {a: data.select("p2d", p.table_map, size, a) for a in algos}
    for i in range(size):
        for what, col, sdcol in (("time (s)", "time_s", "time_sd"), ("steps", "steps", "steps_sd")):
            row = [f"UAV {i + 1}" if what == "time (s)" else "", what]
            for a in algos:
                t, s, mark = _uav_stats(by_algo[a], i)
                mine = t if col == "time_s" else s
                ours = mine.fmt(".1f") if mine.mean is not None else (mark if by_algo[a] else "–")
                pr = paper.where(algo=a, uav=i + 1)
                pv = _paper(pr[0][col], pr[0].get(sdcol)) if pr else "–"
                row.append(_cell(ours, pv))
                raw.append(
                    {
                        "table": paper_name,
                        "uav": i + 1,
                        "quantity": col,
                        "algo": a,
                        "ours_mean": mine.mean,
                        "ours_std": mine.std,
                        "ours_mark": mark,
                        "paper": pr[0][col] if pr else None,
                    }
                )
            rows.append(row)
    row = ["OHP", "1/m (paper: %)"]
    for a in algos:
        s = data.over_seeds("ohp", "p2d", p.table_map, size, a)
        prow = ohp.where(table=tag, algo=a)
        row.append(_cell(s.fmt(".3f"), f"∼{prow[0]['ohp_pct']:g}%" if prow else "–"))
        raw.append(
            {
                "table": paper_name,
                "quantity": "ohp",
                "algo": a,
                "ours_mean": s.mean,
                "ours_std": s.std,
                "paper": prow[0]["ohp_pct"] if prow else None,
            }
        )
    rows.append(row)
    return _table(["UAV", "", *[a.upper() for a in algos]], rows), raw


P2D_MAP_TABLES = (
    ("tableA5", "dtg_m", "final distance to goal (m)", ".3f", True),
    ("tableA6", "tdc_m", "total distance covered (m)", ".2f", True),
    ("tableA7", "av_m_s", "average velocity (m/s)", ".3f", False),
)
"""(paper table, our metric, label, format, lower is better)."""


def p2d_map_table(data: StudyData, paper_name: str, key: str, spec: str) -> tuple[list[str], list[dict[str, Any]]]:
    """Tables A5-A7: one row per map, one column per algorithm, at the preset's first map size."""
    p = data.preset.p2d
    assert p is not None
    size = p.map_sizes[0]
    paper = load_table(paper_name)
    rows, raw = [], []
    for m in sorted(set(p.maps)):
        cov = paper.number("coverage_pct", map=m)
        row = [f"Map {m}", _f(cov, "g") + "%"]
        for a in data.algos:
            s = data.over_seeds(key, "p2d", m, size, a)
            pv = paper.number(a, map=m)
            row.append(_cell(s.fmt(spec), _paper(pv, None, spec)))
            raw.append({"table": paper_name, "map": m, "algo": a, "ours_mean": s.mean, "ours_std": s.std, "paper": pv})
        rows.append(row)
    return _table(["map", "coverage", *[a.upper() for a in data.algos]], rows), raw


# --- Course3D tables ---------------------------------------------------------------------------------


def c3d_table5(data: StudyData) -> tuple[list[str], list[dict[str, Any]]]:
    """Table 5: time to complete (UAVs that completed), OHP, average reward per UAV."""
    paper = load_table("table5")
    rows, raw = [], []
    for a in data.algos:
        row = [a.upper()]
        for key, col, sdcol, spec in (
            ("completion_time_s", "act_s", "act_sd", ".1f"),
            ("ohp", "ohp_pct", "ohp_sd", ".4f"),
            ("return", "reward", "reward_sd", ".2f"),
        ):
            s = data.over_seeds(key, "course3d", None, None, a)
            pv, psd = paper.number(col, algo=a), paper.number(sdcol, algo=a)
            row.append(_cell(s.fmt(spec), _paper(pv, psd)))
            raw.append(
                {"table": "table5", "metric": key, "algo": a, "ours_mean": s.mean, "ours_std": s.std, "paper": pv}
            )
        done = data.over_seeds("completed", "course3d", None, None, a)
        row.append(done.fmt(".2f"))
        rows.append(row)
    header = [
        "algorithm",
        "time to complete (s)",
        "OHP, 1/m (paper: %)",
        "avg. reward per UAV",
        "UAVs completed (ours)",
    ]
    return _table(header, rows), raw


def c3d_table6(data: StudyData) -> tuple[list[str], list[dict[str, Any]]]:
    """Table 6: total distance covered, distance to goal, average velocity."""
    paper = load_table("table6")
    rows, raw = [], []
    for a in data.algos:
        row = [a.upper()]
        for key, col, spec in (("tdc_m", "tdc", ".1f"), ("dtg_m", "dtg", ".1f"), ("av_m_s", "av", ".2f")):
            s = data.over_seeds(key, "course3d", None, None, a)
            pv, psd = paper.number(col, algo=a), paper.number(col + "_sd", algo=a)
            row.append(_cell(s.fmt(spec), _paper(pv, psd)))
            raw.append(
                {"table": "table6", "metric": key, "algo": a, "ours_mean": s.mean, "ours_std": s.std, "paper": pv}
            )
        rows.append(row)
    return _table(["algorithm", "total distance covered (m)", "distance to goal (m)", "avg. velocity (m/s)"], rows), raw


def _checkpoint_names(data: StudyData) -> list[str]:
    c = data.preset.course3d
    if c is None:
        return []
    from flightsim.scenario import load_scenario

    k = len(load_scenario(c.scenario).course.checkpoints)
    return [f"CP{j + 1}" for j in range(k)] + ["goal"]


def c3d_checkpoint_table(
    data: StudyData, paper_name: str, field: str, spec: str
) -> tuple[list[str], list[dict[str, Any]]]:
    """Tables A1 (time per checkpoint section) and A2 (distance per section): mean over the UAVs and
    episodes that reached each checkpoint, per seed, then over seeds; Total sums the rows."""
    paper = load_table(paper_name)
    names = _checkpoint_names(data)
    per: dict[str, list[Summary]] = {}
    for a in data.algos:
        cells = data.select("course3d", algo=a)
        per[a] = []
        for j in range(len(names)):
            seed_vals = []
            for c in cells:
                vals = [u[field][j] for e in c.doc["episodes"] for u in e["metrics"]["uavs"] if len(u[field]) > j]
                seed_vals.append(mean(vals))
            per[a].append(summarize(seed_vals))
    rows, raw = [], []
    for j, name in enumerate(names):
        row = [name]
        for a in data.algos:
            pv = paper.number(a, checkpoint=name)
            row.append(_cell(per[a][j].fmt(spec), _paper(pv)))
            raw.append(
                {
                    "table": paper_name,
                    "checkpoint": name,
                    "algo": a,
                    "ours_mean": per[a][j].mean,
                    "ours_std": per[a][j].std,
                    "paper": pv,
                }
            )
        rows.append(row)
    row = ["Total"]
    for a in data.algos:
        ms = [s.mean for s in per[a]]
        tot = None if not ms or any(m is None for m in ms) else float(sum(m for m in ms if m is not None))
        row.append(_cell(_f(tot, spec), _paper(paper.number(a, checkpoint="Total"))))
    rows.append(row)
    return _table(["checkpoint", *[a.upper() for a in data.algos]], rows), raw


# --- training (Table 7) ------------------------------------------------------------------------------


def convergence(curve: list[tuple[int, float]], frac: float = 0.9) -> tuple[int, float] | None:
    """(step, return) where the eval return first reached ``frac`` of its rise from the first
    evaluation to the best one; None without evaluations."""
    if not curve:
        return None
    r0 = curve[0][1]
    best = max(v for _, v in curve)
    target = r0 + frac * (best - r0)
    for s, v in curve:
        if v >= target - 1e-12:
            return s, v
    return curve[-1]


def training_stats(t: Train) -> dict[str, float | None]:
    """Table 7's quantities for one run: convergence episodes (estimated from the mean episode length),
    training time (h), steps to converge, reward / 10k steps (final return over steps to converge in
    10k, as the paper's figures are computed), final eval return."""
    ret = t.curves.get("eval/return", [])
    conv = convergence(ret)
    if conv is None:
        return {
            "convergence_episodes": None,
            "training_time_h": t.wall_time_s / 3600,
            "steps_to_converge": None,
            "reward_per_10k_steps": None,
            "final_return": None,
        }
    step, _ = conv
    step = max(step, 1)
    final = ret[-1][1]
    lengths = [v for s, v in t.curves.get("eval/length", []) if s <= step] or [
        v for _, v in t.curves.get("eval/length", [])
    ]
    ep = step / mean(lengths) if lengths and mean(lengths) else None  # type: ignore[operator]
    return {
        "convergence_episodes": ep,
        "training_time_h": t.wall_time_s / 3600,
        "steps_to_converge": float(step),
        "reward_per_10k_steps": final / (step / 1e4),
        "final_return": final,
    }


def _table7_trains(data: StudyData, env: str) -> list[Train]:
    p = data.preset.p2d
    size = None
    if env == "p2d" and p is not None:
        size = p.train_size or p.map_sizes[0]
    return [t for t in data.trains if t.unit.env == env and (size is None or t.unit.size == size)]


def table7(data: StudyData) -> tuple[list[str], list[dict[str, Any]]]:
    paper = load_table("table7")
    rows, raw = [], []
    for env, penv in (("p2d", "p2d"), ("course3d", "u3d")):
        trains = _table7_trains(data, env)
        if not trains and getattr(data.preset, env) is None:
            continue
        for a in data.algos:
            stats = [training_stats(t) for t in trains if t.unit.algo == a]
            row = [env, a.upper()]
            for col, spec in (
                ("convergence_episodes", ".0f"),
                ("training_time_h", ".4f"),
                ("steps_to_converge", ".0f"),
                ("reward_per_10k_steps", ".3f"),
            ):
                s = summarize([x[col] for x in stats])
                row.append(_cell(s.fmt(spec), _paper(paper.number(col, env=penv, algo=a))))
                raw.append(
                    {
                        "table": "table7",
                        "env": env,
                        "algo": a,
                        "quantity": col,
                        "ours_mean": s.mean,
                        "ours_std": s.std,
                        "paper": paper.number(col, env=penv, algo=a),
                    }
                )
            sd = summarize([x["final_return"] for x in stats]).std
            row.append(_cell(_f(sd, ".3f"), _paper(paper.number("reward_sd", env=penv, algo=a))))
            rows.append(row)
    header = [
        "env",
        "algorithm",
        "convergence episodes",
        "training time (h)",
        "steps to converge",
        "reward / 10k steps",
        "reward std (over seeds)",
    ]
    return _table(header, rows), raw


# --- summary ------------------------------------------------------------------------------------------


@dataclass
class Ranking:
    what: str
    lower_is_better: bool
    ours: dict[str, float | None]
    paper: dict[str, float | None]

    def line(self) -> str:
        mine = ranks(self.ours, self.lower_is_better)
        theirs = ranks(self.paper, self.lower_is_better)
        if not mine:
            return f"- **{self.what}**: no values of ours yet."
        vals = [float(v) for v in self.ours.values() if v is not None and math.isfinite(v)]
        if len(mine) > 1 and max(vals) - min(vals) <= 1e-9 * max(1.0, max(abs(v) for v in vals)):
            return f"- **{self.what}**: no leader: every algorithm has {vals[0]:.4g} (ours)."
        tau = kendall_tau(mine, theirs)
        verdict = ""
        if theirs and len(mine) >= 2:
            common = [a for a in theirs if a in mine]
            same_leader = bool(common) and mine[0] == common[0]
            if same_leader and tau is not None and tau >= 0.6:
                verdict = "the paper's ranking holds"
            elif same_leader:
                verdict = "the paper's leader holds, its ranking does not"
            elif tau is not None and tau >= 0.6:
                verdict = "the ranking largely holds but the leader differs"
            else:
                verdict = "the paper's ranking does not hold"
        order = " < " if self.lower_is_better else " > "
        t = "" if tau is None else f", Kendall tau {tau:+.2f}"
        paper_txt = f"; paper: {order.join(x.upper() for x in theirs)}" if theirs else ""
        return (
            f"- **{self.what}**: {mine[0].upper()} leads (ours: {order.join(x.upper() for x in mine)}{paper_txt}{t})"
            + (f": {verdict}." if verdict else ".")
        )


def rankings(data: StudyData) -> list[Ranking]:
    out: list[Ranking] = []
    p, c = data.preset.p2d, data.preset.course3d
    algos = data.algos
    if p is not None:
        t4 = load_table("table4")
        oh = load_table("p2d_ohp")
        size = p.swarm_sizes[0]
        out.append(
            Ranking(
                f"P2D OHP, {size} UAVs (Table 4)",
                True,
                {a: data.over_seeds("ohp", "p2d", p.table_map, size, a).mean for a in algos},
                {a: _pnum(oh, "ohp_pct", table="4", algo=a) for a in algos} if size == 6 else {},
            )
        )
        out.append(
            Ranking(
                f"P2D time to goal, {size} UAVs (Table 4, mean over UAVs that arrived)",
                True,
                {a: data.over_seeds("completion_time_s", "p2d", p.table_map, size, a).mean for a in algos},
                {a: mean([float(r["time_s"]) for r in t4.where(algo=a)]) for a in algos} if size == 6 else {},
            )
        )
        for name, key, label, _, low in P2D_MAP_TABLES:
            pt = load_table(name)
            ms = sorted(set(p.maps))
            where = f"map {ms[0]}" if len(ms) == 1 else f"mean over maps {', '.join(map(str, ms))}"
            out.append(
                Ranking(
                    f"P2D {label}, {where} ({name.replace('table', 'Table ')})",
                    low,
                    {a: mean([data.over_seeds(key, "p2d", m, p.map_sizes[0], a).mean for m in ms]) for a in algos},
                    {a: mean([pt.number(a, map=m) for m in ms]) for a in algos},
                )
            )
    if c is not None:
        t5, t6 = load_table("table5"), load_table("table6")
        for what, key, tab, col, low in (
            ("Course3D time to complete (Table 5)", "completion_time_s", t5, "act_s", True),
            ("Course3D OHP (Table 5)", "ohp", t5, "ohp_pct", True),
            ("Course3D average reward (Table 5)", "return", t5, "reward", False),
            ("Course3D total distance covered (Table 6)", "tdc_m", t6, "tdc", True),
            ("Course3D distance to goal (Table 6)", "dtg_m", t6, "dtg", True),
            ("Course3D average velocity (Table 6)", "av_m_s", t6, "av", False),
        ):
            out.append(
                Ranking(
                    what,
                    low,
                    {a: data.over_seeds(key, "course3d", None, None, a).mean for a in algos},
                    {a: tab.number(col, algo=a) for a in algos},
                )
            )
    return out


# --- figures ------------------------------------------------------------------------------------------


def _npz(cell: Cell) -> Any:
    return np.load(cell.folder / "trajectories.npz")


def figures(data: StudyData, fig_dir: Path) -> dict[str, Path | None]:
    """Figs 6-9 and the training curves (None where the study has no data for one)."""
    from flightsim.scenario import load_scenario
    from ground_station.evaluation import episode_paths, references
    from ground_station.plots import course3d_comparison, map_bars, p2d_panels, training_curves

    figs: dict[str, Path | None] = {"fig6": None, "fig7": None, "fig8": None, "fig9": None, "training": None}
    p, c = data.preset.p2d, data.preset.course3d
    if p is not None:
        size = p.swarm_sizes[0]
        panels: list[tuple[str, list[np.ndarray], list[str]]] = []
        refs: list[np.ndarray] = []
        scn = None
        for a in data.algos:
            cells = sorted(data.select("p2d", p.table_map, size, a), key=lambda x: x.unit.seed)
            if not cells:
                continue
            arr = _npz(cells[0])
            paths, outcomes = episode_paths(arr, 0)
            panels.append((f"({chr(ord('a') + len(panels))}) {a.upper()}", [x[:, :2] for x in paths], outcomes))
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
                            for a in data.algos
                            for s in [data.over_seeds(key, "p2d", m, p.map_sizes[0], a)]
                        }
                        for m in ms
                    },
                )
            )
            paper_bars.append({m: {a: pt.number(a, map=m) for a in data.algos} for m in ms})
        if data.select("p2d"):
            figs["fig7"] = map_bars(
                bars, data.algos, fig_dir / "fig7_p2d_maps.png", paper_bars, f"P2D, {p.map_sizes[0]} UAVs"
            )
    if c is not None:
        per_algo = {}
        for a in data.algos:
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
            )
            figs["fig8"], figs["fig9"] = top, side
    panels_t = []
    for env in ("p2d", "course3d"):
        trains = _table7_trains(data, env)
        if trains:
            curves: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
            for t in trains:
                ret = t.curves.get("eval/return", [])
                if ret:
                    curves.setdefault(t.unit.algo, []).append(
                        (np.array([s for s, _ in ret]), np.array([v for _, v in ret]))
                    )
            if curves:
                panels_t.append((f"{env} ({trains[0].unit.size} UAVs)", curves))
    if panels_t:
        figs["training"] = training_curves(panels_t, fig_dir / "training_curves.png")
    return figs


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


def write_raw(data: StudyData, raw_dir: Path, tables: dict[str, list[dict[str, Any]]]) -> dict[str, Path]:
    """raw/cells.csv (cell x episode x UAV), raw/summary.csv (over seeds, with CIs), raw/training.csv,
    raw/results.json (everything, plus each table's numbers)."""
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
                            _f(u["ohp"], ".6f"),
                            _f(u["path_over_reference"], ".4f"),
                            u["collisions"],
                            _f(r, ".4f"),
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
                        _f(s.mean, ".6g"),
                        _f(s.std, ".6g"),
                        _f(s.ci_low, ".6g"),
                        _f(s.ci_high, ".6g"),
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
    }
    paths["json"].write_text(json.dumps(doc, indent=1, default=float) + "\n")
    return paths


def _stats_section(data: StudyData) -> list[str]:
    """Mean, std and 95% CI over seeds of the headline metrics (table map / smallest swarm, Course3D)."""
    lines = []
    p = data.preset.p2d
    blocks: list[tuple[str, int | None, int | None, str]] = []
    if p is not None:
        blocks.append(("p2d", p.table_map, p.swarm_sizes[0], f"P2D map {p.table_map}, {p.swarm_sizes[0]} UAVs"))
    if data.preset.course3d is not None:
        blocks.append(("course3d", None, None, "Course3D"))
    keys = ("completion_time_s", "ohp", "dtg_m", "tdc_m", "av_m_s", "completed", "return")
    for env, m, n, title in blocks:
        rows = []
        for a in data.algos:
            for key in keys:
                s = data.over_seeds(key, env, m, n, a)
                ci = "–" if s.ci_low is None else f"[{s.ci_low:.4g}, {s.ci_high:.4g}]"
                rows.append([a.upper(), key, str(s.n), _f(s.mean, ".4g"), _f(s.std, ".4g"), ci])
        lines += (
            [f"### {title}", ""] + _table(["algorithm", "metric", "seeds", "mean", "std", "95% CI (t)"], rows) + [""]
        )
    return lines


# --- the report ---------------------------------------------------------------------------------------


def build_report(
    out: Path, preset: StudyPreset, units: list[Unit], run: StudyRun | None = None, reuse: Path | None = None
) -> Path:
    """Write ``out/report.md``, ``out/figures/*.png`` and ``out/raw/*``; returns the report's path."""
    data = StudyData(out, preset, units)
    fig_dir = out / "figures"
    figs = figures(data, fig_dir)
    tables: dict[str, list[dict[str, Any]]] = {}
    n_eval = sum(u.kind == "eval" for u in units)
    lines = [
        f"# Comparison study `{preset.name}`: {', '.join(a.upper() for a in preset.algos)} in "
        + " and ".join(e for e, part in (("P2D", preset.p2d), ("Course3D", preset.course3d)) if part is not None),
        "",
        f"{preset.description}" if preset.description else "",
        "",
        f"Preset `{preset.source}`; algorithms {', '.join(a.upper() for a in preset.algos)}; {preset.seeds} seed(s); "
        f"{len(data.cells)} of {n_eval} evaluation cells and {len(data.trains)} of {len(units) - n_eval} "
        "training runs done"
        + (
            f"; this run: {run.ran} ran, {run.skipped} skipped (done before), {len(run.failed)} failed, "
            f"{run.wall_s:.0f} s"
            if run
            else ""
        )
        + (
            f". Policies reused from `{reuse}` (no training: the spread over seeds is evaluation noise only)"
            if reuse
            else ""
        )
        + ".",
        "",
        "Every table cell reads **ours (paper)**. Ours: mean ± sample std over seeds of the per-seed value (each the "
        "mean over the cell's evaluation episodes of the swarm mean); one seed shows the mean alone, '–' no data. "
        "Units: ours are metres, seconds and m/s (P2D: 1 m cells, 0.5 m per 1 s step; Course3D: JSBSim Aerosonde at "
        "~23 m/s); the paper's are its own (\"units\"); OHP is ours in 1/m (mean inverse ray distance, the paper's "
        "definition) against the paper's percentages, so only rankings compare. 'X' crashed, '∞' stuck or out of time.",
        "",
        "## Summary",
        "",
        "Generated from the tables below: which algorithm leads on each metric, and whether the paper's ranking holds "
        "(Kendall tau between our order and the paper's over the algorithms run; holds: same leader and tau >= 0.6).",
        "",
    ]
    lines += [r.line() for r in rankings(data)]
    lines += [""]

    def fig(key: str, caption: str) -> list[str]:
        f = figs.get(key)
        if f is None:
            return [f"*{caption}: no data in this study.*", ""]
        return [f"![{caption}](figures/{f.name})", "", f"*{caption}*", ""]

    p = preset.p2d
    if p is not None:
        lines += ["## P2D (the paper's section 5.1)", ""]
        for size, name, title in ((6, "table4", "Table 4"), (10, "tableA3", "Table A3"), (20, "tableA4", "Table A4")):
            if size not in p.swarm_sizes:
                lines += [
                    f"### {title}: {size}-UAV swarm",
                    "",
                    f"*Not in this preset (swarm_sizes = {list(p.swarm_sizes)}).*",
                    "",
                ]
                continue
            md, raw = p2d_uav_table(data, size, name)
            tables[name] = raw
            lines += [
                f"### {title}: {size}-UAV swarm on map {p.table_map}",
                "",
                "Time to reach the goal (s) and steps per UAV (mean over the episodes it arrived in, then over seeds; "
                "'X' / '∞' when it never arrived: mostly crashed / stuck), and the swarm's OHP.",
                "",
                *md,
                "",
            ]
        for name, key, label, spec, _ in P2D_MAP_TABLES:
            md, raw = p2d_map_table(data, name, key, spec)
            tables[name] = raw
            lines += [f"### Table {name[5:]}: {label} per map ({p.map_sizes[0]} UAVs)", "", *md, ""]
        lines += fig(
            "fig6",
            f"Figure 6: trajectories of a {p.swarm_sizes[0]}-UAV swarm on map {p.table_map} (seed 0, episode 0) "
            "over the shaded A* references",
        )
        lines += fig(
            "fig7",
            "Figure 7: distance to goal, total distance covered and average velocity per map "
            "(bars: ours, ± std over seeds; black ticks: the paper)",
        )
    c = preset.course3d
    if c is not None:
        lines += ["## Course3D (the paper's U3D, section 5.2)", ""]
        for title, fn in (
            ("Table 5: time to complete, OHP, average reward", c3d_table5),
            ("Table 6: total distance covered, distance to goal, average velocity", c3d_table6),
        ):
            md, raw = fn(data)
            tables[title.split(":")[0].replace(" ", "").lower()] = raw
            lines += [f"### {title}", "", *md, ""]
        for name, field, spec, title in (
            ("tableA1", "checkpoint_times_s", ".1f", "Table A1: time per checkpoint section (s)"),
            ("tableA2", "checkpoint_distances_m", ".1f", "Table A2: distance flown per checkpoint section (m)"),
        ):
            md, raw = c3d_checkpoint_table(data, name, field, spec)
            tables[name] = raw
            lines += [
                f"### {title}",
                "",
                "Mean over the UAVs and episodes that reached each checkpoint; our course ends with a goal after CP14.",
                "",
                *md,
                "",
            ]
        lines += fig(
            "fig8",
            "Figure 8: top-down view of every algorithm's trajectories (seed 0), checkpoints and the reference "
            "through them",
        )
        lines += fig(
            "fig9", "Figure 9: side view of the same trajectories, checkpoints at their distance along the reference"
        )
    md, raw = table7(data)
    tables["table7"] = raw
    lines += [
        "## Training (the paper's section 5.3)",
        "",
        "### Table 7: training process",
        "",
        "From each run's log (metrics.csv): steps to converge = the first evaluation reaching 90% of the rise from the "
        "first evaluation to the best; convergence episodes = those steps over the mean evaluation episode length; "
        "reward / 10k steps = final evaluation return over the steps to converge in units of 10,000 (how the paper's "
        "numbers relate to its Table 5); reward std = std over seeds of the final evaluation return.",
        "",
        *md,
        "",
    ]
    lines += fig(
        "training", "Training curves: evaluation return per UAV, mean over seeds (line) and min-max spread (band)"
    )
    lines += [
        "## Statistics over seeds",
        "",
        "Mean, sample std and the 95% confidence interval of the mean (t distribution, seeds - 1 degrees of "
        "freedom); every metric and cell is in raw/summary.csv.",
        "",
    ]
    lines += _stats_section(data)
    raw_paths = write_raw(data, out / "raw", tables)
    lines += ["## Raw data", ""] + [f"- [{p_.relative_to(out)}]({p_.relative_to(out)})" for p_ in raw_paths.values()]
    lines += [
        "- per cell: `cells/<env>/<map>/n<N>/<algo>/seed<s>/result.json` and `trajectories.npz`; "
        "per training run: `train/.../metrics.csv`, `policy.onnx`",
        "",
    ]
    if run is not None and run.failed:
        lines += ["## Failures", ""] + [f"- `{k}`: {v}" for k, v in sorted(run.failed.items())] + [""]
    report = out / "report.md"
    report.write_text("\n".join(lines))
    return report
