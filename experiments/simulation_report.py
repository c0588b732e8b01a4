"""An in-process simulation's run folder (``swarm simulate``): trajectories.npz, metrics.json and .csv,
the course figure and report.md."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from flightsim.formatting import fmt

if TYPE_CHECKING:
    from flightsim.simulation import SimulationResult


def write_simulation(scn: Any, result: SimulationResult, out: Path) -> Path:
    """Trajectories, metrics (JSON, CSV), the course figure and report.md; returns the report's path."""
    from experiments.plots import course_figure

    a = result.arrays
    np.savez_compressed(
        out / "trajectories.npz",
        time_s=a["time_s"],
        pos_ned_m=a["pos"],
        vel_ned_m_s=a["vel"],
        euler_rad=a["euler"],
        airspeed_m_s=a["airspeed"],
        alive=a["alive"],
        ray_distance_m=a["rays"],
        next_checkpoint=a["seg"],
    )
    m = result.metrics
    (out / "metrics.json").write_text(
        json.dumps(
            {
                "scenario": scn.name,
                "seed": result.seed,
                "pilot": "scripted",
                "sim_time_s": result.sim_time_s,
                "wall_s": result.wall_s,
                "metrics": m.to_dict(),
                "events": result.events,
            },
            indent=2,
            default=float,
        )
    )
    cols = ["uav", "outcome", "completion", "dtg_m", "tdc_m", "av_m_s", "ohp", "collisions", "checkpoints", "hit"]
    with open(out / "metrics.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for i, u in enumerate(m.uavs):
            w.writerow(
                [
                    i,
                    u.outcome,
                    u.completion_mark,
                    f"{u.dtg_m:.2f}",
                    f"{u.tdc_m:.2f}",
                    f"{u.av_m_s:.3f}",
                    "" if u.ohp is None else f"{u.ohp:.5f}",
                    u.collisions,
                    len(u.checkpoint_times_s),
                    u.hit,
                ]
            )
    pos = a["pos"].transpose(1, 0, 2)  # (N, T, 3)
    crashed = ~a["alive"][-1]
    fig = course_figure(
        scn, pos, out / "course.png", title=f"{scn.name}: scripted pilot, seed {result.seed}", crashed=crashed
    )
    report = out / "report.md"
    report.write_text(_report_md(scn, result, fig.name))
    return report


def _report_md(scn: Any, result: SimulationResult, fig: str) -> str:
    m = result.metrics
    lines = [
        f"# {scn.name}: scripted checkpoint pilot",
        "",
        f"{scn.description}",
        "",
        f"Seed {result.seed}; {result.n} UAVs; {result.sim_time_s:.1f} s simulated in "
        f"{result.wall_s:.1f} s of wall time. The pilot flies straight at each checkpoint and does not "
        "avoid obstacles or other UAVs: it is the non-learned reference.",
        "",
        f"**{m.completed} of {len(m.uavs)} UAVs completed the course; {m.crashed} crashed; "
        f"collision rate {m.collision_rate:.2f} per UAV.**",
        "",
        f"![course]({fig})",
        "",
        "| UAV | outcome | completion time (s) | checkpoints | DTG (m) | TDC (m) | AV (m/s) | OHP (1/m) | hit |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for i, u in enumerate(m.uavs):
        lines.append(
            f"| {i} | {u.outcome} | {u.completion_mark} | {len(u.checkpoint_times_s)} | {u.dtg_m:.1f} | "
            f"{u.tdc_m:.1f} | {u.av_m_s:.2f} | {fmt(u.ohp, '.4f')} | {u.hit or '–'} |"
        )
    mean = m.mean
    lines.append(
        f"| mean | | {fmt(mean['completion_time_s'], '.2f')} | | {fmt(mean['dtg_m'], '.1f')} | "
        f"{fmt(mean['tdc_m'], '.1f')} | {fmt(mean['av_m_s'], '.2f')} | {fmt(mean['ohp'], '.4f')} |"
    )
    lines += [
        "",
        "Completion time: 'X' crashed, '∞' stuck or out of time, as in the paper. OHP is the paper's "
        "obstacle-hitting probability (mean inverse ray distance per step, averaged per segment, then "
        "over segments).",
        "",
        "## Per-checkpoint times (s)",
        "",
    ]
    k = max((len(u.checkpoint_times_s) for u in m.uavs), default=0)
    if k:
        lines.append("| checkpoint | " + " | ".join(f"UAV {i}" for i in range(len(m.uavs))) + " |")
        lines.append("|---" * (len(m.uavs) + 1) + "|")
        for j in range(k):
            name = "goal" if j == len(scn.course.checkpoints) else str(j + 1)
            row = [f"{u.checkpoint_times_s[j]:.1f}" if j < len(u.checkpoint_times_s) else "–" for u in m.uavs]
            lines.append(f"| {name} | " + " | ".join(row) + " |")
    lines += ["", "## Events", ""]
    for e in result.events:
        if e["kind"] != "reached":
            lines.append(f"- t = {e['time_s']:.2f} s: UAV {e['uav']} {e['kind'].replace('_', ' ')}: {e['detail']}")
    lines.append("")
    return "\n".join(lines)
