"""``swarm fly``: fly a Course3D policy over MAVLink: SITL, one policy autopilot per UAV, ground station.

Process layout: the SITL runs as a subprocess (``swarm sitl``: the CPU-heavy part gets its own
interpreter and GIL); the policy autopilots and the ground station share this process and one
thread, each with its own UDP socket and MAVLink identity, so the wire traffic is exactly what
separate companion computers and a separate GCS would exchange, while a ~50 us policy inference per
decision does not need a process of its own on a small machine. ``--connect`` skips the subprocess
and talks to a running ``swarm sitl`` (same ports, same --port-offset). Outputs in --out: report.md,
metrics.json, flight.tlog, trajectories.npz, top.png and side.png (the paper's Figs 8 and 9 layout).

Time model (default: lockstep). The SITL is started with ``--lockstep --wait-attach``: it does not
step until this loop attaches as its lockstep client (docs/sitl.md), then only as far as granted.
Per decision period (1 / the scenario's timing.control_hz, 0.1 s: 4 SITL control steps at 40 Hz)
the loop grants the period's steps and waits for DONE, decoding the telemetry that arrives
meanwhile; then it reads every socket until each streaming pilot and each UAV in its episode has
the pose of the DONE time (the requested 10 Hz streams run on the 0.1 s grid in lockstep), runs
the ground station (sequencing: a reach's MISSION_SET_CURRENT goes out now) and the pilots
(decide, send SET_ATTITUDE_TARGET), and grants the next period. The SITL handles what was sent
before its next step, so the flight does not depend on the machine's speed. The pilots' and the
ground station's timers (retries, staleness, heartbeats) run on the simulated time too.
``--speedup X`` is then a cap: the loop sleeps when it is ahead of X times real time (re-based,
not caught up, when a loaded machine makes it fall behind). A pilot that dies (``--kill-pilot``)
just stops being run: the grants come from this loop, so the sim goes on and the vehicle's own
offboard-loss failsafe (COM_OF_LOSS_T, 0.5 s simulated) puts it in AUTO.LOITER.

Start (``--air-start`` / ``--ground-start``). By default the UAVs take off from their pads (arm,
NAV_TAKEOFF, climb, loiter) and each UAV's episode starts when its pilot takes it into OFFBOARD
after that, as a PX4 user flies. ``--air-start`` starts ``swarm sitl --air-start`` instead: every
UAV is in the air at its scenario start pose at time 0, armed, in POSCTL; the loop then sets the
whole flight up at step 0 before it grants the first period (the SITL answers between steps:
mission uploads, stream requests, the pilots' mission downloads), the ground station skips the
takeoff of UAVs already flying, and every pilot switches its UAV to OFFBOARD with its first decision
at time 0, so every episode starts at its start pose at the same time, as in-process. With
``--compare-inprocess`` the air start is the default (``--ground-start`` keeps the takeoff): the
comparison then measures the MAVLink / estimation / control path, not the takeoff; the ground
station then also asks the rays at the decision rate, as in-process records them (OHP samples).

Checkpoints: a reach's MISSION_SET_CURRENT is answered at once with MISSION_CURRENT (between steps);
the loop waits for it before the pilots decide, so a pilot steers to the new checkpoint in the
period of the reach, as the in-process policy does.

``--realtime``: the old free-running model, for a SITL started without --lockstep: it paces itself
at X times real time and this loop serves the sockets as data arrives (a loaded machine then delays
decisions in simulated time). ``--connect`` without --realtime to a SITL that does not answer on
its lockstep port (4560 + K) stops with a one-line error that names both remedies.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from swarmcli.errors import RunFailed, UserError
from swarmcli.runs import new_run_dir

DEFAULT_WALL_LIMIT_S = 600.0
PREFLIGHT_WALL_S = 20.0
"""Air start, lockstep: how long (wall s) the set-up at step 0 may take before the loop grants anyway."""
MISSION_CURRENT_WAIT_S = 0.5
"""Lockstep: how long (wall s) the loop waits for a vehicle's MISSION_CURRENT after MISSION_SET_CURRENT."""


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
        "--wall-limit", metavar="S", type=float, default=DEFAULT_WALL_LIMIT_S, help="give up after S wall seconds"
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

    if arg == "scripted":
        from flightsim.avoidance import AvoidancePilot

        return AvoidancePilot.for_scenario(scn), "scripted", False
    n_rays = len(scn.sensors.rays.planes_deg) * scn.sensors.rays.per_plane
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
    policy, name, discrete = _load_policy(args.policy, scn)
    return scn, count, policy, name, discrete


class _WallLimit(Exception):
    """The --wall-limit passed (the flight ends as 'timeout')."""


class _Flight:
    """What both loops share: the ground station, the pilots still alive, the live view, the checks."""

    def __init__(self, scn: Any, gs: Any, pilots: list[Any], proc: Any, port_offset: int, wall_limit_s: float,
                 live: bool, kill: tuple[int, float] | None, info: dict[str, Any]) -> None:  # fmt: skip
        from ground_station.live import LiveView

        self.scn, self.gs, self.pilots, self.proc, self.info = scn, gs, pilots, proc, info
        self.live = list(pilots)
        """The pilots still running (a killed one is closed and left out)."""
        self.port_offset = port_offset
        self.kill = kill
        self.view = LiveView() if live else None
        self.t0 = time.monotonic()
        self.wall_limit_s = wall_limit_s
        self.shown_events = 0
        self.gcs_relayed = False
        """The ground station is behind a relay (--gcs-port): its telemetry may be late or lost, not waited for."""

    def fds(self) -> list[int]:
        return [self.gs.link.fileno()] + [p.conn.port.fileno() for p in self.live]

    def prefetch(self) -> None:
        """Decode what is waiting for the ground station and the pilots; handled later."""
        self.gs.prefetch()
        for p in self.live:
            p.prefetch()

    def check(self) -> None:
        """Raise when the SITL died, nothing was heard for 30 s, or the wall limit passed."""
        from autopilot.testing import stop_sitl

        now = time.monotonic()
        if now - self.t0 > self.wall_limit_s:
            raise _WallLimit
        proc = self.proc
        if proc is not None and proc.poll() is not None:
            raise RunFailed(f"the SITL exited with code {proc.returncode}: {stop_sitl(proc).strip()[-300:]}")
        if now - self.t0 > 30.0 and not any(u.heard for u in self.gs.uavs):
            raise RunFailed(f"no vehicle heard on udp 127.0.0.1:{14550 + self.port_offset} within 30 s")

    def maybe_kill(self) -> None:
        """--kill-pilot: close that pilot (its socket too, as when its process dies) once due."""
        if self.kill is None:
            return
        i, after_s = self.kill
        u = self.gs.uavs[i]
        if u.start_s is None or u.time_s - u.start_s < after_s:
            return
        p = self.pilots[i]
        if p in self.live:
            self.live.remove(p)
            p.close()
        self.info["pilot_killed"] = {"uav": i + 1, "episode_time_s": round(u.time_s - u.start_s, 3)}
        self.kill = None
        if self.view is not None:
            print(f"UAV {i + 1}: pilot killed at t={u.time_s - u.start_s:.1f} s (--kill-pilot)", flush=True)

    def show(self, force: bool = False) -> None:
        if self.view is None:
            return
        self.view.update(self.gs.rows(), self.gs.time_s, self.scn.name, force=force)
        if not self.view.tty and not force:
            for e in self.gs.events[self.shown_events :]:
                print(e, flush=True)
            self.shown_events = len(self.gs.events)


def _has_telemetry(f: _Flight, sim_s: float) -> bool:
    """Every streaming pilot and every UAV in its episode has a pose of sim_s (the requested 10 Hz
    streams run on the 0.1 s grid in lockstep; time_boot_ms truncates to whole ms)."""
    tol_s = 0.0015
    for p in f.live:
        if p.streaming and min(p.tel.t_pos_s, p.tel.t_att_s) < sim_s - tol_s:
            return False
    return f.gcs_relayed or all(u.time_s >= sim_s - tol_s for u in f.gs.uavs if u.start_s is not None and not u.ended)


def _preflight(f: _Flight, sim_s: float) -> str:
    """Air start: set the flight up at sim_s (the attach time) without granting a step.

    The SITL answers between steps (a stream asked for sends at once, a mission transfer's replies,
    MISSION_CURRENT, a mode change's heartbeat), so the ground station's uploads, the pilots' stream
    requests and mission downloads and their takeovers (first decision, then OFFBOARD) all happen at
    sim_s. The timers of both run on sim_s, which stands still here: each request is sent once.
    Returns 'all' (every episode started at sim_s), 'parked' (a UAV is on the ground: this SITL was
    not air-started, the flight goes on as a ground start) or 'timeout' (PREFLIGHT_WALL_S passed:
    the flight goes on, the rest take over later).
    """
    from ground_station.link import M

    gs = f.gs
    end = time.monotonic() + PREFLIGHT_WALL_S
    while time.monotonic() < end:
        f.check()
        gs.receive(sim_s)
        for p in f.live:
            p.receive(sim_s)
        gs.update(sim_s)
        for p in f.live:
            p.advance(sim_s)
        if all(u.start_s is not None for u in gs.uavs):
            return "all"
        if any(u.landed_state not in (None, M.MAV_LANDED_STATE_IN_AIR) for u in gs.uavs):
            return "parked"
        select.select(f.fds(), [], [], 0.02)
    return "timeout"


def _await_mission_current(f: _Flight, sim_s: float, stats: dict[str, Any]) -> None:
    """Read the pilots' sockets until each vehicle the ground station just sent MISSION_SET_CURRENT has
    answered with MISSION_CURRENT (the SITL does so between steps), so its pilot decides on the new
    checkpoint in this period, as in-process; a safety net of MISSION_CURRENT_WAIT_S (wall)."""
    sent = f.gs.set_current_sent
    waiting = [(p, seq) for i, seq in sent.items() if (p := f.pilots[i]) in f.live and p.streaming]
    if not waiting:
        return
    end = time.monotonic() + MISSION_CURRENT_WAIT_S
    while True:
        for p in f.live:
            p.receive(sim_s)
        if all(p.tel.mission_seq == seq for p, seq in waiting):
            return
        if time.monotonic() > end:
            stats["late_mission_current"] = stats.get("late_mission_current", 0) + 1
            return
        select.select(f.fds(), [], [], 0.005)


def _fly_lockstep(f: _Flight, client: Any, decision_hz: float, speedup: float, connect: bool,
                  air_start: bool = False) -> None:  # fmt: skip
    """The lockstep loop: grant one decision period, wait for DONE, read every socket until each
    pilot has that time's telemetry, run the ground station then the pilots, pace, grant the next.
    air_start: first set the flight up at the attach time (:func:`_preflight`)."""
    port = client.addr[1]
    alive = None if f.proc is None else (lambda: f.proc.poll() is None)
    if not client.attach(5.0 if connect else 30.0, alive):
        f.check()
        if connect:
            raise UserError(
                f"--connect: no lockstep SITL answers on udp 127.0.0.1:{port}; start it with "
                "'swarm sitl --lockstep' (same --port-offset), or fly with --realtime"
            )
        raise RunFailed(f"the SITL did not answer on its lockstep port udp 127.0.0.1:{port} within 30 s")
    per = client.control_hz / decision_hz
    spp = int(round(per))
    if spp < 1 or abs(per - spp) > 1e-6:
        raise RunFailed(f"the SITL's control rate {client.control_hz:g} Hz is not a multiple of the "
                        f"scenario's decision rate {decision_hz:g} Hz")  # fmt: skip
    period_s = spp / client.control_hz
    stats = {"attach_step": client.step, "steps_per_period": spp, "late_periods": 0, "sitl_wall_s": 0.0,
             "sleep_wall_s": 0.0}  # fmt: skip
    f.info["lockstep"] = stats

    def run_granted(steps: int) -> float:
        """Grant `steps`, wait for their DONE (checking the SITL and the wall limit); the sim time, s.

        Meanwhile the telemetry of these steps is read and decoded (on the other core, while the SITL
        computes), but nothing is handled or sent: the SITL must see our messages between periods.
        """
        client.grant(steps)
        since = time.monotonic()
        fds = [client.fileno(), *f.fds()]
        while True:
            ready, _, _ = select.select(fds, [], [], 0.5)
            if client.fileno() in ready and client.poll_done():
                break
            if ready:
                f.prefetch()
            if time.monotonic() - since > 0.5:  # slow (a loaded machine) or stuck: is the SITL still there?
                f.check()
                if time.monotonic() - since > 30.0:
                    raise RunFailed(f"the SITL stopped answering on its lockstep port udp 127.0.0.1:{port}")
        stats["sitl_wall_s"] += time.monotonic() - since
        return float(client.time_s)

    sim_s = float(client.time_s)
    first = (-client.step) % spp
    if first:  # a SITL that ran before we attached (--connect): start on the decision grid
        sim_s = run_granted(first)
    gs = f.gs
    if air_start:
        t_pre = time.monotonic()
        stats["preflight"] = _preflight(f, sim_s)
        stats["preflight_wall_s"] = round(time.monotonic() - t_pre, 3)
    pace_s = time.monotonic()
    while not gs.done:
        f.check()
        sim_s = run_granted(spp)
        # every datagram the SITL sent before DONE is normally readable now; wait (briefly) if not
        end = time.monotonic() + 1.0
        while True:
            gs.receive(sim_s)
            for p in f.live:
                p.receive(sim_s)
            if _has_telemetry(f, sim_s):
                break
            if time.monotonic() > end:
                stats["late_periods"] += 1
                break
            select.select(f.fds(), [], [], 0.005)
        gs.update(sim_s)  # first: a reach's MISSION_SET_CURRENT is in before the SITL's next step
        _await_mission_current(f, sim_s, stats)  # the pilots decide on the new checkpoint, as in-process
        for p in f.live:
            p.advance(sim_s)
        f.maybe_kill()
        f.show()
        # --speedup is a cap: never ahead of X times real time; behind (a loaded machine) it re-bases
        pace_s += period_s / speedup
        now = time.monotonic()
        if now < pace_s:
            time.sleep(pace_s - now)
            stats["sleep_wall_s"] += pace_s - now
        elif now - pace_s > 0.2:
            pace_s = now
    f.info["wall_s"] = time.monotonic() - f.t0
    _record_pilots(f)
    # release the fleet: pilots stop (loiter); two more periods so the commands are applied and acknowledged
    for p in f.live:
        p.stop()
    try:
        for _ in range(2):
            gs.receive(run_granted(spp))
        client.detach()
    except (_WallLimit, RunFailed):
        pass  # best effort: the episode is recorded already


def _fly_realtime(f: _Flight) -> None:
    """The free-running loop: the SITL paces itself; this loop serves the sockets as data arrives."""
    gs = f.gs
    while not gs.done:
        f.check()
        select.select(f.fds(), [], [], 0.005)  # no busy loop: the SITL needs the CPU
        for p in f.live:
            p.poll()
        gs.poll()
        f.maybe_kill()
        f.show()
    f.info["wall_s"] = time.monotonic() - f.t0
    _record_pilots(f)
    # release the fleet: pilots stop (loiter), then a few polls so the commands go out
    for p in f.live:
        p.stop()
    end = time.monotonic() + 0.2
    while time.monotonic() < end:
        gs.poll()
        time.sleep(0.01)


def _record_pilots(f: _Flight) -> None:
    f.info["pilot_decisions"] = [p.decisions for p in f.pilots]
    f.info["pilot_phases"] = [p.phase.value if p in f.live else "killed" for p in f.pilots]
    f.info["pilot_reengagements"] = [p.reengagements for p in f.pilots]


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
    lockstep: bool = True,
    kill: tuple[int, float] | None = None,
    air_start: bool = False,
    ray_hz: float | None = None,
    signing_key: Path | None = None,
    gcs_port: int | None = None,
) -> tuple[Any, dict[str, Any]]:
    """Fly one episode over MAVLink; returns (GroundStation, run info). Writes out/flight.tlog.

    lockstep: the SITL steps only as this loop grants (module docstring), speedup is a cap; else
    the SITL free-runs at speedup. kill: (UAV index, episode s): close that pilot then (fault test).
    air_start: the SITL starts the UAVs in the air at their start poses (module docstring; with
    connect, the running SITL must have been started with --air-start). ray_hz: the rate the ground
    station asks the rays at for its OHP samples (default GroundStationConfig's 2 Hz). gcs_port: the
    ground station's own port (default 14550 + port_offset, where the vehicles send; with another, a relay
    forwards between them, and the loop does not wait for the ground station's telemetry of each period).
    """
    from autopilot.policy_pilot import make_pilots
    from autopilot.sitl import LOCKSTEP_BASE_PORT, LockstepClient
    from autopilot.testing import start_sitl, stop_sitl
    from flightsim.geodesy import GeodeticOrigin
    from ground_station.link import GcsLink
    from ground_station.sequencer import GroundStation, GroundStationConfig
    from ground_station.tlog import TlogWriter

    out.mkdir(parents=True, exist_ok=True)
    o = scn.origin
    origin = GeodeticOrigin(lat_deg=o.lat_deg, lon_deg=o.lon_deg, alt_m=o.alt_m)
    tlog = TlogWriter(out / "flight.tlog")
    link = pilots = proc = client = None
    # in lockstep the pilots' and the ground station's timers run on the simulated time (speedup 1)
    clock_speedup = 1.0 if lockstep else speedup
    info: dict[str, Any] = {"speedup": speedup, "time_model": "lockstep" if lockstep else "real time",
                            "port_offset": port_offset, "seed": seed, "connect": connect,
                            "start": "air" if air_start else "ground"}  # fmt: skip
    try:
        try:
            keys = None
            if signing_key is not None:
                from autopilot.signing import load_keys

                keys = load_keys(signing_key)  # checked by _validate
            link = GcsLink(port_offset, tlog=tlog, signing_keys=keys, port=gcs_port)
            n_rays = len(scn.sensors.rays.planes_deg) * scn.sensors.rays.per_plane
            pilots = make_pilots(
                policy, count, port_offset, clock_speedup, origin, scn.sensors.rays.range_m, n_rays, discrete,
                decision_hz=scn.timing.control_hz,
            )  # fmt: skip
            if lockstep:
                client = LockstepClient(LOCKSTEP_BASE_PORT + port_offset)
        except OSError as exc:
            raise RunFailed(f"cannot bind the MAVLink ports (offset {port_offset}): {exc.strerror}") from None
        if not connect:
            pace = ["--lockstep", "--wait-attach"] if lockstep else ["--speedup", f"{speedup:g}"]
            if air_start:
                pace.append("--air-start")
            if signing_key is not None:
                pace += ["--signing-key", str(signing_key)]
            proc = start_sitl(scenario_path, count, port_offset, *pace, "--seed", str(seed))
        gs_cfg = GroundStationConfig(speedup=clock_speedup, episode_limit_s=episode_limit_s)
        if ray_hz is not None:
            gs_cfg.ray_hz = ray_hz
        info["gcs_ray_hz"] = gs_cfg.ray_hz
        gs = GroundStation(scn, count, link, gs_cfg)
        f = _Flight(scn, gs, pilots, proc, port_offset, wall_limit_s, live, kill, info)
        f.gcs_relayed = gcs_port is not None
        if gcs_port is not None:
            info["gcs_port"] = gcs_port
        try:
            if client is not None:
                _fly_lockstep(f, client, scn.timing.control_hz, speedup, connect, air_start)
            else:
                _fly_realtime(f)
        except _WallLimit:
            gs.end_all("timeout")
            info["wall_limit_hit"] = True
            info["wall_s"] = time.monotonic() - f.t0
            _record_pilots(f)
        f.show(force=True)
        return gs, info
    finally:
        for p in pilots or []:
            p.close()
        if client is not None:
            client.close()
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
        wall_limit_s=args.wall_limit, live=not args.quiet, lockstep=not args.realtime,
        kill=_parse_kill(args.kill_pilot, count), air_start=air_start_of(args),
        # comparing: the GS samples the rays for OHP at the decision rate, as in-process records them
        ray_hz=scn.timing.control_hz if args.compare_inprocess else None, signing_key=args.signing_key,
        gcs_port=args.gcs_port,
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
    print(_start_note(info))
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
        lines += [f"| {label} | {_fmt(a[k], s)} |" for k, label, s in _ROWS]
        return "\n".join(lines)
    b = inproc.episodes[0].values()
    lines = ["| metric | MAVLink SITL | in-process | SITL - in-process | relative |", "|---|---|---|---|---|"]
    for k, label, s in _ROWS:
        x, y = a[k], b[k]
        d = None if x is None or y is None else x - y
        r = relative_difference(x, y)
        rel = "–" if r is None else f"{100 * r:+.1f}%"
        lines.append(f"| {label} | {_fmt(x, s)} | {_fmt(y, s)} | {_fmt(d, '+' + s)} | {rel} |")
    return "\n".join(lines)


def _start_note(info: dict[str, Any]) -> str:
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
        f"Policy `{args.policy}`; {ev.n_uavs} UAVs; seed {info['seed']}; SITL {pace} "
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
        "'X' crashed, '∞' stuck or out of time, as in the paper. " + _start_note(info),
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
    _write_atomic(report, "\n".join(lines))
    return report


def _write_atomic(path: Path, text: str) -> None:
    """Write a temp file beside path, then rename it over path: a killed run leaves the whole file or none."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


if __name__ == "__main__":  # pragma: no cover
    from swarmcli.main import main

    sys.exit(main(["fly", *sys.argv[1:]]))
