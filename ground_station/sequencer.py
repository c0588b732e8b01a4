"""The ground station's flight logic: upload the course, launch the fleet, sequence checkpoints, record.

:class:`GroundStation` drives a swarm over one :class:`~ground_station.link.GcsLink`:

1. **Upload.** Each UAV's checkpoint sequence (the course's checkpoints, then its goal) becomes a
   mission of NAV_WAYPOINTs (MAV_FRAME_GLOBAL_INT, AMSL altitude; param2 = the checkpoint radius).
2. **Launch.** Arm and NAV_TAKEOFF to the UAV's scenario start altitude. The UAV's autopilot
   (any: the policy pilot switches to OFFBOARD itself) flies from there. A UAV already armed and in
   the air (EXTENDED_SYS_STATE; ``swarm sitl --air-start``) is not commanded: nothing is sent
   before its landed state or position is known, so an airborne UAV never gets a takeoff.
3. **Sequence.** A UAV's episode starts when its heartbeat first shows OFFBOARD (the SITL sends a
   heartbeat at once on a mode change: the start is the takeover's time, at the position sample of
   that time). Then every
   position sample (LOCAL_POSITION_NED, asked at ``position_hz``) goes through
   :class:`flightsim.course.CourseProgress` (reached = the flown segment passes within the radius;
   a checkpoint not reached within the scenario's checkpoint_timeout_s times out), the same code
   Course3D and swarm evaluate use; a reach sends MISSION_SET_CURRENT with the next item.
4. **End.** Per UAV, as Course3D: goal reached -> 'done'; a collision or leaving the world
   (STATUSTEXT "Collision with ...", "Geofence: left the world", or disarmed in the air) ->
   'crashed'; checkpoint timeout -> 'stuck'; the episode limit -> 'timeout'. A UAV that ended (and
   did not crash) is put in AUTO.LOITER, which also releases it from its offboard pilot. A crash
   ends the episode at the next :meth:`GroundStation.update`, after the samples received with it:
   in swarm fly's lockstep loop the last sample is the one at the end of the decision period of the
   crash, as Course3D records the step in which a UAV crashed.
5. **Record.** Per UAV a :class:`~flightsim.episode.Trajectory` (positions at the position
   samples; ray distances at the latest DISTANCE_SENSOR readings, asked at ``ray_hz``; readings of
   the sample's own time, which follow its position in the SITL's datagram, replace the older ones).

Lossy links: what the ground station needs is re-sent until the vehicle's answer shows it arrived.
The upload's MISSION_COUNT, or the item asked for last, goes again after 2 s without the ACK (the
vehicle also re-requests a missing item every 250 ms and ACKs a repeated last item again); the
stream requests (SET_MESSAGE_INTERVAL) go again after 1 s until a COMMAND_ACK for each came; arm
and takeoff go again every second until the heartbeat / landed state shows the vehicle flying; a
MISSION_SET_CURRENT until MISSION_CURRENT shows it; the hold (AUTO.LOITER) of a UAV that ended until
its heartbeat shows LOITER. On a clean link each is sent once, as before.

Times are the vehicles' simulated time (time_boot_ms), so a speed-up changes nothing but the pace.
The retry and heartbeat timers use the clock passed to :meth:`GroundStation.poll` (wall time by
default; swarm fly's lockstep loop passes the simulated time, with speedup 1 in the config).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flightsim.course import CourseProgress
from flightsim.episode import Outcome, Trajectory, TrajectoryRecorder, collision_kind
from flightsim.scenario import Scenario, start_poses, to3
from ground_station.link import GcsLink, M

FloatArray = NDArray[np.float64]

MAIN_AUTO, SUB_LOITER, MAIN_OFFBOARD = 4, 3, 6
COMMAND_RETRY_S = 1.0
"""Simulated s without a COMMAND_ACK before unacknowledged commands go again (lossy links)."""
HOLD_RETRY_S = 1.0
"""Simulated s before the hold of a UAV that ended goes again when its heartbeat does not show LOITER."""
_MODE_NAMES = {(1, 0): "MANUAL", (7, 0): "STABILIZED", (3, 0): "POSCTL", (4, 2): "TAKEOFF", (4, 4): "MISSION",
               (4, 3): "LOITER", (4, 5): "RTL", (4, 6): "LAND", (6, 0): "OFFBOARD"}  # fmt: skip


def mode_name(custom_mode: int) -> str:
    """PX4 custom_mode -> a short mode name ('?' when unknown)."""
    return _MODE_NAMES.get(((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF), "?")


def lla_of_ned(origin: Any, pos_ned_m: FloatArray) -> tuple[float, float, float]:
    """(lat_deg, lon_deg, alt_amsl_m) of a NED point about the scenario origin (the SITL's conversion)."""
    from autopilot.geo import LocalGeodetic

    return LocalGeodetic(origin).ned_to_lla(pos_ned_m)


@dataclass
class UavState:
    """What the ground station knows of one UAV."""

    index: int
    items: list[Any]
    """The mission (MISSION_ITEM_INT messages) for this UAV."""
    takeoff_amsl_m: float
    heard: bool = False
    mode: str = "?"
    armed: bool = False
    landed_state: int | None = None
    """The last EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE); None until one came."""
    time_s: float = 0.0
    pos_ned_m: FloatArray | None = None
    speed_m_s: float = 0.0
    alt_m: float = 0.0
    """Altitude above the origin, m."""
    rays_m: FloatArray | None = None
    mission_seq: int = -1
    uploaded: bool = False
    upload_wall_s: float = -math.inf
    launched: bool = False
    launch_wall_s: float = -math.inf
    start_s: float | None = None
    """Simulated time the episode started (first OFFBOARD heartbeat)."""
    ended: bool = False
    outcome: Outcome = "running"
    crashed: bool = False
    crash_pending: bool = False
    """A crash was reported in the episode: it ends at the next update (module docstring)."""
    collisions: int = 0
    hit: str = ""
    """What the first collision hit (flightsim.episode.COLLISION_KINDS), from its STATUSTEXT."""
    track: TrajectoryRecorder = field(default_factory=TrajectoryRecorder)
    """The UAV's samples in its episode (its own clock), for its Trajectory."""
    texts: list[str] = field(default_factory=list)
    set_current_wall_s: float = -math.inf
    upload_asked: int | None = None
    """The item the vehicle asked for last in the upload (None: none yet; a retry re-sends the count)."""
    commands: list[tuple[int, tuple[float, ...]]] = field(default_factory=list)
    """Commands sent and not yet acknowledged (COMMAND_ACK); re-sent together after COMMAND_RETRY_S."""
    command_acks: dict[int, int] = field(default_factory=dict)
    """COMMAND_ACKs per command id since :attr:`commands` went out: a command id is confirmed once it
    has as many as were sent (the ACK does not say which SET_MESSAGE_INTERVAL it answers)."""
    command_wall_s: float = -math.inf
    hold_wall_s: float = -math.inf
    """When the hold (AUTO.LOITER) of a UAV that ended was sent last."""


@dataclass
class GroundStationConfig:
    speedup: float = 1.0
    """The SITL's real-time factor (wall-clock retry timers are divided by it; 1 when the clock given
    to :meth:`GroundStation.poll` is the simulated time, as in swarm fly's lockstep loop)."""
    position_hz: float = 10.0
    """LOCAL_POSITION_NED rate asked on the GCS link, Hz (simulated): Course3D's control rate."""
    ray_hz: float = 2.0
    """DISTANCE_SENSOR rate asked on the GCS link, Hz (15 messages a tick per UAV: kept low)."""
    episode_limit_s: float | None = None
    """Per-UAV episode limit, simulated s (default the scenario's)."""
    launch: bool = True
    """Arm and take off after the upload (False: the UAVs are flown by someone else)."""


class GroundStation:
    """See the module docstring; call :meth:`poll` from the main loop until :attr:`done`."""

    def __init__(self, scenario: Scenario, count: int, link: GcsLink, config: GroundStationConfig | None = None):
        self.scn = scenario
        self.n = count
        self.link = link
        self.cfg = config if config is not None else GroundStationConfig()
        self.course = CourseProgress(scenario, count)
        self.course.reset(0.0)
        self.limit_s = scenario.timing.episode_limit_s if self.cfg.episode_limit_s is None else self.cfg.episode_limit_s
        rays = scenario.sensors.rays
        self.n_rays = len(rays.planes_deg) * rays.per_plane
        self.uavs = [UavState(i, self._mission(i), self._takeoff_alt(i)) for i in range(count)]
        self.time_s = 0.0
        self._hb_wall_s = -math.inf
        self._pending: list[Any] = []
        self.events: list[str] = []
        """Readable events (reaches, ends), for the live view and the report."""
        self.set_current_sent: dict[int, int] = {}
        self.hold_clock_s = -math.inf
        """The clock of the latest :meth:`update` (when a hold was sent, for its retry)."""
        """UAV index -> the item of a MISSION_SET_CURRENT sent by the last :meth:`update` (swarm fly's
        lockstep loop waits for the vehicle's MISSION_CURRENT before its pilots decide)."""

    # --- set-up ---

    def _mission(self, i: int) -> list[Any]:
        # each item at UAV i's target (its altitude layer of the checkpoint), with the checkpoint's radius
        pts = list(zip(self.course.targets_ned_m[i], self.course.radii_m[i], strict=True))
        items = []
        for seq, (p, r) in enumerate(pts):
            lat, lon, alt = lla_of_ned(self.scn.origin, p)
            items.append(
                M.MAVLink_mission_item_int_message(
                    i + 1, 1, seq, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_NAV_WAYPOINT, 1 if seq == 0 else 0, 1,
                    0.0, float(r), 0.0, math.nan, int(round(lat * 1e7)), int(round(lon * 1e7)), float(alt),
                    M.MAV_MISSION_TYPE_MISSION,
                )  # fmt: skip
            )
        return items

    def _takeoff_alt(self, i: int) -> float:
        p = to3(start_poses(self.scn)[i].pos_ned_m)
        return float(self.scn.origin.alt_m - p[2])

    def _wall(self, sim_s: float) -> float:
        return max(sim_s / max(self.cfg.speedup, 1e-6), 0.05)

    # --- the loop ---

    @property
    def done(self) -> bool:
        return all(u.ended for u in self.uavs)

    def poll(self, wall_s: float | None = None) -> None:
        """:meth:`receive`, then :meth:`update`.

        wall_s: the clock of the retry and heartbeat timers, s; default time.monotonic(). swarm fly's
        lockstep loop passes the simulated time (with a speedup of 1 in the config): every timer is
        then a simulated-time timer, whatever the machine's speed.
        """
        now = time.monotonic() if wall_s is None else wall_s
        self.receive(now)
        self.update(now)

    def prefetch(self) -> int:
        """Read and decode what is waiting on the link (never blocks; it goes to the tlog now); the
        messages wait, in arrival order, for :meth:`receive`."""
        got = self.link.receive()
        self._pending += got
        return len(got)

    def receive(self, wall_s: float | None = None) -> int:
        """Handle every message waiting on the link (never blocks); returns how many came."""
        now = time.monotonic() if wall_s is None else wall_s
        self.prefetch()
        got, self._pending = self._pending, []
        for r in got:
            i = r.sysid - 1
            if 0 <= i < self.n:
                self._on_message(self.uavs[i], r.msg, now)
        return len(got)

    def update(self, wall_s: float | None = None) -> None:
        """Heartbeat, upload / launch / resend when due, and sequence the checkpoints on what was received."""
        now = time.monotonic() if wall_s is None else wall_s
        self.hold_clock_s = now
        self.set_current_sent = {}
        if now - self._hb_wall_s > self._wall(1.0):
            self.link.heartbeat()
            self._hb_wall_s = now
        for u in self.uavs:
            self._drive(u, now)
            if u.crash_pending and not u.ended:
                self._end(u, "crashed")
        self._sequence(now)

    def _on_message(self, u: UavState, msg: Any, now: float) -> None:
        t = msg.get_type()
        sysid = u.index + 1
        if t == "HEARTBEAT":
            if not u.heard:
                u.heard = True
                for mid, hz in ((M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, self.cfg.position_hz),
                                (M.MAVLINK_MSG_ID_DISTANCE_SENSOR, self.cfg.ray_hz),
                                (M.MAVLINK_MSG_ID_MISSION_CURRENT, 2.0)):  # fmt: skip
                    self._command(u, M.MAV_CMD_SET_MESSAGE_INTERVAL, (float(mid), 1e6 / hz), now)
            was_armed = u.armed
            u.mode = mode_name(int(msg.custom_mode))
            u.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            if u.mode == "OFFBOARD" and u.start_s is None and not u.ended:
                self._start(u)
            if was_armed and not u.armed and u.start_s is not None and not u.ended:
                u.crash_pending = True  # disarmed in flight: only a crash does that in the SITL
        elif t == "LOCAL_POSITION_NED":
            u.time_s = msg.time_boot_ms / 1000.0
            self.time_s = max(self.time_s, u.time_s)
            u.pos_ned_m = np.array([msg.x, msg.y, msg.z], dtype=float)
            u.speed_m_s = float(math.sqrt(msg.vx**2 + msg.vy**2 + msg.vz**2))
            u.alt_m = float(-msg.z)
            if u.start_s is not None and not u.ended:
                self._sample(u)
        elif t == "DISTANCE_SENSOR":
            if u.rays_m is None:
                u.rays_m = np.full(self.n_rays, msg.max_distance / 100.0)
            if 0 <= msg.id < len(u.rays_m):
                u.rays_m[msg.id] = msg.current_distance / 100.0
                if len(u.track) and int(msg.time_boot_ms) == round(u.track.time_s[-1] * 1000.0) and not u.ended:
                    u.track.ray_dist_m[-1][msg.id] = u.rays_m[msg.id]  # the reading of the sample's own time
        elif t == "MISSION_CURRENT":
            u.mission_seq = int(msg.seq)
        elif t == "EXTENDED_SYS_STATE":
            u.landed_state = int(msg.landed_state)
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if 0 <= msg.seq < len(u.items):
                self.link.send(sysid, u.items[msg.seq])
                u.upload_asked = int(msg.seq)
        elif t == "MISSION_ACK":
            if msg.type == M.MAV_MISSION_ACCEPTED and not u.uploaded:
                u.uploaded = True
                self.events.append(f"UAV {u.index + 1}: mission of {len(u.items)} items accepted")
        elif t == "COMMAND_ACK":
            cmd = int(msg.command)
            if any(c == cmd for c, _ in u.commands):
                u.command_acks[cmd] = u.command_acks.get(cmd, 0) + 1
                if u.command_acks[cmd] >= sum(c == cmd for c, _ in u.commands):
                    u.commands = [(c, p) for c, p in u.commands if c != cmd]
                    u.command_acks.pop(cmd)
        elif t == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("ascii", "replace")
            text = text.rstrip("\x00")
            u.texts.append(text)
            if text.startswith("Collision with") or text.startswith("Geofence: left the world"):
                if text.startswith("Collision with"):
                    u.collisions += 1
                    try:
                        kind = collision_kind(text[len("Collision with ") :])
                    except ValueError:  # a vehicle that words it otherwise: counted, its kind unknown
                        kind = ""
                    u.hit = u.hit or kind
                if u.start_s is not None and not u.ended:
                    u.crash_pending = True
                elif not u.ended:
                    u.crashed = True

    def _drive(self, u: UavState, now: float) -> None:
        """Upload and launch, retried on a simulated-second timer until acknowledged by the state seen."""
        if not u.heard:
            return
        sysid = u.index + 1
        if u.commands and now - u.command_wall_s > self._wall(COMMAND_RETRY_S):
            for cmd, params in u.commands:  # no ACK for some: send those again (lossy links)
                self.link.command(sysid, cmd, *params)
            u.command_acks = {}
            u.command_wall_s = now
        if u.ended:
            if not u.crashed and u.mode != "LOITER" and now - u.hold_wall_s > self._wall(HOLD_RETRY_S):
                self.link.set_mode(sysid, MAIN_AUTO, SUB_LOITER)  # the hold was lost: again
                u.hold_wall_s = now
            return
        if not u.uploaded:
            if now - u.upload_wall_s > self._wall(2.0):
                if u.upload_asked is None:
                    count = M.MAVLink_mission_count_message(sysid, 1, len(u.items), M.MAV_MISSION_TYPE_MISSION)
                    self.link.send(sysid, count)
                else:  # the item asked for last (the vehicle ACKs a repeated last item again)
                    self.link.send(sysid, u.items[u.upload_asked])
                u.upload_wall_s = now
            return
        known = u.landed_state is not None or u.pos_ned_m is not None
        if self.cfg.launch and not u.launched and known:
            if u.landed_state is not None:
                flying = u.armed and u.landed_state == M.MAV_LANDED_STATE_IN_AIR
            else:
                flying = u.armed and u.alt_m > 5.0
            if u.mode in ("TAKEOFF", "OFFBOARD") or flying:
                u.launched = True
                if flying and u.launch_wall_s == -math.inf:
                    self.events.append(f"UAV {u.index + 1}: in the air already ({u.mode}): no takeoff")
            elif now - u.launch_wall_s > self._wall(1.0):
                if not u.armed:
                    self.link.command(sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                self.link.command(sysid, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, u.takeoff_amsl_m)
                u.launch_wall_s = now
        # keep the vehicle's current item in step with the course (a lost MISSION_SET_CURRENT is resent)
        if u.start_s is not None and not u.ended:
            want = min(int(self.course.next_index[u.index]), len(u.items) - 1)
            if u.mission_seq != want and now - u.set_current_wall_s > self._wall(0.5):
                self.link.send(sysid, M.MAVLink_mission_set_current_message(sysid, 1, want))
                u.set_current_wall_s = now
                self.set_current_sent[u.index] = want

    def _command(self, u: UavState, cmd: int, params: tuple[float, ...], now: float) -> None:
        """Send a command now and keep it until its COMMAND_ACK (re-sent by :meth:`_drive`)."""
        self.link.command(u.index + 1, cmd, *params)
        if not u.commands:
            u.command_wall_s = now
        u.commands.append((cmd, params))

    def _start(self, u: UavState) -> None:
        u.start_s = u.time_s
        self.course.last_reach_s[u.index] = u.time_s
        self.events.append(f"UAV {u.index + 1}: OFFBOARD at t={u.time_s:.1f} s: episode starts")
        if u.pos_ned_m is not None:
            self._sample(u)

    def _sample(self, u: UavState) -> None:
        assert u.pos_ned_m is not None
        # a second reading of the same time (a stream asked for again answers at once) is dropped
        rng = self.scn.sensors.rays.range_m
        rays = u.rays_m if u.rays_m is not None else np.full(self.n_rays, rng)
        u.track.record(u.time_s, u.pos_ned_m, int(self.course.next_index[u.index]), rays)

    def _sequence(self, now: float) -> None:
        """CourseProgress over the latest positions of the UAVs in their episode."""
        active = np.array([u.start_s is not None and not u.ended and u.pos_ned_m is not None for u in self.uavs])
        if not active.any():
            return
        pos = np.stack([u.pos_ned_m if u.pos_ned_m is not None else np.zeros(3) for u in self.uavs])
        prev = self.course._prev
        if prev is not None:
            # UAVs not in their episode keep a zero-length segment (no reach before their start)
            pos = np.where(active[:, None], pos, prev)
        for ev in self.course.update(self.time_s, pos, active=active):
            u = self.uavs[ev.uav]
            label = "goal" if ev.is_goal else f"checkpoint {ev.index + 1}"
            self.events.append(f"UAV {ev.uav + 1}: {label} at t={ev.time_s - (u.start_s or 0.0):.1f} s")
            if len(u.track):
                u.track.segment[-1] = int(self.course.next_index[ev.uav])
            if not ev.is_goal:
                self.link.send(ev.uav + 1, M.MAVLink_mission_set_current_message(ev.uav + 1, 1, ev.index + 1))
                u.set_current_wall_s = now
                self.set_current_sent[ev.uav] = ev.index + 1
        for u in self.uavs:
            i = u.index
            if u.ended or u.start_s is None:
                continue
            if self.course.done[i]:
                self._end(u, "done")
            elif self.course.timed_out[i]:
                self._end(u, "stuck")
            elif u.time_s - u.start_s >= self.limit_s:
                self._end(u, "timeout")

    def _end(self, u: UavState, outcome: Outcome) -> None:
        u.ended = True
        u.outcome = outcome
        if outcome == "crashed":
            u.crashed = True
        else:
            self.link.set_mode(u.index + 1, MAIN_AUTO, SUB_LOITER)  # hold: also releases its offboard pilot
            u.hold_wall_s = self.hold_clock_s
        self.events.append(f"UAV {u.index + 1}: {outcome}")

    def end_all(self, outcome: Outcome = "timeout") -> None:
        """End every UAV still running (wall-clock limit, interruption)."""
        for u in self.uavs:
            if not u.ended:
                self._end(u, outcome if u.start_s is not None else "running")

    # --- results ---

    def trajectories(self) -> list[Trajectory]:
        """One :class:`Trajectory` per UAV (a UAV that never started has its last position only)."""
        out = []
        targets = self.course.targets_ned_m
        for u in self.uavs:
            last = u.pos_ned_m if u.pos_ned_m is not None else np.zeros(3)
            out.append(
                u.track.trajectory(
                    targets[u.index, -1], u.outcome, self.course.reached_s[u.index], u.collisions,
                    last_time_s=u.time_s, last_pos_m=last, ray_range_m=self.scn.sensors.rays.range_m,
                    n_rays=self.n_rays, hit=u.hit,
                )
            )  # fmt: skip
        return out

    def rows(self) -> list[dict[str, Any]]:
        """Per UAV: what the live view shows."""
        k = self.course.n_checkpoints + 1
        out = []
        for u in self.uavs:
            out.append(
                {
                    "uav": u.index + 1,
                    "progress": f"{min(int(self.course.next_index[u.index]), k)}/{k}",
                    "mode": u.mode if u.heard else "-",
                    "alt_m": u.alt_m,
                    "speed_m_s": u.speed_m_s,
                    "t_s": (u.time_s - u.start_s) if u.start_s is not None else 0.0,
                    "state": u.outcome if u.ended else ("flying" if u.start_s is not None else "launching"),
                }
            )
        return out
