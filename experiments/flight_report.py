"""The report of a MAVLink flight (``swarm fly``): its metrics beside swarm evaluate's in-process run.

From a :class:`ground_station.flight.FlightResult`'s trajectories, events and run info (plain data:
this package does not import the ground station): report.md, metrics.json, trajectories.npz and the
top / side views.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from experiments.evaluation import EpisodeRecord, Evaluation, episode_paths, metrics_document, trajectory_arrays
from experiments.plots import course3d_comparison
from flightsim.episode import Trajectory
from flightsim.formatting import fmt

_ROWS = (
    ("completed", "UAVs completed", ".0f"),
    ("crashed", "UAVs crashed", ".0f"),
    ("completion_time_s", "completion time (s)", ".2f"),
    ("ohp", "OHP (1/m)", ".5f"),
    ("dtg_m", "distance to goal (m)", ".1f"),
    ("tdc_m", "total distance covered (m)", ".1f"),
    ("av_m_s", "average velocity (m/s)", ".2f"),
    ("duration_s", "episode duration (s)", ".1f"),
)


def _difference(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None else a - b


def relative_difference(a: float | None, b: float | None) -> float | None:
    """(a - b) / |b|: the SITL's value a relative to the in-process b (None without both, or b = 0)."""
    if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)) or b == 0:
        return None
    return (a - b) / abs(b)


def summary_table(ev: Any, inproc: Any | None = None) -> str:
    """Markdown table of the swarm values: MAVLink, and with inproc the in-process run and the
    difference, absolute and relative to the in-process value."""
    a = ev.episodes[0].values()
    if inproc is None:
        lines = ["| metric | MAVLink SITL |", "|---|---|"]
        lines += [f"| {label} | {fmt(a[k], s)} |" for k, label, s in _ROWS]
        return "\n".join(lines)
    b = inproc.episodes[0].values()
    lines = ["| metric | MAVLink SITL | in-process | SITL - in-process | relative |", "|---|---|---|---|---|"]
    for k, label, s in _ROWS:
        x, y = a[k], b[k]
        d = None if x is None or y is None else x - y
        r = relative_difference(x, y)
        rel = "–" if r is None else f"{100 * r:+.1f}%"
        lines.append(f"| {label} | {fmt(x, s)} | {fmt(y, s)} | {fmt(d, '+' + s)} | {rel} |")
    return "\n".join(lines)


def start_note(info: dict[str, Any]) -> str:
    """The report's sentence on how the MAVLink episodes started (what the comparison measures)."""
    pre = info.get("lockstep", {}).get("preflight")
    if info.get("start") == "air" and pre in ("all", None):
        when = "at time 0, all at once" if pre == "all" else "as soon as each pilot was ready (real time)"
        return (
            "Air start: every SITL UAV started in the air at its scenario start pose (position, heading, "
            f"airspeed), as in-process, and its pilot took it into OFFBOARD {when}; so the comparison measures "
            "the MAVLink / estimation / control path, not the takeoff."
        )
    if info.get("start") == "air":
        return (
            f"Air start asked, but the set-up at time 0 ended '{pre}' (a SITL not started with --air-start, or "
            "pilots not ready in time): the MAVLink episode of a UAV starts when it enters OFFBOARD."
        )
    return (
        "Ground start: the MAVLink episode of a UAV starts when it enters OFFBOARD after its takeoff; the "
        "in-process one starts in the air at the scenario's start pose."
    )


def flight_evaluation(scn: Any, trajectories: list[Trajectory], seed: int, name: str, wall_s: float) -> Evaluation:
    """A MAVLink flight's trajectories as a one-episode :class:`Evaluation` (no returns: NaN)."""
    sim = max((float(t.time_s[-1] - t.time_s[0]) for t in trajectories), default=0.0)
    rec = EpisodeRecord(seed, trajectories, np.full(len(trajectories), np.nan), sim)
    return Evaluation("course3d", scn, f"{name} (MAVLink)", [rec], [], wall_s)


def write_flight_report(
    out: Path,
    scenario_file: Path,
    policy_file: str,
    scn: Any,
    ev: Evaluation,
    events: list[str],
    info: dict[str, Any],
    inproc: Evaluation | None,
) -> Path:
    """report.md, metrics.json, trajectories.npz, top.png and side.png (the paper's Figs 8 and 9 layout)
    and a copy of the scenario in out; returns the report's path. ev: the MAVLink flight
    (:func:`flight_evaluation`); info: the flight's run info; inproc: the in-process comparison."""
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(scenario_file, out / "scenario.toml")
    doc: dict[str, Any] = {
        "mavlink": metrics_document(ev, {"policy_file": policy_file, "run": info, "events": events}),
    }
    if inproc is not None:
        doc["inprocess"] = metrics_document(inproc, {"policy_file": policy_file})
        a, b = ev.episodes[0].values(), inproc.episodes[0].values()
        doc["difference"] = {k: _difference(a[k], b[k]) for k in a}
        doc["relative_difference"] = {k: relative_difference(a[k], b[k]) for k in a}
    _write_atomic(out / "metrics.json", json.dumps(doc, indent=2, default=float) + "\n")
    arrays = trajectory_arrays(ev)
    np.savez_compressed(out / "trajectories.npz", **arrays)  # type: ignore[arg-type]
    per: dict[str, list[Any]] = {"sitl": episode_paths(arrays, 0)[0]}
    if inproc is not None:
        per["in-process"] = episode_paths(trajectory_arrays(inproc, rays=False), 0)[0]
    top, side = course3d_comparison(scn, per, out / "top.png", out / "side.png", title=f"{scn.name}: {ev.policy_name}")
    m = ev.episodes[0].metrics
    x = info["speedup"]
    lockstep = info.get("time_model") == "lockstep"
    pace = f"in lockstep with the pilots, at most {x:g}x real time" if lockstep else f"free-running at {x:g}x"
    lines = [
        f"# {scn.name}: {ev.policy_name}",
        "",
        f"Policy `{policy_file}`; {ev.n_uavs} UAVs; seed {info['seed']}; SITL {pace} "
        f"({'connected' if info['connect'] else 'started by swarm fly'}); "
        f"{info.get('wall_s', 0.0):.1f} s of wall time. "
        "Telemetry log: `flight.tlog`; all numbers: `metrics.json`.",
        "",
        "## Swarm metrics" + (" (MAVLink SITL vs swarm evaluate's in-process path)" if inproc is not None else ""),
        "",
        summary_table(ev, inproc),
        "",
        "## UAVs (MAVLink)",
        "",
        "| UAV | outcome | time (s) | checkpoints | DTG (m) | TDC (m) | AV (m/s) | OHP (1/m) | hit |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for i, u in enumerate(m.uavs):
        o = "–" if u.ohp is None else f"{u.ohp:.4f}"
        lines.append(
            f"| {i + 1} | {u.outcome} | {u.completion_mark} | {len(u.checkpoint_times_s)} | {u.dtg_m:.1f} | "
            f"{u.tdc_m:.1f} | {u.av_m_s:.2f} | {o} | {u.hit or '–'} |"
        )
    lines += [
        "",
        "'X' crashed, '∞' stuck or out of time, as in the paper. " + start_note(info),
        "",
        f"![top view]({top.name})",
        "",
        f"![side view]({side.name})",
        "",
        "## Events",
        "",
        *[f"* {e}" for e in events],
        "",
    ]
    report = out / "report.md"
    _write_atomic(report, "\n".join(lines))
    return report


def _write_atomic(path: Path, text: str) -> None:
    """Write a temp file beside path, then rename it over path: a killed run leaves the whole file or none."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


__all__ = ["flight_evaluation", "relative_difference", "start_note", "summary_table", "write_flight_report"]
