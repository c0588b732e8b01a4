"""The comparison study's report.md: every table, figure and the generated summary in one document.

The tables come from :mod:`experiments.report.tables`, the figures from
:mod:`experiments.report.figures`, the raw CSV / JSON from :mod:`experiments.report.raw`, all
over the results :mod:`experiments.report.loading` reads.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from experiments.report.figures import figures
from experiments.report.loading import StudyData, column_label
from experiments.report.raw import write_raw
from experiments.report.tables import (
    P2D_MAP_TABLES,
    c3d_checkpoint_table,
    c3d_table5,
    c3d_table6,
    p2d_map_table,
    p2d_uav_table,
    rankings,
    stats_section,
    table7,
)
from experiments.study import StudyPreset, StudyRun, Unit

# --- the report ---------------------------------------------------------------------------------------

_ROOT = Path(__file__).resolve().parents[2]


def _shown(path: Any) -> str:
    """A path as the report shows it: relative to the repository when inside it (the report is shareable)."""
    p = Path(str(path))
    try:
        return str(p.resolve().relative_to(_ROOT))
    except ValueError:
        return str(p)


def build_report(
    out: Path, preset: StudyPreset, units: list[Unit], run: StudyRun | None = None, reuse: Path | None = None
) -> Path:
    """Write ``out/report.md``, ``out/figures/*.png`` and ``out/raw/*``; returns the report's path."""
    data = StudyData(out, preset, units)
    fig_dir = out / "figures"
    figs = figures(data, fig_dir)
    tables: dict[str, list[dict[str, Any]]] = {}
    n_eval = sum(u.kind == "eval" for u in units)
    base_txt = f" and the {', '.join(preset.baselines)} baseline" if preset.baselines else ""
    lines = [
        f"# Comparison study `{preset.name}`: {', '.join(a.upper() for a in preset.algos)}{base_txt} in "
        + " and ".join(e for e, part in (("P2D", preset.p2d), ("Course3D", preset.course3d)) if part is not None),
        "",
        f"{preset.description}" if preset.description else "",
        "",
        f"Preset `{_shown(preset.source)}`; algorithms {', '.join(a.upper() for a in preset.algos)}; "
        f"{preset.seeds} seed(s); "
        f"{len(data.cells)} of {n_eval} evaluation cells and {len(data.trains)} of {len(units) - n_eval} "
        "training runs done"
        + (
            f"; this run: {run.ran} ran, {run.skipped} skipped (done before), {len(run.failed)} failed, "
            f"{run.wall_s:.0f} s"
            if run
            else ""
        )
        + (
            f". Policies reused from `{_shown(reuse)}` (no training: the spread over seeds is evaluation noise only)"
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
        *_baseline_text(data),
        *_training_text(data),
        "## Summary",
        "",
        "Generated from the tables below: which algorithm leads on each metric, and whether the paper's ranking holds "
        "(Kendall tau between our order and the paper's over the algorithms run; holds: same leader and tau >= 0.6)."
        + (
            " The baselines are not ranked and are left out of Kendall tau (the paper has no such column): each "
            "line says where they would place among the trained algorithms."
            if data.baselines
            else ""
        ),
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
        "numbers relate to its Table 5); reward std = std over seeds of the final evaluation return. The baselines "
        "need no training and have no row.",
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
        "freedom); every metric and cell is in raw/summary.csv. The baselines are summarised like one more "
        "algorithm (their spread over seeds is the episodes' start jitter alone: they have no training).",
        "",
    ]
    lines += stats_section(data)
    raw_paths = write_raw(data, out / "raw", tables, {"trained_on": data.training_origins()})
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


def _baseline_text(data: StudyData) -> list[str]:
    """The paragraph on the baselines' columns (none without baselines)."""
    if not data.baselines:
        return []
    envs = [e for e, part in (("p2d", data.preset.p2d), ("course3d", data.preset.course3d)) if part is not None]
    names = ", ".join(f"**{column_label(b, e)}**" for b in data.baselines for e in envs)
    return [
        f"Baseline columns ({names}): the non-learned pilot, flown in every evaluation cell the algorithms fly (same "
        "maps, swarm sizes, episodes and seeds) by `experiments.evaluation.evaluate(..., \"scripted\")`: in P2D the "
        "A* path with reactive avoidance of the other UAVs (flightsim/envs/p2d_pilot.py), in Course3D checkpoint "
        "guidance with avoidance from the rays (flightsim/avoidance.py). The paper has no such column (its value "
        "reads '–'); the baselines are excluded from the rankings and from Kendall tau against the paper, and have no "
        "training (Table 7).",
        "",
    ]


def _training_text(data: StudyData) -> list[str]:
    """Where the policies were trained, from each training's run.json or the shipped sidecars."""
    origins = data.training_origins()
    if not origins:
        return []
    lines = ["Where the policies were trained (from the run metadata and sidecars of the policies flown):", ""]
    for env, title in (("p2d", "P2D"), ("course3d", "Course3D")):
        per = origins.get(env)
        if not per:
            continue
        groups: dict[tuple[str, ...], list[str]] = {}
        for algo in data.algos:
            if algo in per:
                groups.setdefault(tuple(per[algo]), []).append(algo.upper())
        parts = [f"{', '.join(a)} on {'; '.join(w)}" for w, a in groups.items()]
        flown = ""
        if env == "p2d" and data.preset.p2d is not None:
            p = data.preset.p2d
            cells = p.cells()
            flown = (
                f"; every policy flies maps {', '.join(str(m) for m in sorted({m for m, _ in cells}))} at "
                f"{', '.join(str(n) for n in sorted({n for _, n in cells}))} UAVs"
            )
            if any("procedural" in w for ws in per.values() for w in ws):
                flown += " (procedural worlds never draw the paper's ten maps: every map flown is unseen in training)"
        lines.append(f"- {title}: {'; '.join(parts)}{flown}.")
    return [*lines, ""]
