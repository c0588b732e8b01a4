"""``swarm evaluate``: fly an exported policy (or the scripted pilot) for K episodes; write metrics and plots.

Several ``--policy`` and/or ``--scenario`` options fly every policy on every scenario (the same
seeds for each) into one sub-folder per cell, and write ``table.md`` and ``table.json`` (policies x
scenarios: UAVs at target, collision rate, path over A* for arrivals, average velocity:
:mod:`experiments.table`) in the run folder.

The environment comes from the policy's sidecar (``env``: p2d or course3d) and the scenario file;
a policy whose observation/action spec does not fit that environment is refused in one line. The
run folder holds metrics.json (per episode and UAV, and mean ± std with 95% t intervals over
episodes), metrics.csv (one row per episode and UAV), trajectories.npz (compressed), one figure per
episode (at most 3) and report.md.
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
from pathlib import Path
from typing import Any

from swarmcli.errors import RunFailed, UserError
from swarmcli.runs import new_run_dir

MAX_FIGURES = 3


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
        "scenarios: UAVs at target, collision rate, path over A* for arrivals, average velocity).",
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
            write_outputs(ev, cell_args.out, cell_args, sidecar)
            c = cell_of(labels[pol], ev)
            table.cells.append(c)
            print(f"{labels[pol]} on {ev.scenario.name}: {100 * c.at_target:.0f} % at target, "
                  f"{100 * c.collision_rate:.0f} % crashed")  # fmt: skip
    md, _ = table.write(out)
    print(f"table: {md}")
    return 0


def run_one(args: argparse.Namespace) -> int:
    ev, sidecar = _evaluate_one(args)
    algo = ev.policy_name
    out = args.out if args.out is not None else new_run_dir(ev.scenario.name, f"eval-{algo}", args.seed)
    report = write_outputs(ev, out, args, sidecar)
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
        scn = load_scenario(args.scenario)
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


def write_outputs(ev: Any, out: Path, args: argparse.Namespace, sidecar: dict[str, Any]) -> Path:
    """metrics.json, metrics.csv, trajectories.npz, figures and report.md in ``out``; returns the report."""
    import numpy as np

    from experiments.evaluation import CSV_COLUMNS, csv_rows, episode_paths, metrics_document, trajectory_arrays
    from experiments.plots import course_figure, p2d_figure

    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(args.scenario, out / "scenario.toml")
    policy_info = {k: sidecar.get(k) for k in ("algo", "env", "scenario", "run_dir", "seed", "checkpoint_step")}
    doc = metrics_document(ev, {"policy_file": str(args.policy), "policy_meta": policy_info, "seed": args.seed})
    (out / "metrics.json").write_text(json.dumps(doc, indent=2, default=float) + "\n")
    with open(out / "metrics.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        w.writerows(csv_rows(ev))
    arrays = trajectory_arrays(ev)
    np.savez_compressed(out / "trajectories.npz", **arrays)  # type: ignore[arg-type]
    figs = []
    for k in range(min(len(ev.episodes), MAX_FIGURES)):
        paths, outcomes = episode_paths(arrays, k)
        title = f"{ev.scenario.name}: {ev.policy_name}, episode {k} (seed {ev.episodes[k].seed})"
        if ev.env == "p2d":
            figs.append(p2d_figure(ev.scenario, paths, out / f"episode{k}.png", outcomes, ev.references, title))
        else:
            n = max(len(p) for p in paths)
            pos = np.stack([np.concatenate([p, np.repeat(p[-1:], n - len(p), axis=0)]) for p in paths])
            crashed = np.array([o == "crashed" for o in outcomes])
            figs.append(course_figure(ev.scenario, pos, out / f"episode{k}.png", title=title, crashed=crashed))
    report = out / "report.md"
    report.write_text(_report_md(ev, [f.name for f in figs], args))
    return report


def _report_md(ev: Any, figs: list[str], args: argparse.Namespace) -> str:
    s = ev.summary()
    lines = [
        f"# {ev.scenario.name}: {ev.policy_name} ({ev.env})",
        "",
        f"Policy `{args.policy}`; {len(ev.episodes)} episode(s), "
        f"seeds {args.seed}..{args.seed + len(ev.episodes) - 1}; "
        f"{ev.n_uavs} UAVs; {ev.wall_s:.1f} s of wall time.",
        "",
        "Over episodes (swarm means per episode; ± the sample std; 95% interval from the t distribution):",
        "",
        "| metric | mean ± std | 95% CI |",
        "|---|---|---|",
    ]
    names = {
        "completion_time_s": "completion time (s, UAVs that completed)",
        "ohp": "OHP (1/m)",
        "dtg_m": "distance to goal (m)",
        "tdc_m": "total distance covered (m)",
        "av_m_s": "average velocity (m/s)",
        "path_over_reference": "path over A* reference",
        "steps": "steps",
        "completed": "UAVs completed",
        "crashed": "UAVs crashed",
        "return": "return per UAV",
    }
    for k, label in names.items():
        v = s[k]
        ci = "–" if v.ci_low is None else f"[{v.ci_low:.3f}, {v.ci_high:.3f}]"
        lines.append(f"| {label} | {v.fmt('.3f')} | {ci} |")
    lines += ["", "## UAVs of episode 0", ""]
    m = ev.episodes[0].metrics
    lines += [
        "| UAV | outcome | time (s) | steps | DTG (m) | TDC (m) | AV (m/s) | OHP (1/m) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for i, u in enumerate(m.uavs):
        o = "–" if u.ohp is None else f"{u.ohp:.4f}"
        lines.append(
            f"| {i + 1} | {u.outcome} | {u.completion_mark} | {u.steps} | {u.dtg_m:.2f} | {u.tdc_m:.2f} | "
            f"{u.av_m_s:.3f} | {o} |"
        )
    lines += ["", "'X' crashed, '∞' stuck or out of time, as in the paper.", ""]
    for f in figs:
        lines += [f"![{f}]({f})", ""]
    return "\n".join(lines)
