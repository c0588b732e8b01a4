"""``swarm simulate``: fly a 3D scenario in flightsim with the scripted checkpoint pilot; write a run folder.

The run folder holds the scenario it flew, the trajectories (compressed), metrics.json and
metrics.csv, the course figure and report.md.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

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
    from experiments.simulation_report import write_simulation

    report = write_simulation(scn, result, out)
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
