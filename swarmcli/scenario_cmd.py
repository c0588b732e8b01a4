"""``swarm scenario check|show|schema``: validate and summarise scenario files."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

import numpy as np

from flightsim.scenario import (
    Scenario,
    ScenarioError,
    coverage,
    goals,
    load_scenario,
    start_poses,
    to3,
)


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "scenario",
        help="validate and summarise scenario files",
        description="Validate and summarise scenario files (TOML).",
    )
    ssub = p.add_subparsers(dest="scenario_command", metavar="ACTION", parser_class=type(p))
    ssub.required = True

    c = ssub.add_parser(
        "check",
        help="validate one or more scenario files",
        description="Validate scenario files; prints one line per file. Exit 0 when all are valid, 2 when any is not.",
    )
    c.add_argument("files", nargs="+", metavar="FILE", help="scenario .toml files")
    c.set_defaults(func=_check)

    s = ssub.add_parser(
        "show",
        help="print a readable summary of a scenario",
        description="Print a readable summary: world size, obstacles and coverage, "
        "fleet, course, sensors, wind and timing.",
    )
    s.add_argument("file", metavar="FILE", help="scenario .toml file")
    s.add_argument("--json", action="store_true", help="print the validated scenario as JSON instead")
    s.set_defaults(func=_show)

    j = ssub.add_parser(
        "schema",
        help="print the scenario file JSON schema",
        description="Print the JSON schema of scenario files, with every key documented.",
    )
    j.add_argument("--markdown", action="store_true", help="print the reference tables of docs/scenarios.md")
    j.set_defaults(func=_schema)


def _check(args: argparse.Namespace) -> int:
    failed = 0
    for f in args.files:
        try:
            scn = load_scenario(f)
        except ScenarioError as exc:
            print(f"error: {exc}", file=sys.stderr)
            failed += 1
            continue
        obstacles = f"{len(scn.obstacles)} obstacles"
        if scn.world.grid is not None:
            obstacles += f" + {int(scn.world.grid.occupancy().sum())} occupied grid cells"
        print(
            f"ok: {f} ({scn.name}: {scn.dim}D, {scn.fleet.count} UAVs, {obstacles}, "
            f"{len(scn.course.checkpoints)} checkpoints)"
        )
    return 2 if failed else 0


def _show(args: argparse.Namespace) -> int:
    try:
        scn = load_scenario(args.file)
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(scn.model_dump_json(indent=2))
    else:
        print(summary(scn, args.file))
    return 0


def _schema(args: argparse.Namespace) -> int:
    if args.markdown:
        print(schema_markdown(), end="")
    else:
        print(json.dumps(Scenario.model_json_schema(), indent=2))
    return 0


def _type_name(ann: Any) -> str:
    text = str(ann).replace("typing.", "").replace("flightsim.scenario.", "")
    for k, v in (("<class '", ""), ("'>", ""), ("NoneType", "none"), ("Literal", "one of ")):
        text = text.replace(k, v)
    if "Annotated[" in text:
        return "array of obstacle tables"
    return text.replace("None", "none").replace(" | ", " or ")


def schema_markdown() -> str:
    """Reference tables for every table of a scenario file, generated from the models' docstrings."""
    from pydantic import BaseModel
    from pydantic_core import PydanticUndefined

    from flightsim import scenario as sc

    tables: list[tuple[str, type[BaseModel]]] = [
        ("(top level)", sc.Scenario),
        ("[origin]", sc.Origin),
        ("[world]", sc.World),
        ("[world.grid]", sc.Grid),
        ("[ground]", sc.Ground),
        ('[[obstacles]] shape = "box"', sc.Box),
        ('[[obstacles]] shape = "cylinder"', sc.Cylinder),
        ('[[obstacles]] shape = "sphere"', sc.Sphere),
        ("[fleet]", sc.Fleet),
        ("[[fleet.starts]]", sc.StartPose),
        ("[fleet.spawn]", sc.Spawn),
        ("[course]", sc.Course),
        ("[course.goal], [[course.goals]], [[course.checkpoints]]", sc.Checkpoint),
        ("[sensors.rays]", sc.Rays),
        ("[sensors.gps]", sc.Gps),
        ("[sensors.imu]", sc.Imu),
        ("[sensors.baro]", sc.Baro),
        ("[sensors.airspeed]", sc.Airspeed),
        ("[wind]", sc.Wind),
        ("[timing]", sc.Timing),
    ]
    out = []
    for title, model in tables:
        out.append(f"### `{title}`\n\n{(model.__doc__ or '').strip()}\n")
        out.append("| key | type | default | meaning |\n|---|---|---|---|")
        for key, field in model.model_fields.items():
            if field.is_required():
                default = "required"
            elif field.default_factory is not None:
                factory: Any = field.default_factory
                is_table = isinstance(factory, type) and issubclass(factory, BaseModel)
                default = "table" if is_table else f"`{factory()!r}`"
            elif field.default is PydanticUndefined:
                default = "required"
            else:
                default = f"`{field.default!r}`"
            limits = [
                f"{m.__class__.__name__.lower()} {getattr(m, m.__class__.__name__.lower())}"
                for m in field.metadata
                if m.__class__.__name__ in ("Ge", "Gt", "Le", "Lt")
            ]
            limit = f" ({', '.join(limits)})" if limits else ""
            out.append(f"| `{key}` | {_type_name(field.annotation)}{limit} | {default} | {field.description or ''} |")
        out.append("")
    return "\n".join(out)


def _fmt_vec(v: Any) -> str:
    return "[" + ", ".join(f"{x:g}" for x in v) + "]"


def course_length_m(scn: Scenario) -> float:
    """Length of the polyline from the fleet's mean start through the checkpoints to the first goal, metres."""
    starts = np.array([to3(p.pos_ned_m) for p in start_poses(scn)])
    pts = [starts.mean(axis=0)] + [to3(c.pos_ned_m) for c in scn.course.checkpoints] + [to3(goals(scn)[0].pos_ned_m)]
    return float(sum(np.linalg.norm(b - a) for a, b in zip(pts[:-1], pts[1:], strict=True)))


def summary(scn: Scenario, file: str) -> str:
    """A readable multi-line summary of a validated scenario."""
    w = scn.world
    o = scn.origin
    size = f"{w.north_m[1] - w.north_m[0]:g} m N x {w.east_m[1] - w.east_m[0]:g} m E"
    if scn.dim == 3:
        ground = f"ground at {scn.ground.alt_m:g} m" if scn.ground.enabled else "no ground"
        size += f", ceiling {w.ceiling_m:g} m, {ground}" if w.ceiling_m else f", no ceiling, {ground}"
    shapes: dict[str, int] = {}
    for ob in scn.obstacles:
        shapes[ob.shape] = shapes.get(ob.shape, 0) + 1
    parts = [f"{n} {k}" for k, n in sorted(shapes.items())]
    if w.grid is not None:
        occ = w.grid.occupancy()
        parts.append(f"grid {occ.shape[0]}x{occ.shape[1]} of {w.grid.cell_m:g} m cells, {int(occ.sum())} occupied")
    cov = coverage(scn)
    fleet = scn.fleet
    if fleet.spawn is not None:
        sp = fleet.spawn
        placement = (
            f"spawn '{sp.rule}' at {_fmt_vec(sp.center_ned_m)}, spacing {sp.spacing_m:g} m, heading {sp.heading_deg:g}°"
        )
    else:
        placement = f"{len(fleet.starts or [])} explicit starts"
    c = scn.course
    g = goals(scn)
    goal_txt = f"goal at {_fmt_vec(g[0].pos_ned_m)}" if c.goal is not None else f"{len(g)} per-UAV goals"
    radii = sorted({cp.radius_m for cp in c.checkpoints} | {gg.radius_m for gg in g})
    r = scn.sensors.rays
    s = scn.sensors
    lines = [
        f"{scn.name}: {scn.description}" if scn.description else scn.name,
        f"  file       {file}",
        f"  origin     {o.lat_deg:.6f}°N {o.lon_deg:.6f}°E, {o.alt_m:g} m; seed {scn.seed}",
        f"  world      {scn.dim}D, {size}",
        f"  obstacles  {', '.join(parts) if parts else 'none'}; footprint coverage {100 * cov:.1f}%",
        f"  fleet      {fleet.count} x {fleet.aircraft}, {placement}, {fleet.airspeed_m_s:g} m/s",
        f"  course     {len(c.checkpoints)} checkpoints + {goal_txt}; radius {', '.join(f'{x:g}' for x in radii)} m; "
        f"{course_length_m(scn) / 1000:.2f} km; timeout {c.checkpoint_timeout_s:g} s per checkpoint",
        f"  rays       {len(r.planes_deg) * r.per_plane} ({len(r.planes_deg)} planes at {_fmt_vec(r.planes_deg)}° x "
        f"{r.per_plane}, ±{r.half_angle_deg:g}°, {r.range_m:g} m)",
        f"  sensors    GPS {s.gps.rate_hz:g} Hz ±{s.gps.pos_noise_h_m:g}/{s.gps.pos_noise_v_m:g} m, "
        f"{1000 * s.gps.latency_s:g} ms late; IMU gyro {s.imu.gyro_noise_rad_s:g} rad/s, "
        f"accel {s.imu.accel_noise_m_s2:g} m/s²; baro ±{s.baro.noise_m:g} m; airspeed ±{s.airspeed.noise_m_s:g} m/s",
        f"  wind       mean {_fmt_vec(scn.wind.mean_ned_m_s)} m/s NED "
        f"({math.hypot(*scn.wind.mean_ned_m_s[:2]):.1f} m/s horizontal), "
        f"turbulence severity {scn.wind.turbulence_severity}",
        f"  timing     physics {scn.timing.physics_hz:g} Hz, control {scn.timing.control_hz:g} Hz, "
        f"episode limit {scn.timing.episode_limit_s:g} s",
    ]
    if c.checkpoints:
        lines.append("  checkpoints:")
        for i, cp in enumerate(c.checkpoints):
            lines.append(f"    {i + 1:>3}  {_fmt_vec(cp.pos_ned_m):<28} r {cp.radius_m:g} m")
    return "\n".join(lines)
