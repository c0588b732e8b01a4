"""``swarm sitl``: N JSBSim UAVs of a scenario as MAVLink 2 vehicles on UDP (PX4 SITL port layout).

Without a scenario it flies ``scenarios/empty.toml`` with one vehicle: PX4 SITL's default (``make
px4_sitl``), an empty world at PX4's default home (47.397742 N, 8.545594 E, 488 m AMSL)."""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
from pathlib import Path
from typing import Any

from swarmcli.errors import UserError


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "sitl",
        help="run a scenario's UAVs as MAVLink vehicles (MAVSDK, MAVProxy, pymavlink)",
        description="Start N JSBSim UAVs of a 3D scenario in one process, each a MAVLink 2 system "
        "(sysid i+1, compid 1) on UDP with PX4 SITL's ports: API link local 14580+i -> 14540+i, GCS link "
        "local 18570+i -> 14550. Every socket binds to loopback unless --host says otherwise. Ctrl-C stops it. "
        "See docs/sitl.md.",
    )
    p.add_argument(
        "scenario", metavar="SCENARIO", nargs="?", default=None,
        help="scenario .toml file (3D); default: scenarios/empty.toml with one vehicle (PX4 SITL's empty world at its "
        "default home, 47.397742 N 8.545594 E 488 m AMSL)",
    )  # fmt: skip
    p.add_argument(
        "--count", type=int, default=None, metavar="N",
        help="fly the first N UAVs (default: the fleet; 1 without a SCENARIO)",
    )  # fmt: skip
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--speedup", type=float, default=1.0, metavar="X", help="run X times faster than real time")
    pace.add_argument(
        "--lockstep", action="store_true", help="advance only as attached lockstep clients allow (docs/sitl.md)"
    )
    p.add_argument(
        "--wait-attach", action="store_true",
        help="with --lockstep: do not step before the first lockstep client attaches (it starts at step 0)",
    )  # fmt: skip
    p.add_argument(
        "--air-start", action="store_true",
        help="start every UAV in the air at its scenario start pose (heading, fleet airspeed), armed, in POSCTL "
        "(fixed-wing Position mode: straight and level on the start heading), instead of parked on its pad",
    )  # fmt: skip
    p.add_argument("--port-offset", type=int, default=0, metavar="K", help="add K to every UDP port")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--remote-host", default=None, help="address the links send to (default: --host)")
    p.add_argument("--control-hz", type=float, default=40.0, help="flight-controller rate, Hz (default 40)")
    p.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    p.add_argument(
        "--signing-key", metavar="FILE", type=Path, default=None,
        help="sign the GCS links (MAVLink 2 signing): FILE holds one key per line for vehicles 1, 2, ... or one "
        "for all (64 hex digits, or a passphrase: its SHA-256); unsigned commands are then refused on the GCS "
        "links. The API links stay unsigned (docs/sitl.md)",
    )  # fmt: skip
    p.add_argument(
        "--rx-per-tick", type=int, default=None, metavar="N",
        help="datagrams each link parses per control step; the oldest of the rest are dropped, counted and "
        "warned about (flood protection; default 64)",
    )  # fmt: skip
    add_param_argument(p)
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S simulated seconds")
    p.add_argument("-v", "--verbose", action="count", default=0, help="log more (-v info, -vv debug)")
    p.set_defaults(func=run)


def add_param_argument(p: argparse.ArgumentParser) -> None:
    """``--param NAME=VALUE`` (repeatable): a vehicle parameter's start value, as ``param set`` in PX4's
    startup script (shared by swarm sitl and swarm fly)."""
    p.add_argument(
        "--param", action="append", default=[], metavar="NAME=VALUE",
        help="start every vehicle with parameter NAME at VALUE (repeatable), over the airframe's defaults "
        "(autopilot/airframes/<aircraft>.toml) and the generic ones (PARAM_REQUEST_READ then answers with it)",
    )  # fmt: skip


def checked_params(scn: Any, items: list[str]) -> dict[str, float]:
    """--param items checked against the scenario airframe's parameters; UserError (one line) if bad."""
    from autopilot.params import ParamError, airframe_param_defs, parse_param_assignments, with_defaults

    try:
        values = parse_param_assignments(items)
        with_defaults(airframe_param_defs(scn.fleet.aircraft), values, "--param")
    except ParamError as exc:
        raise UserError(str(exc)) from None
    return values


class _RateLimit(logging.Filter):
    """At most 5 records per message template and 10 s (a flood of bad frames must not flood the log)."""

    def __init__(self) -> None:
        super().__init__()
        self._seen: dict[tuple[str, str], tuple[float, int]] = {}

    def filter(self, record: logging.LogRecord) -> bool:
        key = (record.name, str(record.msg))
        start, n = self._seen.get(key, (record.created, 0))
        if record.created - start > 10.0:
            start, n = record.created, 0
        self._seen[key] = (start, n + 1)
        if n == 5:
            record.msg = f"{record.msg} (more like this suppressed for 10 s)"
        return n <= 5


EMPTY_WORLD = Path(__file__).resolve().parents[1] / "scenarios" / "empty.toml"
"""The scenario of ``swarm sitl`` without one: PX4 SITL's empty world at its default home."""


def run(args: argparse.Namespace) -> int:
    from flightsim.scenario import ScenarioError, load_scenario

    if args.scenario is None:  # as `make px4_sitl`: one vehicle in an empty world at PX4's default home
        args.scenario = str(EMPTY_WORLD)
        if args.count is None:
            args.count = 1

    try:
        scn = load_scenario(args.scenario)
    except ScenarioError as exc:
        raise UserError(str(exc)) from None
    except OSError as exc:
        raise UserError(f"{args.scenario}: {exc.strerror or exc}") from None
    if scn.dim != 3:
        raise UserError(f"{args.scenario}: world.dimension: swarm sitl flies 3D scenarios, got a 2D map")
    if args.count is not None and not 1 <= args.count <= scn.fleet.count:
        raise UserError(f"--count: expected 1..{scn.fleet.count} (the scenario's fleet.count), got {args.count}")
    if args.wait_attach and not args.lockstep:
        raise UserError("--wait-attach: only with --lockstep")
    if not (math.isfinite(args.speedup) and args.speedup > 0):
        raise UserError(f"--speedup: expected a positive number, got {args.speedup}")
    if not 0 <= args.port_offset <= 40000:
        raise UserError(f"--port-offset: expected 0..40000, got {args.port_offset}")
    if args.rx_per_tick is not None and not 1 <= args.rx_per_tick <= 100000:
        raise UserError(f"--rx-per-tick: expected 1..100000, got {args.rx_per_tick}")
    ratio = scn.timing.physics_hz / args.control_hz if args.control_hz > 0 else 0.0
    if args.control_hz <= 0 or abs(ratio - round(ratio)) > 1e-9:
        raise UserError(f"--control-hz: must divide the scenario's physics_hz ({scn.timing.physics_hz:g})")
    params = checked_params(scn, args.param)
    level = logging.WARNING if args.verbose == 0 else logging.INFO if args.verbose == 1 else logging.DEBUG
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    for h in logging.getLogger().handlers:
        h.addFilter(_RateLimit())

    from autopilot.sitl import Sitl, SitlConfig, describe_mode
    from autopilot.transport import BindError

    cfg = SitlConfig(
        count=args.count, speedup=args.speedup, lockstep=args.lockstep, port_offset=args.port_offset,
        host=args.host, remote_host=args.remote_host, control_hz=args.control_hz, seed=args.seed,
        wait_attach=args.wait_attach, air_start=args.air_start, params=params,
    )  # fmt: skip
    if args.rx_per_tick is not None:
        cfg.rx_datagrams_per_tick = args.rx_per_tick
    if args.signing_key is not None:
        from autopilot.signing import SigningKeyError, load_keys

        try:
            cfg.signing_keys = load_keys(args.signing_key)
        except SigningKeyError as exc:
            raise UserError(f"--signing-key: {exc}") from None
        n = args.count if args.count is not None else scn.fleet.count
        if len(cfg.signing_keys) not in (1, n):
            raise UserError(
                f"--signing-key: {args.signing_key}: {len(cfg.signing_keys)} keys for {n} vehicles "
                "(one per vehicle, or one for all)"
            )
    try:
        sitl = Sitl(scn, cfg)
    except BindError as exc:
        host, port = exc.address
        if exc.in_use:
            raise UserError(
                f"udp {host}:{port} is already in use (another swarm sitl or PX4 SITL with --port-offset "
                f"{args.port_offset}?); stop it or choose another --port-offset"
            ) from None
        raise UserError(f"cannot bind udp {host}:{port}: {exc.strerror}") from None
    except OSError as exc:
        raise UserError(f"cannot open the UDP ports (offset {args.port_offset}): {exc.strerror or exc}") from None
    signal.signal(signal.SIGTERM, lambda *_: sitl.stop())
    print(f"swarm sitl: {scn.name}, {sitl.count} vehicles, {describe_mode(cfg)}")
    print(sitl.port_table(), flush=True)
    try:
        sitl.run(duration_s=args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        sitl.close()
    print(f"swarm sitl: stopped after {sitl.swarm.time_s:.1f} s simulated", file=sys.stderr)
    return 0
