"""``swarm simulate``: fly a 3D scenario in flightsim with the scripted checkpoint pilot; write a run folder.

The run folder holds the scenario it flew, the trajectories (compressed), metrics.json and
metrics.csv, the course figure and report.md.
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from flightsim.formatting import fmt
from swarmcli.errors import RunFailed, UserError
from swarmcli.runs import new_run_dir

if TYPE_CHECKING:
    from flightsim.simulation import SimulationResult


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "simulate",
        help="fly a 3D scenario with the scripted checkpoint pilot and write a report",
        description="Fly a 3D scenario in the JSBSim flight model with the scripted (non-learned) checkpoint "
        "pilot: collisions, rays, sensors and wind as the scenario says. Writes a run folder with the "
        "trajectories, metrics and a report with plots, and prints the report's path.",
    )
    p.add_argument("scenario", metavar="SCENARIO", help="scenario .toml file (3D)")
    p.add_argument("--count", type=int, default=None, help="fly only the first N UAVs of the fleet")
    p.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    p.add_argument(
        "--max-time",
        type=float,
        default=None,
        metavar="S",
        help="stop after S simulated seconds (default: the scenario's episode limit)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="run folder (default: runs/<scenario>__pilot__<seed>__<time>/)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from flightsim.scenario import ScenarioError, load_scenario

    try:
        scn = load_scenario(args.scenario)
    except ScenarioError as exc:
        raise UserError(str(exc)) from None
    if scn.dim != 3:
        raise UserError(f"{args.scenario}: world.dimension: swarm simulate flies 3D scenarios, got a 2D map")
    if args.count is not None and not 1 <= args.count <= scn.fleet.count:
        raise UserError(f"--count: expected 1..{scn.fleet.count} (the scenario's fleet.count), got {args.count}")
    if args.max_time is not None and args.max_time <= 0:
        raise UserError(f"--max-time: expected a positive number of seconds, got {args.max_time}")
    seed = scn.seed if args.seed is None else args.seed
    if seed < 0:
        raise UserError(f"--seed: expected a non-negative integer, got {seed}")
    out = args.out if args.out is not None else new_run_dir(scn.name, "pilot", seed)
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(args.scenario, out / "scenario.toml")
    from flightsim.aircraft import AircraftError

    try:
        result = fly(scn, count=args.count, seed=seed, max_time_s=args.max_time, progress=not args.quiet)
    except AircraftError as exc:
        raise RunFailed(f"{args.scenario}: {exc}") from None
    report = write_outputs(scn, result, out)
    m = result.metrics
    print(
        f"{m.completed}/{len(m.uavs)} UAVs completed the course, {m.crashed} crashed; "
        f"{result.sim_time_s:.1f} s simulated in {result.wall_s:.1f} s "
        f"({result.sim_time_s / max(result.wall_s, 1e-9):.1f}x real time)"
    )
    print(f"report: {report}")
    return 0


def fly(scn: Any, count: int | None, seed: int, max_time_s: float | None, progress: bool) -> SimulationResult:
    """:func:`flightsim.simulation.simulate` with a progress bar on stderr."""
    from tqdm import tqdm

    from flightsim.simulation import simulate

    steps = int(round((scn.timing.episode_limit_s if max_time_s is None else max_time_s) * scn.timing.control_hz))
    bar = tqdm(
        total=steps, disable=not progress, unit="step", desc=f"simulate {scn.name}", file=sys.stderr, mininterval=1.0
    )

    def on_step(step: int, total: int, done: int, crashed: int) -> None:
        bar.update(1)
        bar.set_postfix(done=done, crashed=crashed, refresh=False)

    try:
        return simulate(scn, count=count, seed=seed, max_time_s=max_time_s, on_step=on_step)
    finally:
        bar.close()


def write_outputs(scn: Any, result: SimulationResult, out: Path) -> Path:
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
    cols = ["uav", "outcome", "completion", "dtg_m", "tdc_m", "av_m_s", "ohp", "collisions", "checkpoints"]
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
        "| UAV | outcome | completion time (s) | checkpoints | DTG (m) | TDC (m) | AV (m/s) | OHP (1/m) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for i, u in enumerate(m.uavs):
        lines.append(
            f"| {i} | {u.outcome} | {u.completion_mark} | {len(u.checkpoint_times_s)} | {u.dtg_m:.1f} | "
            f"{u.tdc_m:.1f} | {u.av_m_s:.2f} | {fmt(u.ohp, '.4f')} |"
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
