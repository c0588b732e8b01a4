"""``swarm fly``: fly a Course3D policy over MAVLink: SITL, one policy autopilot per UAV, ground station.

Process layout: the SITL runs as a subprocess (``swarm sitl``: it is the CPU-heavy part, paces
itself against the wall clock and gets its own interpreter and GIL); the policy autopilots and the
ground station share this process and one thread, each with its own UDP socket and MAVLink
identity, so the wire traffic is exactly what separate companion computers and a separate GCS
would exchange, while a ~50 us policy inference per decision does not need a process of its own on
a small machine. ``--connect`` skips the subprocess and talks to a running ``swarm sitl`` (same
ports, same --port-offset). Outputs in --out: report.md, metrics.json, flight.tlog,
trajectories.npz, top.png and side.png (the paper's Figs 8 and 9 layout).
"""

from __future__ import annotations

import argparse
import json
import math
import select
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from swarmcli.errors import RunFailed, UserError
from swarmcli.runs import new_run_dir

DEFAULT_WALL_LIMIT_S = 600.0


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "fly",
        help="fly a Course3D policy over MAVLink (SITL + policy autopilots + ground station) and report",
        description="Start the SITL (or --connect to one), one policy autopilot per UAV and the ground station; "
        "upload the course as missions, launch, sequence checkpoints, record a tlog and the trajectories, and "
        "write report.md, metrics.json and flight.tlog in --out. '--policy scripted' flies a hand-made linear "
        "guidance policy (not learned, blind to obstacles) through the same MAVLink path.",
    )
    p.add_argument("scenario", metavar="SCENARIO", help="3D scenario .toml")
    p.add_argument(
        "--policy", metavar="FILE", required=True, help="Course3D policy .onnx (sidecar beside it) or 'scripted'"
    )
    p.add_argument("--count", metavar="N", type=int, default=None, help="fly the first N UAVs (default: the fleet)")
    p.add_argument("--speedup", metavar="X", type=float, default=4.0, help="SITL real-time factor (default 4)")
    p.add_argument("--seed", metavar="S", type=int, default=None, help="seed (default: the scenario's)")
    p.add_argument("--port-offset", metavar="K", type=int, default=0, help="added to every UDP port (default 0)")
    p.add_argument("--connect", action="store_true", help="use a running 'swarm sitl' instead of starting one")
    p.add_argument("--compare-inprocess", action="store_true", help="also fly swarm evaluate's in-process path")
    p.add_argument("--max-time", metavar="S", type=float, default=None, help="episode limit per UAV, simulated s")
    p.add_argument(
        "--wall-limit", metavar="S", type=float, default=DEFAULT_WALL_LIMIT_S, help="give up after S wall seconds"
    )
    p.add_argument("--out", metavar="DIR", type=Path, default=None, help="output folder (default runs/...)")
    p.add_argument("--quiet", action="store_true", help="no live view")
    p.set_defaults(func=run)


def _load_policy(arg: str, n_rays: int) -> tuple[Any, str, bool]:
    """(policy, name, discrete) for --policy, every problem as a UserError."""
    from autopilot.policy_pilot import GuidancePolicy, course3d_spec, load_onnx_policy

    if arg == "scripted":
        return GuidancePolicy(n_rays), "scripted", False
    from policies.onnx_policy import PolicyFileError, PolicySpecError

    path = Path(arg)
    if not path.is_file():
        raise UserError(f"--policy: policy file not found: {path}")
    try:
        pol = load_onnx_policy(path)
        discrete = bool(pol.spec.get("discrete", False))
        pol.check(course3d_spec(n_rays, discrete))
    except (PolicyFileError, PolicySpecError) as exc:
        raise UserError(f"--policy: {exc}") from None
    return pol, str(pol.meta.get("algo", "policy")), discrete


def _validate(args: argparse.Namespace) -> tuple[Any, int, Any, str, bool]:
    from flightsim.scenario import ScenarioError, load_scenario

    if not args.speedup > 0 or not math.isfinite(args.speedup):
        raise UserError(f"--speedup: expected a positive number, got {args.speedup}")
    if args.max_time is not None and not args.max_time > 0:
        raise UserError(f"--max-time: expected a positive number of seconds, got {args.max_time}")
    if not 0 <= args.port_offset <= 20000:
        raise UserError(f"--port-offset: expected 0..20000, got {args.port_offset}")
    try:
        scn = load_scenario(args.scenario)
    except ScenarioError as exc:
        raise UserError(str(exc)) from None
    if scn.dim != 3:
        raise UserError(f"{args.scenario}: scenario {scn.name!r} is 2D; swarm fly flies 3D (Course3D) scenarios")
    count = scn.fleet.count if args.count is None else args.count
    if not 1 <= count <= scn.fleet.count:
        raise UserError(f"--count: expected 1..{scn.fleet.count} (the scenario's fleet.count), got {args.count}")
    n_rays = len(scn.sensors.rays.planes_deg) * scn.sensors.rays.per_plane
    policy, name, discrete = _load_policy(args.policy, n_rays)
    return scn, count, policy, name, discrete


def fly(
    scn: Any,
    count: int,
    policy: Any,
    discrete: bool,
    out: Path,
    *,
    speedup: float,
    port_offset: int,
    seed: int,
    connect: bool,
    scenario_path: Path,
    episode_limit_s: float | None,
    wall_limit_s: float,
    live: bool,
) -> tuple[Any, dict[str, Any]]:
    """Fly one episode over MAVLink; returns (GroundStation, run info). Writes out/flight.tlog."""
    from autopilot.policy_pilot import make_pilots
    from autopilot.testing import start_sitl, stop_sitl
    from flightsim.geodesy import GeodeticOrigin
    from ground_station.link import GcsLink
    from ground_station.live import LiveView
    from ground_station.sequencer import GroundStation, GroundStationConfig
    from ground_station.tlog import TlogWriter

    out.mkdir(parents=True, exist_ok=True)
    o = scn.origin
    origin = GeodeticOrigin(lat_deg=o.lat_deg, lon_deg=o.lon_deg, alt_m=o.alt_m)
    tlog = TlogWriter(out / "flight.tlog")
    link = pilots = proc = None
    info: dict[str, Any] = {"speedup": speedup, "port_offset": port_offset, "seed": seed, "connect": connect}
    try:
        try:
            link = GcsLink(port_offset, tlog=tlog)
            n_rays = len(scn.sensors.rays.planes_deg) * scn.sensors.rays.per_plane
            pilots = make_pilots(
                policy, count, port_offset, speedup, origin, scn.sensors.rays.range_m, n_rays, discrete,
                decision_hz=scn.timing.control_hz,
            )  # fmt: skip
        except OSError as exc:
            raise RunFailed(f"cannot bind the MAVLink ports (offset {port_offset}): {exc.strerror}") from None
        if not connect:
            extra = ["--speedup", f"{speedup:g}", "--seed", str(seed)]
            proc = start_sitl(scenario_path, count, port_offset, *extra)
        gs = GroundStation(scn, count, link, GroundStationConfig(speedup=speedup, episode_limit_s=episode_limit_s))
        view = LiveView() if live else None
        fds = [link.fileno()] + [p.conn.port.fileno() for p in pilots]
        t0 = time.monotonic()
        heard_by = t0 + 30.0
        shown_events = 0
        while not gs.done:
            now = time.monotonic()
            if now - t0 > wall_limit_s:
                gs.end_all("timeout")
                info["wall_limit_hit"] = True
                break
            if proc is not None and proc.poll() is not None:
                raise RunFailed(f"the SITL exited with code {proc.returncode}: {stop_sitl(proc).strip()[-300:]}")
            if now > heard_by and not any(u.heard for u in gs.uavs):
                raise RunFailed(f"no vehicle heard on udp 127.0.0.1:{14550 + port_offset} within 30 s")
            select.select(fds, [], [], 0.005)  # no busy loop: the SITL needs the CPU
            for p in pilots:
                p.poll()
            gs.poll()
            if view is not None:
                view.update(gs.rows(), gs.time_s, scn.name)
                if not view.tty:
                    for e in gs.events[shown_events:]:
                        print(e, flush=True)
                    shown_events = len(gs.events)
        if view is not None:
            view.update(gs.rows(), gs.time_s, scn.name, force=True)
        info["wall_s"] = time.monotonic() - t0
        info["pilot_decisions"] = [p.decisions for p in pilots]
        info["pilot_phases"] = [p.phase.value for p in pilots]
        info["pilot_reengagements"] = [p.reengagements for p in pilots]
        # release the fleet: pilots stop (loiter), then a few polls so the commands go out
        for p in pilots:
            p.stop()
        end = time.monotonic() + 0.2
        while time.monotonic() < end:
            gs.poll()
            time.sleep(0.01)
        return gs, info
    finally:
        for p in pilots or []:
            p.close()
        if link is not None:
            link.close()
        tlog.close()
        if proc is not None:
            stop_sitl(proc)


def run(args: argparse.Namespace) -> int:
    scn, count, policy, name, discrete = _validate(args)
    seed = scn.seed if args.seed is None else args.seed
    out = args.out if args.out is not None else new_run_dir(scn.name, f"fly-{name}", seed)
    gs, info = fly(
        scn, count, policy, discrete, out, speedup=args.speedup, port_offset=args.port_offset, seed=seed,
        connect=args.connect, scenario_path=Path(args.scenario), episode_limit_s=args.max_time,
        wall_limit_s=args.wall_limit, live=not args.quiet,
    )  # fmt: skip
    import numpy as np

    from ground_station.evaluation import EpisodeRecord, Evaluation

    trajs = gs.trajectories()
    sim = max((float(t.time_s[-1] - t.time_s[0]) for t in trajs), default=0.0)
    ev = Evaluation("course3d", scn, f"{name} (MAVLink)", [EpisodeRecord(seed, trajs, np.full(count, np.nan), sim)], [],
                    float(info.get("wall_s", 0.0)))  # fmt: skip
    inproc = None
    if args.compare_inprocess:
        from ground_station.evaluation import evaluate

        inproc = evaluate("course3d", scn, policy, 1, seed, count=count, episode_limit_s=args.max_time,
                          policy_name=f"{name} (in-process)")  # fmt: skip
    report = write_outputs(out, args, scn, ev, gs, info, inproc)
    print(summary_table(ev, inproc))
    print(f"report: {report}")
    return 0


# --- outputs -----------------------------------------------------------------------------------------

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


def _fmt(v: float | None, spec: str) -> str:
    return "–" if v is None or not math.isfinite(v) else format(v, spec)


def summary_table(ev: Any, inproc: Any | None = None) -> str:
    """Markdown table of the swarm values: MAVLink, and with inproc the in-process run and the difference."""
    a = ev.episodes[0].values()
    if inproc is None:
        lines = ["| metric | MAVLink SITL |", "|---|---|"]
        lines += [f"| {label} | {_fmt(a[k], s)} |" for k, label, s in _ROWS]
        return "\n".join(lines)
    b = inproc.episodes[0].values()
    lines = ["| metric | MAVLink SITL | in-process | SITL - in-process |", "|---|---|---|---|"]
    for k, label, s in _ROWS:
        x, y = a[k], b[k]
        d = None if x is None or y is None else x - y
        lines.append(f"| {label} | {_fmt(x, s)} | {_fmt(y, s)} | {_fmt(d, '+' + s)} |")
    return "\n".join(lines)


def write_outputs(
    out: Path, args: argparse.Namespace, scn: Any, ev: Any, gs: Any, info: dict[str, Any], inproc: Any | None
) -> Path:
    import numpy as np

    from ground_station.evaluation import episode_paths, metrics_document, trajectory_arrays
    from ground_station.plots import course3d_comparison

    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(args.scenario, out / "scenario.toml")
    doc: dict[str, Any] = {
        "mavlink": metrics_document(ev, {"policy_file": str(args.policy), "run": info, "events": gs.events}),
    }
    if inproc is not None:
        doc["inprocess"] = metrics_document(inproc, {"policy_file": str(args.policy)})
        a, b = ev.episodes[0].values(), inproc.episodes[0].values()
        doc["difference"] = {k: (None if a[k] is None or b[k] is None else a[k] - b[k]) for k in a}
    (out / "metrics.json").write_text(json.dumps(doc, indent=2, default=float) + "\n")
    arrays = trajectory_arrays(ev)
    np.savez_compressed(out / "trajectories.npz", **arrays)  # type: ignore[arg-type]
    per: dict[str, list[Any]] = {"sitl": episode_paths(arrays, 0)[0]}
    if inproc is not None:
        per["in-process"] = episode_paths(trajectory_arrays(inproc, rays=False), 0)[0]
    top, side = course3d_comparison(scn, per, out / "top.png", out / "side.png", title=f"{scn.name}: {ev.policy_name}")
    m = ev.episodes[0].metrics
    lines = [
        f"# {scn.name}: {ev.policy_name}",
        "",
        f"Policy `{args.policy}`; {ev.n_uavs} UAVs; seed {info['seed']}; SITL at {info['speedup']:g}x "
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
        "| UAV | outcome | time (s) | checkpoints | DTG (m) | TDC (m) | AV (m/s) | OHP (1/m) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for i, u in enumerate(m.uavs):
        o = "–" if u.ohp is None else f"{u.ohp:.4f}"
        lines.append(
            f"| {i + 1} | {u.outcome} | {u.completion_mark} | {len(u.checkpoint_times_s)} | {u.dtg_m:.1f} | "
            f"{u.tdc_m:.1f} | {u.av_m_s:.2f} | {o} |"
        )
    lines += [
        "",
        "'X' crashed, '∞' stuck or out of time, as in the paper. The MAVLink episode of a UAV starts when it "
        "enters OFFBOARD after its takeoff; the in-process one starts in the air at the scenario's start pose.",
        "",
        f"![top view]({top.name})",
        "",
        f"![side view]({side.name})",
        "",
        "## Events",
        "",
        *[f"* {e}" for e in gs.events],
        "",
    ]
    report = out / "report.md"
    report.write_text("\n".join(lines))
    return report


if __name__ == "__main__":  # pragma: no cover
    from swarmcli.main import main

    sys.exit(main(["fly", *sys.argv[1:]]))
