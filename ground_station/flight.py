"""Fly a Course3D policy over MAVLink: SITL, one policy autopilot per UAV, the ground station (``swarm fly``).

The library call behind ``swarm fly``::

    from deploy.onnx_policy import load_policy
    from ground_station.flight import fly
    policy = load_policy("policies/shipped/course3d/ppo.onnx")
    result = fly("scenarios/course3d.toml", policy, Path("runs/f1"), count=2, speedup=6)
    result.trajectories          # one flightsim.episode.Trajectory per UAV (local NED m, simulated s)

Process layout: the SITL runs as a subprocess (``swarm sitl``: the CPU-heavy part gets its own
interpreter and GIL); the policy autopilots and the ground station share this process and one
thread, each with its own UDP socket and MAVLink identity, so the wire traffic is exactly what
separate companion computers and a separate GCS would exchange, while a ~50 us policy inference per
decision does not need a process of its own on a small machine. ``--connect`` skips the subprocess
and talks to a running ``swarm sitl`` (same ports, same --port-offset). :func:`fly` writes
flight.tlog in its out folder; ``swarm fly`` adds the report (:mod:`experiments.flight_report`).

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

import select
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from autopilot.policy_pilot import make_pilots
from autopilot.sitl import LOCKSTEP_BASE_PORT, LockstepClient
from autopilot.sitl_process import start_sitl, stop_sitl
from flightsim.episode import Trajectory
from flightsim.geodesy import GeodeticOrigin
from flightsim.scenario import Scenario, load_scenario
from ground_station.link import GCS_BASE_PORT, GcsLink, M
from ground_station.live import LiveView
from ground_station.sequencer import GroundStation, GroundStationConfig
from ground_station.tlog import TlogWriter

# Wall-clock limits and poll intervals of the loops (seconds of real time; simulated time is in
# the scenario's units). They bound waiting on a slow or dead SITL; the flight itself does not
# depend on them in lockstep.
DEFAULT_WALL_LIMIT_S = 600.0
"""The whole flight's default wall-clock limit (the flight then ends as 'timeout')."""
PREFLIGHT_WALL_S = 20.0
"""Air start, lockstep: how long (wall s) the set-up at step 0 may take before the loop grants anyway."""
MISSION_CURRENT_WAIT_S = 0.5
"""Lockstep: how long (wall s) the loop waits for a vehicle's MISSION_CURRENT after MISSION_SET_CURRENT."""
HEARD_WITHIN_WALL_S = 30.0
"""Give up when no vehicle was heard within this many wall seconds of the start."""
ATTACH_START_WALL_S = 30.0
"""Lockstep: how long a SITL this flight started may take to answer on its lockstep port, wall s."""
ATTACH_CONNECT_WALL_S = 5.0
"""Lockstep with connect: the same for a SITL that should be running already, wall s."""
SITL_CHECK_WALL_S = 0.5
"""Lockstep: waiting for a period's DONE, check the SITL process and the wall limit this often, wall s."""
SITL_SILENT_WALL_S = 30.0
"""Lockstep: give up when a granted period's DONE has not come for this long, wall s."""
TELEMETRY_WAIT_WALL_S = 1.0
"""Lockstep: wait at most this long after DONE for the period's telemetry (then count a late period), wall s."""
SOCKET_POLL_WALL_S = 0.005
"""select() timeout while waiting for datagrams (no busy loop: the SITL needs the CPU), wall s."""
PREFLIGHT_POLL_WALL_S = 0.02
"""select() timeout of the air-start set-up loop, wall s."""
PACE_REBASE_WALL_S = 0.2
"""--speedup cap: when the loop is this far behind its pace it re-bases instead of catching up, wall s."""
RELEASE_WALL_S = 0.2
"""Real time: how long the fleet's release (pilots stop, loiter) is polled so the commands go out, wall s."""
RELEASE_POLL_WALL_S = 0.01
"""Real time: the release loop's sleep between polls, wall s."""
TELEMETRY_TIME_TOL_S = 0.0015
"""Simulated s: a pose of time t counts as of t - this (time_boot_ms truncates to whole ms)."""


class FlightError(RuntimeError):
    """The flight started but could not finish (the SITL died or went silent, ports taken): one line."""


class FlightSetupError(ValueError):
    """The flight cannot start as asked (connect to a SITL that is not running in lockstep): one line."""


@dataclass
class FlightResult:
    """One episode flown over MAVLink."""

    ground_station: Any
    """The :class:`ground_station.sequencer.GroundStation` that flew it (rows, events, trajectories)."""
    info: dict[str, Any]
    """How it ran: time model, speedup, seed, start, lockstep statistics, pilot decisions, wall_s, ..."""
    trajectories: list[Trajectory] = field(default_factory=list)
    """One per UAV, from the ground station's telemetry (local NED metres, simulated seconds)."""

    @property
    def events(self) -> list[str]:
        """The ground station's event lines (reaches, crashes, mode changes), in order."""
        return list(self.ground_station.events)


class _WallLimit(Exception):
    """The --wall-limit passed (the flight ends as 'timeout')."""


class _Flight:
    """What both loops share: the ground station, the pilots still alive, the live view, the checks."""

    def __init__(self, scn: Any, gs: Any, pilots: list[Any], proc: Any, port_offset: int, wall_limit_s: float,
                 live: bool, kill: tuple[int, float] | None, info: dict[str, Any]) -> None:  # fmt: skip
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
        """The ground station is behind a relay (gcs_port): its telemetry may be late or lost, not waited for."""

    def fds(self) -> list[int]:
        return [self.gs.link.fileno()] + [p.conn.port.fileno() for p in self.live]

    def prefetch(self) -> None:
        """Decode what is waiting for the ground station and the pilots; handled later."""
        self.gs.prefetch()
        for p in self.live:
            p.prefetch()

    def check(self) -> None:
        """Raise when the SITL died, nothing was heard for 30 s, or the wall limit passed."""
        now = time.monotonic()
        if now - self.t0 > self.wall_limit_s:
            raise _WallLimit
        proc = self.proc
        if proc is not None and proc.poll() is not None:
            raise FlightError(f"the SITL exited with code {proc.returncode}: {stop_sitl(proc).strip()[-300:]}")
        if now - self.t0 > HEARD_WITHIN_WALL_S and not any(u.heard for u in self.gs.uavs):
            port = GCS_BASE_PORT + self.port_offset
            raise FlightError(f"no vehicle heard on udp 127.0.0.1:{port} within {HEARD_WITHIN_WALL_S:g} s")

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
    tol_s = TELEMETRY_TIME_TOL_S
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
        select.select(f.fds(), [], [], PREFLIGHT_POLL_WALL_S)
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
        select.select(f.fds(), [], [], SOCKET_POLL_WALL_S)


def _fly_lockstep(f: _Flight, client: Any, decision_hz: float, speedup: float, connect: bool,
                  air_start: bool = False) -> None:  # fmt: skip
    """The lockstep loop: grant one decision period, wait for DONE, read every socket until each
    pilot has that time's telemetry, run the ground station then the pilots, pace, grant the next.
    air_start: first set the flight up at the attach time (:func:`_preflight`)."""
    port = client.addr[1]
    alive = None if f.proc is None else (lambda: f.proc.poll() is None)
    if not client.attach(ATTACH_CONNECT_WALL_S if connect else ATTACH_START_WALL_S, alive):
        f.check()
        if connect:
            raise FlightSetupError(
                f"--connect: no lockstep SITL answers on udp 127.0.0.1:{port}; start it with "
                "'swarm sitl --lockstep' (same --port-offset), or fly with --realtime"
            )
        raise FlightError(
            f"the SITL did not answer on its lockstep port udp 127.0.0.1:{port} within {ATTACH_START_WALL_S:g} s"
        )
    per = client.control_hz / decision_hz
    spp = int(round(per))
    if spp < 1 or abs(per - spp) > 1e-6:
        raise FlightError(f"the SITL's control rate {client.control_hz:g} Hz is not a multiple of the "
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
            ready, _, _ = select.select(fds, [], [], SITL_CHECK_WALL_S)
            if client.fileno() in ready and client.poll_done():
                break
            if ready:
                f.prefetch()
            if time.monotonic() - since > SITL_CHECK_WALL_S:  # slow (a loaded machine) or stuck: is the SITL there?
                f.check()
                if time.monotonic() - since > SITL_SILENT_WALL_S:
                    raise FlightError(f"the SITL stopped answering on its lockstep port udp 127.0.0.1:{port}")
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
        end = time.monotonic() + TELEMETRY_WAIT_WALL_S
        while True:
            gs.receive(sim_s)
            for p in f.live:
                p.receive(sim_s)
            if _has_telemetry(f, sim_s):
                break
            if time.monotonic() > end:
                stats["late_periods"] += 1
                break
            select.select(f.fds(), [], [], SOCKET_POLL_WALL_S)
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
        elif now - pace_s > PACE_REBASE_WALL_S:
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
    except (_WallLimit, FlightError):
        pass  # best effort: the episode is recorded already


def _fly_realtime(f: _Flight) -> None:
    """The free-running loop: the SITL paces itself; this loop serves the sockets as data arrives."""
    gs = f.gs
    while not gs.done:
        f.check()
        select.select(f.fds(), [], [], SOCKET_POLL_WALL_S)  # no busy loop: the SITL needs the CPU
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
    end = time.monotonic() + RELEASE_WALL_S
    while time.monotonic() < end:
        gs.poll()
        time.sleep(RELEASE_POLL_WALL_S)


def _record_pilots(f: _Flight) -> None:
    f.info["pilot_decisions"] = [p.decisions for p in f.pilots]
    f.info["pilot_phases"] = [p.phase.value if p in f.live else "killed" for p in f.pilots]
    f.info["pilot_reengagements"] = [p.reengagements for p in f.pilots]


def fly(
    scn: Scenario | str | Path,
    policy: Any,
    out: Path,
    *,
    count: int | None = None,
    discrete: bool = False,
    speedup: float = 4.0,
    port_offset: int = 0,
    seed: int | None = None,
    connect: bool = False,
    scenario_path: Path | None = None,
    episode_limit_s: float | None = None,
    wall_limit_s: float = DEFAULT_WALL_LIMIT_S,
    live: bool = False,
    lockstep: bool = True,
    kill: tuple[int, float] | None = None,
    air_start: bool = False,
    ray_hz: float | None = None,
    signing_key: Path | None = None,
    gcs_port: int | None = None,
    params: dict[str, float] | None = None,
) -> FlightResult:
    """Fly one episode over MAVLink; returns the ground station, the run info and the trajectories.

    Writes out/flight.tlog. scn: a 3D scenario file, or a loaded :class:`flightsim.scenario.Scenario`
    read from scenario_path (the file the SITL subprocess loads; needed unless connect). policy: a callable
    obs (M, obs_dim) float32 -> actions (M, 2) (a :class:`deploy.onnx_policy.OnnxPolicy`, or
    :class:`flightsim.avoidance.AvoidancePilot`); discrete: its actions are choices. count: the
    first N UAVs (default the fleet); seed: default the scenario's.

    lockstep: the SITL steps only as this loop grants (module docstring), speedup is a cap; else
    the SITL free-runs at speedup. kill: (UAV index, episode s): close that pilot then (fault test).
    air_start: the SITL starts the UAVs in the air at their start poses (module docstring; with
    connect, the running SITL must have been started with --air-start). ray_hz: the rate the ground
    station asks the rays at for its OHP samples (default GroundStationConfig's 2 Hz). gcs_port: the
    ground station's own port (default 14550 + port_offset, where the vehicles send; with another, a relay
    forwards between them, and the loop does not wait for the ground station's telemetry of each period).
    params: vehicle parameters the started SITL's vehicles begin with (``swarm sitl --param``; not with connect).
    """
    if not isinstance(scn, Scenario):
        scenario_path = Path(scn)
        scn = load_scenario(scenario_path)
    count = scn.fleet.count if count is None else count
    seed = scn.seed if seed is None else seed
    if scenario_path is None and not connect:
        raise FlightSetupError("fly: scenario_path is needed to start a SITL (or connect to a running one)")
    out.mkdir(parents=True, exist_ok=True)
    o = scn.origin
    origin = GeodeticOrigin(lat_deg=o.lat_deg, lon_deg=o.lon_deg, alt_m=o.alt_m)
    tlog = TlogWriter(out / "flight.tlog")
    link = pilots = proc = client = None
    # in lockstep the pilots' and the ground station's timers run on the simulated time (speedup 1)
    clock_speedup = 1.0 if lockstep else speedup
    info: dict[str, Any] = {"speedup": speedup, "time_model": "lockstep" if lockstep else "real time",
                            "port_offset": port_offset, "seed": seed, "connect": connect,
                            "start": "air" if air_start else "ground", "params": dict(params or {})}  # fmt: skip
    try:
        try:
            keys = None
            if signing_key is not None:
                from autopilot.signing import load_keys

                keys = load_keys(signing_key)  # swarm fly checks the file first (one-line error)
            link = GcsLink(port_offset, tlog=tlog, signing_keys=keys, port=gcs_port)
            n_rays = len(scn.sensors.rays.planes_deg) * scn.sensors.rays.per_plane
            pilots = make_pilots(
                policy, count, port_offset, clock_speedup, origin, scn.sensors.rays.range_m, n_rays, discrete,
                decision_hz=scn.timing.control_hz,
            )  # fmt: skip
            if lockstep:
                client = LockstepClient(LOCKSTEP_BASE_PORT + port_offset)
        except OSError as exc:
            raise FlightError(f"cannot bind the MAVLink ports (offset {port_offset}): {exc.strerror}") from None
        if not connect:
            pace = ["--lockstep", "--wait-attach"] if lockstep else ["--speedup", f"{speedup:g}"]
            if air_start:
                pace.append("--air-start")
            if signing_key is not None:
                pace += ["--signing-key", str(signing_key)]
            for name, value in (params or {}).items():
                pace += ["--param", f"{name}={value!r}"]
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
        return FlightResult(gs, info, gs.trajectories())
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


__all__ = ["DEFAULT_WALL_LIMIT_S", "FlightError", "FlightResult", "FlightSetupError", "fly"]
