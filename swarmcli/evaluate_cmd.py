"""``swarm evaluate``: fly an exported policy (or the scripted pilot) for K episodes; write metrics and plots.

Several ``--policy`` and/or ``--scenario`` options fly every policy on every scenario (the same
seeds for each) into one sub-folder per cell, and write ``table.md`` and ``table.json`` (policies x
scenarios: UAVs at target, collision rate, path over A* for arrivals, average velocity:
:mod:`experiments.table`) in the run folder; one policy on one scenario writes them too, as a table of
one cell, so scripts read every evaluation the same way.

The environment comes from the policy's sidecar (``env``: p2d or course3d) and the scenario file;
a policy whose observation/action spec does not fit that environment is refused in one line. The
run folder holds metrics.json (per episode and UAV, and mean ± std with 95% t intervals over
episodes), metrics.csv (one row per episode and UAV), trajectories.npz (compressed), one figure per
episode (at most 3) and report.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from swarmcli.errors import RunFailed, UserError
from swarmcli.runs import new_run_dir


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "evaluate",
        help="evaluate an exported policy (ONNX + sidecar) or the scripted pilot and write metrics and plots",
        description="Fly a policy exported by 'swarm export' for K episodes (seeds S, S+1, ...) in the environment "
        "its sidecar names (p2d or course3d) on the scenario given, and write the paper's metrics (OHP, "
        "completion time with 'X' crashed and '∞' stuck, DTG, TDC, AV, per-checkpoint times and distances, "
        "path over the A* reference), the trajectories and plots. '--policy scripted' flies the non-learned "
        "baseline: on a Course3D scenario checkpoint guidance with reactive avoidance from the same 15 rays, on a "
        "P2D map the A* pilot with reactive avoidance of the other UAVs (and the speed action). Several --policy "
        "and --scenario options fly every policy on every scenario and add table.md / table.json (policies x "
        "scenarios: UAVs at target, collision rate, path over A* for arrivals, average velocity; one cell for one "
        "policy on one scenario).",
    )
    p.add_argument(
        "--policy",
        metavar="FILE",
        required=True,
        action="append",
        help="policy .onnx (its .onnx.json beside it), or 'scripted'; repeat for several",
    )
    p.add_argument(
        "--scenario",
        metavar="FILE",
        required=True,
        action="append",
        help="scenario .toml (2D for p2d, 3D for course3d); repeat for several",
    )
    p.add_argument("--episodes", metavar="K", type=int, default=1, help="episodes to fly (default 1)")
    p.add_argument("--seed", metavar="S", type=int, default=0, help="seed of the first episode (default 0)")
    p.add_argument("--count", metavar="N", type=int, default=None, help="fly only the first N UAVs of the fleet")
    p.add_argument(
        "--max-time",
        metavar="S",
        type=float,
        default=None,
        help="episode limit in simulated seconds (default: the scenario's)",
    )
    p.add_argument(
        "--out",
        metavar="DIR",
        type=Path,
        default=None,
        help="run folder (default runs/<scenario>__eval-<algo>__<seed>__<time>/)",
    )
    p.add_argument(
        "--scenario-set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="override an entry of every scenario before it is flown, as a dotted TOML path and a TOML value "
        "(e.g. wind.turbulence_severity=4, fleet.count=3, obstacles.0.radius_m=20); repeat for several",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _load(args: argparse.Namespace, scn: Any) -> tuple[str, Any, str, dict[str, Any]]:
    """(env, policy, algo, sidecar) from --policy (one file), with every problem as a UserError."""
    if args.policy == "scripted":
        # the scripted baseline of the scenario's environment: 2D maps are P2D
        return ("p2d" if scn.dim == 2 else "course3d"), "scripted", "scripted", {}
    from deploy.onnx_policy import PolicyFileError, load_policy

    path = Path(args.policy)
    if not path.is_file():
        raise UserError(f"--policy: policy file not found: {path}")
    try:
        policy = load_policy(path)
    except PolicyFileError as exc:
        raise UserError(f"--policy: {exc}") from None
    env = str(policy.meta.get("env", ""))
    if env not in ("p2d", "course3d"):
        raise UserError(f"--policy: {path} was trained on {env!r}; swarm evaluate flies p2d and course3d policies")
    return env, policy, str(policy.meta.get("algo", "policy")), dict(policy.meta)


def run(args: argparse.Namespace) -> int:
    policies, scenarios = list(args.policy), list(args.scenario)
    if len(policies) == 1 and len(scenarios) == 1:
        args.policy, args.scenario = policies[0], scenarios[0]
        return run_one(args)
    return run_table(args, policies, scenarios)


def run_table(args: argparse.Namespace, policies: list[str], scenarios: list[str]) -> int:
    """Every policy on every scenario: one sub-folder per cell, then table.md and table.json."""
    from experiments.evaluation_report import write_evaluation
    from experiments.table import Table, cell_of

    out = args.out if args.out is not None else new_run_dir("table", "eval", args.seed)
    table = Table(episodes=args.episodes, seed=args.seed)
    labels: dict[str, str] = {}
    for pol in policies:
        for scn_path in scenarios:
            cell_args = argparse.Namespace(**{**vars(args), "policy": pol, "scenario": scn_path})
            ev, sidecar = _evaluate_one(cell_args)
            if pol not in labels:  # the algorithm, or the file's stem when two files share one
                labels[pol] = ev.policy_name if ev.policy_name not in labels.values() else Path(pol).stem
            cell_args.out = out / f"{labels[pol]}__{Path(scn_path).stem}"
            write_evaluation(ev, cell_args.out, scn_path, pol, args.seed, sidecar, args.scenario_set)
            c = cell_of(labels[pol], ev)
            table.cells.append(c)
            midair = f" ({100 * c.uav_collision_rate:.0f} % mid-air)" if c.uav_collision_rate else ""
            print(f"{labels[pol]} on {ev.scenario.name}: {100 * c.at_target:.0f} % at target, "
                  f"{100 * c.collision_rate:.0f} % crashed{midair}")  # fmt: skip
    md, _ = table.write(out)
    print(f"table: {md}")
    return 0


def run_one(args: argparse.Namespace) -> int:
    from experiments.evaluation_report import write_evaluation

    ev, sidecar = _evaluate_one(args)
    algo = ev.policy_name
    out = args.out if args.out is not None else new_run_dir(ev.scenario.name, f"eval-{algo}", args.seed)
    report = write_evaluation(ev, out, args.scenario, args.policy, args.seed, sidecar, args.scenario_set)
    from experiments.table import Table, cell_of

    Table(cells=[cell_of(algo, ev)], episodes=args.episodes, seed=args.seed).write(out)  # as a table's one cell
    s = ev.summary()
    done = s["completed"].mean or 0.0
    print(
        f"{args.episodes} episode(s) of {algo} on {ev.scenario.name}: {done:.1f}/{ev.n_uavs} UAVs completed on "
        f"average, return {s['return'].fmt('.2f')}; {ev.wall_s:.1f} s"
    )
    print(f"report: {report}")
    return 0


def _evaluate_one(args: argparse.Namespace) -> tuple[Any, dict[str, Any]]:
    """(evaluation, sidecar) of one policy file on one scenario file (args.policy, args.scenario);
    every problem a UserError."""
    from flightsim.scenario import ScenarioError, load_scenario

    if args.episodes < 1:
        raise UserError(f"--episodes: expected a positive integer, got {args.episodes}")
    if args.seed < 0:
        raise UserError(f"--seed: expected a non-negative integer, got {args.seed}")
    if args.max_time is not None and args.max_time <= 0:
        raise UserError(f"--max-time: expected a positive number of seconds, got {args.max_time}")
    try:
        scn = load_scenario(args.scenario, args.scenario_set)
    except ScenarioError as exc:
        raise UserError(str(exc)) from None
    env, policy, algo, sidecar = _load(args, scn)
    if args.count is not None and not 1 <= args.count <= scn.fleet.count:
        raise UserError(f"--count: expected 1..{scn.fleet.count} (the scenario's fleet.count), got {args.count}")

    from experiments.evaluation import EvaluationError, SpecMismatch, evaluate

    max_steps = None
    limit_s = args.max_time
    if env == "p2d" and args.max_time is not None:
        max_steps = max(1, round(args.max_time * scn.timing.control_hz))
        limit_s = None
    try:
        ev = evaluate(
            env,
            scn,
            policy,
            args.episodes,
            args.seed,
            count=args.count,
            max_steps=max_steps,
            episode_limit_s=limit_s,
            progress=not args.quiet,
            policy_name=algo,
        )
    except SpecMismatch as exc:
        raise UserError(f"--policy {args.policy}: {exc}") from None
    except EvaluationError as exc:
        raise UserError(f"--scenario {args.scenario}: {exc}") from None
    except ValueError as exc:  # the flight model or environment refused the input
        raise RunFailed(f"{args.scenario}: {exc}") from None
    return ev, sidecar
