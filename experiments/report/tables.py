"""The comparison study's tables: the paper's Tables 4-7 and A1-A7 with its numbers beside ours, the
rankings and the statistics over seeds, as Markdown lines and as rows (for the raw output).

Ours are means over seeds of per-seed values (each the mean over a cell's evaluation episodes of
the swarm mean), ± the sample std over seeds; 95% intervals use the t distribution with
(seeds - 1) degrees of freedom (:mod:`experiments.stats`). Every table cell reads
``ours (paper)``.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from experiments.paper_data import PaperTable, load_table
from experiments.report.loading import Cell, StudyData, Train, column_label
from experiments.stats import Summary, kendall_tau, mean, ranks, summarize
from flightsim.formatting import fmt

# --- formatting ------------------------------------------------------------------------------------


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
    algos = data.columns  # the baselines too (the paper has no column for them: '–')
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
    return _table(["UAV", "", *[column_label(a, "p2d") for a in algos]], rows), raw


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
        row = [f"Map {m}", fmt(cov, "g") + "%"]
        for a in data.columns:
            s = data.over_seeds(key, "p2d", m, size, a)
            pv = paper.number(a, map=m)
            row.append(_cell(s.fmt(spec), _paper(pv, None, spec)))
            raw.append({"table": paper_name, "map": m, "algo": a, "ours_mean": s.mean, "ours_std": s.std, "paper": pv})
        rows.append(row)
    return _table(["map", "coverage", *[column_label(a, "p2d") for a in data.columns]], rows), raw


# --- Course3D tables ---------------------------------------------------------------------------------


def c3d_table5(data: StudyData) -> tuple[list[str], list[dict[str, Any]]]:
    """Table 5: time to complete (UAVs that completed), OHP, average reward per UAV."""
    paper = load_table("table5")
    rows, raw = [], []
    for a in data.columns:
        row = [column_label(a, "course3d")]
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
    for a in data.columns:
        row = [column_label(a, "course3d")]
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
    for a in data.columns:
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
        for a in data.columns:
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
    for a in data.columns:
        ms = [s.mean for s in per[a]]
        tot = None if not ms or any(m is None for m in ms) else float(sum(m for m in ms if m is not None))
        row.append(_cell(fmt(tot, spec), _paper(paper.number(a, checkpoint="Total"))))
    rows.append(row)
    return _table(["checkpoint", *[column_label(a, "course3d") for a in data.columns]], rows), raw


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


def table7_trains(data: StudyData, env: str) -> list[Train]:
    """The training runs of Table 7: P2D's at train_size (or the first map size), one per algorithm
    and seed; with procedural worlds the one of every algorithm (size 0: drawn) and MADDPG's at the
    first map size."""
    p = data.preset.p2d
    sizes: tuple[int, ...] | None = None
    if env == "p2d" and p is not None:
        sizes = (0, p.map_sizes[0]) if p.train_worlds == "procedural" else (p.train_size or p.map_sizes[0],)
    return [t for t in data.trains if t.unit.env == env and (sizes is None or t.unit.size in sizes)]


def table7(data: StudyData) -> tuple[list[str], list[dict[str, Any]]]:
    paper = load_table("table7")
    rows, raw = [], []
    for env, penv in (("p2d", "p2d"), ("course3d", "u3d")):
        trains = table7_trains(data, env)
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
            row.append(_cell(fmt(sd, ".3f"), _paper(paper.number("reward_sd", env=penv, algo=a))))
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
    """The trained algorithms' values: ranked, and compared with the paper's order (Kendall tau)."""
    paper: dict[str, float | None]
    baselines: dict[str, float | None] = field(default_factory=dict)
    """Baseline label -> value: placed among ours for reference, never ranked (the paper has none)."""

    def baseline_text(self) -> str:
        """' Baseline, not ranked: scripted (A*) 12.3, would place 2nd of 3.' ('' without baselines)."""
        parts = []
        for name, v in self.baselines.items():
            if v is None or not math.isfinite(v):
                parts.append(f"{name} –")
                continue
            vals = [float(x) for x in self.ours.values() if x is not None and math.isfinite(x)]
            better = sum((x < v) if self.lower_is_better else (x > v) for x in vals)
            parts.append(f"{name} {v:.4g}, would place {better + 1} of {len(vals) + 1}")
        return f" Baseline (not ranked): {'; '.join(parts)}." if parts else ""

    def line(self) -> str:
        return self._line() + self.baseline_text()

    def _line(self) -> str:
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
    """One ranking per headline metric over the trained algorithms, against the paper's order. The
    baselines are excluded from the ranking and from Kendall tau (the paper has no such column);
    each line places them among ours for reference."""
    out: list[Ranking] = []
    p, c = data.preset.p2d, data.preset.course3d
    algos = data.algos

    def base(env: str, value: Any) -> dict[str, float | None]:
        return {column_label(b, env): value(b) for b in data.baselines}

    if p is not None:
        t4 = load_table("table4")
        oh = load_table("p2d_ohp")
        size = p.swarm_sizes[0]

        def ohp(a: str) -> float | None:
            return data.over_seeds("ohp", "p2d", p.table_map, size, a).mean

        def ttg(a: str) -> float | None:
            return data.over_seeds("completion_time_s", "p2d", p.table_map, size, a).mean

        out.append(
            Ranking(
                f"P2D OHP, {size} UAVs (Table 4)",
                True,
                {a: ohp(a) for a in algos},
                {a: _pnum(oh, "ohp_pct", table="4", algo=a) for a in algos} if size == 6 else {},
                base("p2d", ohp),
            )
        )
        out.append(
            Ranking(
                f"P2D time to goal, {size} UAVs (Table 4, mean over UAVs that arrived)",
                True,
                {a: ttg(a) for a in algos},
                {a: mean([float(r["time_s"]) for r in t4.where(algo=a)]) for a in algos} if size == 6 else {},
                base("p2d", ttg),
            )
        )
        for name, key, label, _, low in P2D_MAP_TABLES:
            pt = load_table(name)
            ms = sorted(set(p.maps))
            where = f"map {ms[0]}" if len(ms) == 1 else f"mean over maps {', '.join(map(str, ms))}"

            def over_maps(a: str, key: str = key, ms: list[int] = ms) -> float | None:
                return mean([data.over_seeds(key, "p2d", m, p.map_sizes[0], a).mean for m in ms])

            out.append(
                Ranking(
                    f"P2D {label}, {where} ({name.replace('table', 'Table ')})",
                    low,
                    {a: over_maps(a) for a in algos},
                    {a: mean([pt.number(a, map=m) for m in ms]) for a in algos},
                    base("p2d", over_maps),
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

            def c3d(a: str, key: str = key) -> float | None:
                return data.over_seeds(key, "course3d", None, None, a).mean

            out.append(
                Ranking(
                    what,
                    low,
                    {a: c3d(a) for a in algos},
                    {a: tab.number(col, algo=a) for a in algos},
                    base("course3d", c3d),
                )
            )
    return out


def stats_section(data: StudyData) -> list[str]:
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
        for a in data.columns:  # the baselines as one more algorithm
            for key in keys:
                s = data.over_seeds(key, env, m, n, a)
                ci = "–" if s.ci_low is None else f"[{s.ci_low:.4g}, {s.ci_high:.4g}]"
                rows.append([column_label(a, env), key, str(s.n), fmt(s.mean, ".4g"), fmt(s.std, ".4g"), ci])
        lines += (
            [f"### {title}", ""] + _table(["algorithm", "metric", "seeds", "mean", "std", "95% CI (t)"], rows) + [""]
        )
    return lines
