"""``swarm fly``: fly a Course3D policy over MAVLink: SITL, one policy autopilot per UAV, ground station.

argparse and one library call: :func:`ground_station.flight.fly` flies the episode (its module
docstring describes the process layout, the lockstep time model, air and ground starts and the
checkpoint handshake); :mod:`experiments.flight_report` writes the report, beside swarm evaluate's
in-process run with ``--compare-inprocess``. Outputs in --out: report.md, metrics.json,
flight.tlog, trajectories.npz, top.png and side.png (the paper's Figs 8 and 9 layout).
``--connect`` without --realtime to a SITL that does not answer on its lockstep port (4560 + K)
stops with a one-line error that names both remedies.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from swarmcli.errors import RunFailed, UserError
from swarmcli.runs import new_run_dir
from swarmcli.sitl_cmd import add_param_argument, checked_params


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "fly",
        help="fly a Course3D policy over MAVLink (SITL + policy autopilots + ground station) and report",
        description="Start the SITL (or --connect to one), one policy autopilot per UAV and the ground station; "
        "upload the course as missions, launch, sequence checkpoints, record a tlog and the trajectories, and "
        "write report.md, metrics.json and flight.tlog in --out. '--policy scripted' flies the scripted baseline "
        "(checkpoint guidance with reactive avoidance from the same rays, the one swarm evaluate flies) through "
        "the same MAVLink path. The SITL runs in "
        "lockstep with the pilots (one decision period at a time: the flight does not depend on the machine's "
        "speed) unless --realtime; see docs/fly.md.",
    )
    p.add_argument("scenario", metavar="SCENARIO", help="3D scenario .toml")
    p.add_argument(
        "--policy", metavar="FILE", required=True, help="Course3D policy .onnx (sidecar beside it) or 'scripted'"
    )
    p.add_argument("--count", metavar="N", type=int, default=None, help="fly the first N UAVs (default: the fleet)")
    p.add_argument(
        "--speedup", metavar="X", type=float, default=4.0,
        help="at most X times real time (default 4); with --realtime: the SITL's real-time factor",
    )  # fmt: skip
    p.add_argument(
        "--realtime", action="store_true",
        help="free-running instead of lockstep: the SITL paces itself at X times real time and the pilots "
        "follow as they can (for --connect to a SITL started without --lockstep)",
    )  # fmt: skip
    p.add_argument("--seed", metavar="S", type=int, default=None, help="seed (default: the scenario's)")
    p.add_argument("--port-offset", metavar="K", type=int, default=0, help="added to every UDP port (default 0)")
    p.add_argument(
        "--gcs-port", metavar="P", type=int, default=None,
        help="bind the ground station to udp P instead of 14550+K; the vehicles still send to 14550+K, where a "
        "relay forwards to P (a radio bridge, or an impairment proxy: docs/fly.md, lossy links)",
    )  # fmt: skip
    p.add_argument(
        "--signing-key", metavar="FILE", type=Path, default=None,
        help="MAVLink 2 signing of the GCS link (the SITL started with the same key file; see swarm sitl --help)",
    )  # fmt: skip
    add_param_argument(p)
    p.add_argument(
        "--connect", action="store_true",
        help="use a running 'swarm sitl' instead of starting one: 'swarm sitl --lockstep' (a SITL without "
        "--lockstep needs --realtime; without it swarm fly stops with a one-line error)",
    )  # fmt: skip
    p.add_argument(
        "--compare-inprocess", action="store_true",
        help="also fly swarm evaluate's in-process path (same policy, scenario, count and seed) and print both "
        "metric sets and their differences; implies --air-start unless --ground-start: the comparison then "
        "measures the MAVLink / estimation / control path, not the takeoff",
    )  # fmt: skip
    p.add_argument(
        "--air-start", action="store_true",
        help="start the UAVs in the air at their scenario start poses (swarm sitl --air-start: armed, POSCTL); "
        "every pilot takes over at time 0, so every episode starts at its start pose at once, as in-process "
        "(default with --compare-inprocess)",
    )  # fmt: skip
    p.add_argument(
        "--ground-start", action="store_true",
        help="take off from the pads (arm, NAV_TAKEOFF, climb, loiter, then OFFBOARD), as PX4 users fly: the "
        "default without --compare-inprocess; with it, keeps the takeoff in the comparison",
    )  # fmt: skip
    p.add_argument("--max-time", metavar="S", type=float, default=None, help="episode limit per UAV, simulated s")
    p.add_argument(
        "--wall-limit", metavar="S", type=float, default=None,
        help="give up after S wall seconds (default: ground_station.flight.DEFAULT_WALL_LIMIT_S, 600)"
    )
    p.add_argument("--out", metavar="DIR", type=Path, default=None, help="output folder (default runs/...)")
    p.add_argument(
        "--kill-pilot", metavar="I:T", default=None,
        help="fault injection: close UAV I's policy autopilot (1-based) T simulated s into its episode, as if "
        "its process died (the vehicle's offboard-loss failsafe takes over)",
    )  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no live view")
    p.set_defaults(func=run)


def _load_policy(arg: str, scn: Any) -> tuple[Any, str, bool]:
    """(policy, name, discrete) for --policy, every problem as a UserError."""
    from autopilot.policy_pilot import course3d_spec, load_onnx_policy
    from flightsim.policy_io import traffic_slots_of

    if arg == "scripted":
        from flightsim.avoidance import AvoidancePilot

        return AvoidancePilot.for_scenario(scn), "scripted", False
    n_rays = len(scn.sensors.rays.planes_deg) * scn.sensors.rays.per_plane
    from deploy.onnx_policy import PolicyFileError, PolicySpecError

    path = Path(arg)
    if not path.is_file():
        raise UserError(f"--policy: policy file not found: {path}")
    try:
        pol = load_onnx_policy(path)
        discrete = bool(pol.spec.get("discrete", False))
        pol.check(course3d_spec(n_rays, discrete, traffic_slots_of(pol.spec.get("obs_names") or ())))
    except (PolicyFileError, PolicySpecError) as exc:
        raise UserError(f"--policy: {exc}") from None
    return pol, str(pol.meta.get("algo", "policy")), discrete


def _parse_kill(text: str | None, count: int) -> tuple[int, float] | None:
    """--kill-pilot I:T -> (UAV index 0-based, episode time s)."""
    if text is None:
        return None
    head, sep, tail = text.partition(":")
    try:
        i, t = int(head), float(tail)
    except ValueError:
        i, t = 0, math.nan
    if not sep or not 1 <= i <= count or not (math.isfinite(t) and t >= 0):
        raise UserError(f"--kill-pilot: expected I:T with I in 1..{count} and T >= 0 simulated s, got {text!r}")
    return i - 1, t


def air_start_of(args: argparse.Namespace) -> bool:
    """Whether the flight starts in the air: --air-start, or --compare-inprocess without --ground-start."""
    return bool(args.air_start or (args.compare_inprocess and not args.ground_start))


def _validate(args: argparse.Namespace) -> tuple[Any, int, Any, str, bool]:
    from flightsim.scenario import ScenarioError, load_scenario

    if not args.speedup > 0 or not math.isfinite(args.speedup):
        raise UserError(f"--speedup: expected a positive number, got {args.speedup}")
    if args.max_time is not None and not args.max_time > 0:
        raise UserError(f"--max-time: expected a positive number of seconds, got {args.max_time}")
    if not 0 <= args.port_offset <= 20000:
        raise UserError(f"--port-offset: expected 0..20000, got {args.port_offset}")
    if args.gcs_port is not None and not 1 <= args.gcs_port <= 65535:
        raise UserError(f"--gcs-port: expected 1..65535, got {args.gcs_port}")
    try:
        scn = load_scenario(args.scenario)
    except ScenarioError as exc:
        raise UserError(str(exc)) from None
    if scn.dim != 3:
        raise UserError(f"{args.scenario}: scenario {scn.name!r} is 2D; swarm fly flies 3D (Course3D) scenarios")
    count = scn.fleet.count if args.count is None else args.count
    if not 1 <= count <= scn.fleet.count:
        raise UserError(f"--count: expected 1..{scn.fleet.count} (the scenario's fleet.count), got {args.count}")
    _parse_kill(args.kill_pilot, count)
    if args.air_start and args.ground_start:
        raise UserError("--air-start and --ground-start: choose one")
    if args.signing_key is not None:
        from autopilot.signing import SigningKeyError, load_keys

        try:
            keys = load_keys(args.signing_key)
        except SigningKeyError as exc:
            raise UserError(f"--signing-key: {exc}") from None
        if len(keys) not in (1, count):
            raise UserError(f"--signing-key: {args.signing_key}: {len(keys)} keys for {count} vehicles")
    if args.param and args.connect:
        raise UserError("--param: only for a SITL swarm fly starts (with --connect: swarm sitl --param)")
    args.param_values = checked_params(scn, args.param)
    policy, name, discrete = _load_policy(args.policy, scn)
    return scn, count, policy, name, discrete


def run(args: argparse.Namespace) -> int:
    from experiments.evaluation import evaluate
    from experiments.flight_report import flight_evaluation, start_note, summary_table, write_flight_report
    from ground_station.flight import DEFAULT_WALL_LIMIT_S, FlightError, FlightSetupError, fly

    scn, count, policy, name, discrete = _validate(args)
    seed = scn.seed if args.seed is None else args.seed
    out = args.out if args.out is not None else new_run_dir(scn.name, f"fly-{name}", seed)
    try:
        result = fly(
            scn, policy, out, count=count, discrete=discrete, speedup=args.speedup, port_offset=args.port_offset,
            seed=seed, connect=args.connect, scenario_path=Path(args.scenario), episode_limit_s=args.max_time,
            wall_limit_s=DEFAULT_WALL_LIMIT_S if args.wall_limit is None else args.wall_limit,
            live=not args.quiet, lockstep=not args.realtime,
            kill=_parse_kill(args.kill_pilot, count), air_start=air_start_of(args),
            # comparing: the GS samples the rays for OHP at the decision rate, as in-process records them
            ray_hz=scn.timing.control_hz if args.compare_inprocess else None, signing_key=args.signing_key,
            gcs_port=args.gcs_port, params=args.param_values,
        )  # fmt: skip
    except FlightSetupError as exc:
        raise UserError(str(exc)) from None
    except FlightError as exc:
        raise RunFailed(str(exc)) from None
    info = result.info
    ev = flight_evaluation(scn, result.trajectories, seed, name, float(info.get("wall_s", 0.0)))
    inproc = None
    if args.compare_inprocess:
        inproc = evaluate("course3d", scn, policy, 1, seed, count=count, episode_limit_s=args.max_time,
                          policy_name=f"{name} (in-process)")  # fmt: skip
    report = write_flight_report(out, Path(args.scenario), str(args.policy), scn, ev, result.events, info, inproc)
    print(start_note(info))
    print(summary_table(ev, inproc))
    print(f"report: {report}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    from swarmcli.main import main

    sys.exit(main(["fly", *sys.argv[1:]]))
