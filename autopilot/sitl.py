"""The SITL server: N JSBSim UAVs of a scenario in one process, each a MAVLink 2 vehicle on UDP.

One thread runs everything: a :class:`~flightsim.swarm.Swarm` stepped at the controller rate
(``control_hz``, 40 Hz by default; the physics runs at the scenario's physics_hz in between), one
:class:`~autopilot.vehicle.Vehicle` (flight controller) and one
:class:`~autopilot.node.VehicleNode` (MAVLink links) per UAV. Between steps the loop waits in
``select`` on every socket, so commands are answered as they arrive.

Time: in real-time mode step k starts at wall time t0 + k dt / speedup (absolute deadlines: no
drift; a loop that falls more than 0.5 s behind re-bases instead of bursting). In lockstep mode the
sim advances only as far as every attached lockstep client allows (protocol below); with no client
attached it runs as fast as it can, except with ``wait_attach`` (``--wait-attach``): then it does not
step at all before the first client attaches, so that client starts from step 0 (a deterministic
run: nothing happened before it). Telemetry rates are simulation-time rates in both modes; in
lockstep mode a stream a client (re)starts with SET_MESSAGE_INTERVAL runs on the multiples of its
interval (:class:`~autopilot.telemetry.Streams` ``align``), so a client that grants 0.1 s at a time
from a multiple of 0.1 s finds the 10 Hz readings of exactly the time of each DONE.

Between steps the loop answers what arrives at once, at the current simulated time: replies, and
what the input changed (a mode change's HEARTBEAT, MISSION_CURRENT after MISSION_SET_CURRENT, the
first reading of a stream just asked for; :meth:`~autopilot.node.VehicleNode.publish`). When a
lockstep client attaches, every vehicle sends all its streams once
(:meth:`~autopilot.node.VehicleNode.announce`), so that a client that has not granted a step yet
knows the vehicles' state, pose and rays: with ``wait_attach``, swarm fly sets a whole air-started
flight up at step 0.

Start: parked on the pads below the scenario's start poses (the default; takeoff is an air launch,
autopilot.vehicle), or with ``air_start`` (``--air-start``) in the air at the start poses at time 0,
armed and in POSCTL (straight and level on the start heading): the airframes are those the swarm
builds at its reset (position, heading, the fleet airspeed, the same turbulence seeds), as the
in-process environments start their episodes.

Lockstep protocol (UDP, ASCII datagrams, on ``lockstep_port``, default 4560 + port offset):

* ``ATTACH`` -> ``ATTACHED <step> <time_s> <control_hz>``: the client's grant starts at the current step
  (an ATTACH from a client already attached is answered again and leaves its grant as it is);
* ``STEP <n>`` adds n control steps to the client's grant; when the sim reaches the grant it sends
  ``DONE <step> <time_s>``. The sim never runs past the smallest grant of the attached clients;
* ``DETACH`` -> ``DETACHED``. A client silent for ``LOCKSTEP_TIMEOUT_S`` of wall time is detached.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import math
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as M

from autopilot.node import Ports, VehicleNode
from autopilot.params import ParamStore, airframe_param_defs, with_defaults
from autopilot.ray_frame import RayFrame, ray_quaternions
from autopilot.signing import LinkSigning, key_for
from autopilot.traffic import TrafficReport
from autopilot.transport import RX_DATAGRAMS_PER_TICK, bind_udp
from autopilot.vehicle import SensorSample, TruthSample, Vehicle
from flightsim.aircraft import Aircraft
from flightsim.scenario import Scenario, start_poses, to3
from flightsim.sensors import SwarmSensors
from flightsim.swarm import Swarm, SwarmStep, SwarmTruth

log = logging.getLogger(__name__)

PAD_HEIGHT_M = 0.5
"""A parked airframe sits this far above the ground (on its launcher; JSBSim needs it above ground)."""
LOCKSTEP_BASE_PORT = 4560
LOCKSTEP_TIMEOUT_S = 30.0
MAX_LAG_S = 0.5


@dataclass
class SitlConfig:
    """How to run the SITL."""

    count: int | None = None
    """Fly the first `count` UAVs of the fleet (default: all)."""
    speedup: float = 1.0
    """Real-time factor to pace at (ignored with lockstep)."""
    lockstep: bool = False
    """Wait for attached lockstep clients instead of pacing to the wall clock."""
    port_offset: int = 0
    """Added to every UDP port (tests run several SITLs side by side)."""
    host: str = "127.0.0.1"
    """Address every socket binds to, and the default remote."""
    remote_host: str | None = None
    """Where the API and GCS links send (default: host)."""
    control_hz: float = 40.0
    """Flight-controller rate, Hz (must divide the scenario's physics_hz)."""
    seed: int | None = None
    """Overrides the scenario seed."""
    lockstep_port: int | None = None
    """Lockstep UDP port (default LOCKSTEP_BASE_PORT + port_offset)."""
    wait_attach: bool = False
    """With lockstep: do not step before the first lockstep client attaches (it starts at step 0)."""
    air_start: bool = False
    """Start every vehicle in the air at its scenario start pose (position, heading, the fleet
    airspeed: as flightsim's Swarm resets), armed, in POSCTL (PX4's fixed-wing Position mode: straight
    and level on the start course), instead of parked on its pad."""
    signing_keys: list[bytes] | None = None
    """MAVLink 2 signing keys of the GCS links (autopilot.signing.load_keys: one per vehicle, or one for
    all); None: unsigned until a SETUP_SIGNING arrives. The API links stay unsigned."""
    params: dict[str, float] = field(default_factory=dict)
    """Parameter values every vehicle starts with (``swarm sitl --param NAME=VALUE``), over the airframe's
    defaults (autopilot/airframes/<aircraft>.toml) and the generic ones (autopilot/params.toml)."""
    rx_datagrams_per_tick: int = RX_DATAGRAMS_PER_TICK
    """Datagrams each link parses per receive tick; the oldest of the rest are dropped (floods,
    autopilot.transport)."""


@dataclass
class LoopStats:
    """Timing of the simulation loop (wall-clock seconds)."""

    steps: int = 0
    start_lateness_s: list[float] = field(default_factory=list)
    """Per step in real-time mode: actual start - scheduled start (the pacing jitter)."""
    step_compute_s: list[float] = field(default_factory=list)
    """Per step: time spent computing the step (physics, control, telemetry)."""
    rebases: int = 0
    """How often the real-time loop fell more than MAX_LAG_S behind and re-based."""


@dataclass
class _LockstepClient:
    addr: tuple[str, int]
    grant: int
    last_heard_s: float
    done_sent: int = -1


class Sitl:
    """N vehicles of a scenario; see the module docstring."""

    def __init__(self, scenario: Scenario, config: SitlConfig | None = None) -> None:
        self.config = cfg = config if config is not None else SitlConfig()
        substeps = scenario.timing.physics_hz / cfg.control_hz
        if abs(substeps - round(substeps)) > 1e-9 or substeps < 1:
            raise ValueError(f"control_hz {cfg.control_hz:g} must divide physics_hz {scenario.timing.physics_hz:g}")
        scn = scenario.model_copy(update={"timing": scenario.timing.model_copy(update={"control_hz": cfg.control_hz})})
        self.scenario = scn
        self.swarm = Swarm(scn, count=cfg.count, seed=cfg.seed)
        self.count = self.swarm.count
        self.dt_s = 1.0 / cfg.control_hz
        ground = scn.ground.alt_m if scn.ground.enabled else 0.0
        self.ground_alt_m = ground
        self._ray_quats = ray_quaternions(self.swarm.rays.layout.dirs_body)
        self.vehicles: list[Vehicle] = []
        self.nodes: list[VehicleNode] = []
        poses = start_poses(scn)[: self.count]
        # the airframe's defaults, then the run's own values (ParamError, a ValueError, on a bad one)
        defs = with_defaults(airframe_param_defs(scn.fleet.aircraft), cfg.params, "--param")
        try:
            for i, pose in enumerate(poses):
                p = to3(pose.pos_ned_m)
                pad = np.array([p[0], p[1], -(ground + PAD_HEIGHT_M)])
                heading = math.radians(pose.heading_deg)
                if not cfg.air_start:  # air start: keep the airframe the swarm built at its start pose
                    self._park(i, pad, heading)
                v = Vehicle(i, self.swarm.origin, pad, heading, ground, params=ParamStore(defs))
                self.vehicles.append(v)
                self.nodes.append(VehicleNode(v, Ports.px4(i, cfg.port_offset, cfg.host), cfg.remote_host, self.count))
            self._refresh_poses()
            # fresh sensors, their first samples of the airframes as they are now (parked, or, with the
            # air start, at the start poses: then as the in-process environments' first readings)
            self.swarm.sensors = SwarmSensors(scn.sensors, self.count, self.swarm.seed)
            self.last: SwarmStep = self.swarm._finish_step([], [])
            tr = self.last.truth
            self._set_traffic(tr)
            for i, v in enumerate(self.vehicles):
                # the rays of time 0 (DISTANCE_SENSOR before the first step: an air start's first decision)
                v.rays = RayFrame(self.last.rays.distance_m[i], self._ray_quats, self.swarm.rays.layout.range_m)
                if cfg.air_start:
                    e = tr.euler_rad[i]
                    v.air_start(tr.pos_ned_m[i], tr.vel_ned_m_s[i], (float(e[0]), float(e[1]), float(e[2])),
                                float(tr.airspeed_m_s[i]))  # fmt: skip
            self.lock_sock: socket.socket | None = None
            if cfg.lockstep:
                port = cfg.lockstep_port if cfg.lockstep_port is not None else LOCKSTEP_BASE_PORT + cfg.port_offset
                self.lock_sock = bind_udp((cfg.host, port))
        except BaseException:
            self.close()
            raise
        self.lock_clients: dict[tuple[str, int], _LockstepClient] = {}
        self.stats = LoopStats()
        for k, n in enumerate(self.nodes):
            for ep in n.endpoints:
                ep.rx_datagrams_per_tick = cfg.rx_datagrams_per_tick
            if cfg.signing_keys:
                n.gcs.signing = LinkSigning(key_for(cfg.signing_keys, k), link_id=1)
        if cfg.lockstep:
            for n in self.nodes:
                for st in n.streams.values():
                    st.align = True  # requested streams on their interval's grid (module docstring)
        self._attached_once = False
        self.faults: dict[int, str] = {}
        """Vehicle index -> the error that isolated it (:meth:`_fault`)."""
        self._fds = [fd for n in self.nodes for fd in n.fileno_list()]
        self._node_of_fd = {fd: k for k, n in enumerate(self.nodes) for fd in n.fileno_list()}
        self._last_tick_s = 0.0
        self._rx_tick = (-1, 0.0)
        """(step, wall time) of the last receive tick (every node's receive budget renewed)."""
        if self.lock_sock is not None:
            self._fds.append(self.lock_sock.fileno())
        self._running = False

    # --- airframes ----------------------------------------------------------------------------

    def _refresh_poses(self) -> None:
        read = getattr(self.swarm, "_read_poses", None)
        if callable(read):
            read()

    def _park(self, i: int, pos_ned_m: np.ndarray, heading_rad: float) -> None:
        """Put UAV i's airframe at rest at pos_ned_m: a fresh airframe that is not stepped (alive False)."""
        sw = self.swarm
        sw.aircraft[i] = Aircraft(
            name=f"uav{i}", origin=sw.origin, pos_ned_m=pos_ned_m, heading_rad=heading_rad, airspeed_m_s=1.0,
            physics_hz=sw.physics_hz, model=self.scenario.fleet.aircraft,
        )  # fmt: skip
        sw.alive[i] = False

    def _launch(self, i: int, pos_ned_m: np.ndarray, heading_rad: float, airspeed_m_s: float) -> None:
        sw = self.swarm
        ac = Aircraft(
            name=f"uav{i}", origin=sw.origin, pos_ned_m=pos_ned_m, heading_rad=heading_rad,
            airspeed_m_s=airspeed_m_s, physics_hz=sw.physics_hz, model=self.scenario.fleet.aircraft,
        )  # fmt: skip
        w = self.scenario.wind
        ac.set_wind(
            w.mean_ned_m_s, turbulence_severity=w.turbulence_severity,
            turbulence_wind_20ft_m_s=w.turbulence_wind_20ft_m_s, seed=sw.seed * 1000 + i + 7919 * sw.steps,
        )  # fmt: skip
        sw.aircraft[i] = ac
        sw.alive[i] = True
        self._refresh_poses()

    def _set_traffic(self, truth: SwarmTruth) -> None:
        """Every vehicle's ADS-B In: the other aircraft not crashed (parked ones too, at rest on their pads),
        as their transponders report them."""
        reports = [
            TrafficReport(v.sysid, truth.pos_ned_m[i].copy(), truth.vel_ned_m_s[i].copy())
            for i, v in enumerate(self.vehicles)
            if not v.crashed
        ]
        for v in self.vehicles:
            v.traffic = [r for r in reports if r.sysid != v.sysid]

    # --- one control step ---------------------------------------------------------------------

    def step(self) -> None:
        """Run the controllers on the last readings, advance the swarm one control period, publish."""
        last = self.last
        r = last.readings
        tr = last.truth
        gps = r.gps
        controls = np.zeros((self.count, 4))
        # per-vehicle scalars as Python floats in one conversion per array (not one per element)
        baro, airspeed = r.baro_alt_m.tolist(), r.airspeed_m_s.tolist()
        euler, tas = tr.euler_rad.tolist(), tr.airspeed_m_s.tolist()
        range_m = self.swarm.rays.layout.range_m
        for i, v in enumerate(self.vehicles):
            s = SensorSample(r.time_s, r.gyro_rad_s[i], r.accel_m_s2[i], baro[i], airspeed[i])
            if r.gps_new and gps is not None:
                s.gps_pos_ned_m, s.gps_vel_ned_m_s, s.gps_time_s = gps.pos_ned_m[i], gps.vel_ned_m_s[i], gps.time_s
            e = euler[i]
            t = TruthSample(tr.pos_ned_m[i], tr.vel_ned_m_s[i], (e[0], e[1], e[2]), tr.body_rates_rad_s[i], tas[i],
                            tr.specific_force_body_m_s2[i])  # fmt: skip
            if i not in self.faults:
                try:
                    controls[i] = v.update(s, t, self.dt_s)
                except Exception as exc:  # noqa: BLE001 - one vehicle's fault must not stop the swarm
                    self._fault(i, exc)
            v.rays = RayFrame(last.rays.distance_m[i], self._ray_quats, range_m)
            if i in self.faults:
                controls[i] = 0.0  # its flight controller is gone: engine off, surfaces neutral
                continue
            if v.launch_request is not None:
                req = v.launch_request
                v.launch_request = None
                self._launch(i, req.pos_ned_m, req.heading_rad, req.airspeed_m_s)
                v.on_launched(req.pos_ned_m, req.heading_rad, req.airspeed_m_s)
            if v.park_request:
                v.park_request = False
                pos = tr.pos_ned_m[i].copy()
                pos[2] = -(self.ground_alt_m + PAD_HEIGHT_M)
                self._park(i, pos, float(tr.euler_rad[i][2]))
                self._refresh_poses()
                v.on_parked()
        self.last = self.swarm.step(controls)
        for ev in self.last.events:
            v = self.vehicles[ev.uav]
            if ev.kind == "collision":
                v.on_collision(ev.detail)
            else:
                v.on_out_of_bounds(ev.detail)
        self._set_traffic(self.last.truth)
        t_now = self.swarm.time_s
        for k, n in enumerate(self.nodes):
            n.v.time_s = t_now
            try:
                n.publish(t_now)
            except Exception as exc:  # noqa: BLE001 - as above: isolate the vehicle, the others fly on
                if k not in self.faults:
                    self._fault(k, exc)
        self.stats.steps += 1

    def _fault(self, i: int, exc: Exception) -> None:
        """Vehicle i's flight controller raised: it is isolated for the rest of the run (never updated
        again: engine off, surfaces neutral, so it glides down), reported in the log with the traceback
        and to its clients as an EMERGENCY STATUSTEXT and a crashed, disarmed vehicle; the others fly on."""
        text = f"{type(exc).__name__}: {exc}"[:120]
        self.faults[i] = text
        log.exception("vehicle %d: flight controller fault at t=%.2f s (isolated; the others fly on)",
                      self.vehicles[i].sysid, self.swarm.time_s)  # fmt: skip
        v = self.vehicles[i]
        with contextlib.suppress(Exception):
            v.crashed, v.armed = True, False
            v.say(f"Flight controller fault, vehicle stopped: {text}", M.MAV_SEVERITY_EMERGENCY)

    # --- IO -----------------------------------------------------------------------------------

    def poll_io(self, timeout_s: float) -> None:
        """Wait up to timeout_s for input on any socket, then handle what is waiting on the ready ones
        (one select for all sockets: most steps nothing has arrived, and 2 N empty reads cost more)."""
        try:
            ready, _, _ = select.select(self._fds, [], [], max(timeout_s, 0.0))
        except InterruptedError:
            ready = []
        lock_fd = self.lock_sock.fileno() if self.lock_sock is not None else -1
        # a receive tick per control step, and per control period of wall time while the loop waits
        # (lockstep, --wait-attach): each node parses a bounded number of datagrams per tick (floods)
        step, wall = self._rx_tick
        now = time.monotonic()
        if step != self.stats.steps or now - wall >= self.dt_s:
            self._rx_tick = (self.stats.steps, now)
            for n in self.nodes:
                n.new_rx_tick()
        polled: set[int] = set()
        for fd in ready:
            if fd == lock_fd:
                self._poll_lockstep()
                continue
            k = self._node_of_fd[fd]
            if k not in polled:
                polled.add(k)
                node = self.nodes[k]
                node.poll()
                node.publish(self.swarm.time_s)  # what the input changed leaves now (module docstring)
        now = time.monotonic()
        if now - self._last_tick_s > 0.1:  # mission-protocol retry timers (wall clock, 0.1 s resolution)
            self._last_tick_s = now
            for n in self.nodes:
                n.mission.tick()
        if self.lock_sock is not None and lock_fd not in ready and self.lock_clients:
            self._expire_lockstep(now)

    def _poll_lockstep(self) -> None:
        assert self.lock_sock is not None
        now = time.monotonic()
        while True:
            try:
                data, addr = self.lock_sock.recvfrom(1024)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue
            words = data.decode("ascii", errors="replace").split()
            if not words:
                continue
            c = self.lock_clients.get(addr)
            if words[0] == "ATTACH":
                if c is None:  # a repeated ATTACH (the client retries until it hears us) keeps the grant
                    self.lock_clients[addr] = _LockstepClient(addr, self.stats.steps, now)
                else:
                    c.last_heard_s = now
                self._attached_once = True
                self._lock_send(addr, f"ATTACHED {self.stats.steps} {self.swarm.time_s:.6f} {self.config.control_hz:g}")
                if c is None:  # a new client: every vehicle shows itself now, before any grant
                    for node in self.nodes:
                        node.announce(self.swarm.time_s)
            elif words[0] == "STEP" and c is not None:
                try:
                    n = int(words[1]) if len(words) > 1 else 1
                except ValueError:
                    n = 0
                c.grant += max(0, n)
                c.last_heard_s = now
            elif words[0] == "DETACH" and c is not None:
                del self.lock_clients[addr]
                self._lock_send(addr, "DETACHED")
            else:
                log.warning("lockstep: bad datagram %r from %s", data[:40], addr)
        self._expire_lockstep(now)

    def _expire_lockstep(self, now: float) -> None:
        for addr, c in list(self.lock_clients.items()):
            if now - c.last_heard_s > LOCKSTEP_TIMEOUT_S and c.grant <= self.stats.steps:
                log.warning("lockstep client %s silent for %.0f s: detached", addr, LOCKSTEP_TIMEOUT_S)
                del self.lock_clients[addr]

    def _lock_send(self, addr: tuple[str, int], text: str) -> None:
        assert self.lock_sock is not None
        with contextlib.suppress(OSError):
            self.lock_sock.sendto(text.encode("ascii"), addr)

    def _lockstep_allows(self) -> bool:
        if not self.lock_clients:
            return not self.config.wait_attach or self._attached_once
        return self.stats.steps < min(c.grant for c in self.lock_clients.values())

    def _lockstep_report(self) -> None:
        for c in self.lock_clients.values():
            if c.grant == self.stats.steps and c.done_sent != c.grant:
                c.done_sent = c.grant
                self._lock_send(c.addr, f"DONE {self.stats.steps} {self.swarm.time_s:.6f}")

    # --- the loop -----------------------------------------------------------------------------

    def run(self, duration_s: float | None = None, record_stats: bool = False) -> None:
        """Run until :meth:`stop` (or KeyboardInterrupt), or for duration_s of simulation time."""
        cfg = self.config
        self._running = True
        # the set-up objects (airframes, parameters, pymavlink tables) never die: move them out of the
        # collector's view, so its full passes do not stall a control step (pacing jitter)
        gc.collect()
        gc.freeze()
        stop_at = None if duration_s is None else self.swarm.time_s + duration_s
        period = self.dt_s / max(cfg.speedup, 1e-6)
        t0 = time.perf_counter()
        k0 = self.stats.steps
        while self._running:
            if stop_at is not None and self.swarm.time_s >= stop_at - 1e-9:
                break
            if cfg.lockstep:
                self.poll_io(0.0)
                while self._running and not self._lockstep_allows():
                    self.poll_io(0.005)
                start = time.perf_counter()
            else:
                deadline = t0 + (self.stats.steps - k0) * period
                while True:
                    now = time.perf_counter()
                    if now >= deadline:
                        break
                    self.poll_io(deadline - now)
                start = time.perf_counter()
                late = start - deadline
                if late > MAX_LAG_S:
                    t0, k0 = start, self.stats.steps
                    self.stats.rebases += 1
                if record_stats:
                    self.stats.start_lateness_s.append(late)
                self.poll_io(0.0)
            self.step()
            if record_stats:
                self.stats.step_compute_s.append(time.perf_counter() - start)
            if cfg.lockstep:
                self._lockstep_report()

    def stop(self) -> None:
        self._running = False

    def close(self) -> None:
        for n in getattr(self, "nodes", []):
            n.close()
        if getattr(self, "lock_sock", None) is not None:
            self.lock_sock.close()  # type: ignore[union-attr]

    def port_table(self) -> str:
        """A readable table of vehicles and their ports."""
        lines = [f"{'vehicle':>7}  {'sysid':>5}  {'API link (local -> remote)':<28}  GCS link (local -> remote)"]
        for n in self.nodes:
            p = n.ports
            api = f"{p.host}:{p.api_local} -> {p.api_remote}"
            gcs = f"{p.host}:{p.gcs_local} -> {p.gcs_remote}"
            lines.append(f"{n.v.index:>7}  {n.v.sysid:>5}  {api:<28}  {gcs}")
        return "\n".join(lines)


def describe_mode(cfg: SitlConfig) -> str:
    if cfg.lockstep:
        port = cfg.lockstep_port if cfg.lockstep_port is not None else LOCKSTEP_BASE_PORT + cfg.port_offset
        wait = ", waiting for the first client" if cfg.wait_attach else ""
        pace = f"lockstep (clients on udp {cfg.host}:{port}{wait})"
    else:
        pace = "real time" if cfg.speedup == 1.0 else f"{cfg.speedup:g}x real time"
    return pace + (", air start (in POSCTL at the start poses)" if cfg.air_start else "")


class LockstepClient:
    """The client side of the lockstep protocol (module docstring), as ``swarm fly`` uses it.

    :meth:`attach`, then per period :meth:`grant` n steps and :meth:`wait_done`. ``step`` and
    ``time_s`` are the sim's step and simulated time (s) of the last ATTACHED / DONE heard; a DONE
    counts only once the sim has reached everything granted so far (a late duplicate is ignored).
    """

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        self.addr = (host, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, 0))
        self.sock.setblocking(False)
        self.step = -1
        self.time_s = math.nan
        self.control_hz = math.nan
        self.target_step = -1
        """The step the sim reaches when it has run every step granted so far."""

    def fileno(self) -> int:
        return self.sock.fileno()

    def _send(self, text: str) -> None:
        with contextlib.suppress(OSError):
            self.sock.sendto(text.encode("ascii"), self.addr)

    def _recv(self, timeout_s: float) -> list[str] | None:
        """The words of the next datagram; None when nothing came within timeout_s (wall s)."""
        try:
            ready, _, _ = select.select([self.sock], [], [], max(timeout_s, 0.0))
        except InterruptedError:
            return []
        if not ready:
            return None
        try:
            data, _ = self.sock.recvfrom(256)
        except (BlockingIOError, InterruptedError, ConnectionRefusedError):
            return []
        return data.decode("ascii", errors="replace").split()

    def attach(self, timeout_s: float, alive: Callable[[], bool] | None = None) -> bool:
        """ATTACH every 0.2 s (the SITL may still be starting) until ATTACHED: True; False after
        timeout_s of wall time, or as soon as alive() says the SITL is gone."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if alive is not None and not alive():
                return False
            self._send("ATTACH")
            until = time.monotonic() + 0.2
            while (left := until - time.monotonic()) > 0:
                w = self._recv(left)
                if w is None:
                    break
                if len(w) >= 4 and w[0] == "ATTACHED":
                    self.step, self.time_s, self.control_hz = int(w[1]), float(w[2]), float(w[3])
                    self.target_step = self.step
                    return True
        return False

    def grant(self, steps: int) -> None:
        """Let the sim run `steps` more control steps."""
        self.target_step += steps
        self._send(f"STEP {steps}")

    def wait_done(self, timeout_s: float) -> bool:
        """Wait up to timeout_s (wall) for the DONE of everything granted; True when it came."""
        end = time.monotonic() + timeout_s
        while (left := end - time.monotonic()) > 0:
            w = self._recv(left)
            if w is None:
                return False
            if self._done(w):
                return True
        return False

    def poll_done(self) -> bool:
        """Read what is waiting (never blocks); True when the DONE of everything granted is among it."""
        while (w := self._recv(0.0)) is not None:
            if self._done(w):
                return True
        return False

    def _done(self, w: list[str]) -> bool:
        if len(w) >= 3 and w[0] == "DONE" and int(w[1]) >= self.target_step:
            self.step, self.time_s = int(w[1]), float(w[2])
            return True
        return False

    def detach(self, timeout_s: float = 0.5) -> bool:
        """DETACH (the sim then runs free); True when DETACHED came within timeout_s."""
        self._send("DETACH")
        end = time.monotonic() + timeout_s
        while (left := end - time.monotonic()) > 0:
            w = self._recv(left)
            if w is None:
                return False
            if w[:1] == ["DETACHED"]:
                return True
        return False

    def close(self) -> None:
        self.sock.close()
