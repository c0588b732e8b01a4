"""Policy autopilot: a companion-computer MAVLink client per UAV that flies an exported Course3D policy.

Each :class:`PolicyPilot` talks to one vehicle on its API link (``udpin`` on 14540 + i + K, like
MAVSDK), with its own identity (the vehicle's sysid, compid MAV_COMP_ID_ONBOARD_COMPUTER = 191, as a
PX4 companion computer). Every decision step (the training control rate, 10 Hz of simulated time
by default) it builds the Course3D observation with :func:`flightsim.policy_io.build_observations`
from telemetry, runs the policy, and sends the (yaw_cmd, pitch_cmd) through
:class:`flightsim.policy_io.AttitudeCommander` as SET_ATTITUDE_TARGET: the quaternion, and the thrust
from Course3D's own speed loop (:func:`flightsim.control.airspeed_pid`, the PI on airspeed that
AttitudeSpeedHold flies in-process, run here at the decision rate on VFR_HUD's airspeed), so the speed
sags in a climb over MAVLink exactly as it does in training; body rates ignored. A real PX4 vehicle
needs the thrust in attitude OFFBOARD anyway. With ``PilotConfig.speed_gains = None`` the thrust is
ignored and the vehicle's own speed loop holds FW_AIRSPD_TRIM (set with DO_CHANGE_SPEED).

Inputs (NED about the scenario origin, as the SITL's LOCAL_POSITION_NED):

===================== ======================================================================
observation input     MAVLink source
===================== ======================================================================
position, velocity    LOCAL_POSITION_NED (m, m/s)
roll, pitch, yaw      ATTITUDE (rad)
airspeed              VFR_HUD (m/s; the coordinated-turn relation of the commander)
ray hits              DISTANCE_SENSOR per ray: id = ray index, direction = quaternion applied to
                      body x, distance cm -> m, max_distance = the ray range (the obs divisor)
next checkpoint       the mission item MISSION_CURRENT names (downloaded with MISSION_REQUEST_LIST)
traffic (a policy     ADSB_VEHICLE per other aircraft (:class:`autopilot.traffic.TrafficTable`:
with traffic slots    moved on along its velocity to the decision's time; 2 s without a report: gone)
or uses_traffic)
===================== ======================================================================

The checkpoint comes from the vehicle's current mission item, so any ground station that uploads
the course as a mission and advances it (MISSION_SET_CURRENT) drives the policy.

Life cycle (:class:`Phase`): CONNECTING (no heartbeat yet) -> WAITING (streams requested, mission
downloaded; wait until the vehicle is armed, in the air and holding: AUTO.LOITER after its
takeoff, or POSCTL after an air start, :data:`HOLD_MODES`) -> ENGAGING (the first decision's
setpoint, then DO_SET_MODE OFFBOARD right behind it, in the same decision step; repeated until the
heartbeat shows OFFBOARD) ->
FLYING -> STOPPED (someone else changed the mode, or :meth:`PolicyPilot.stop`: it commands
AUTO.LOITER; after the vehicle's own "offboard lost" failsafe it goes back to WAITING and
re-engages) or STALE (telemetry older than ``stale_s`` of simulated time: it commands AUTO.LOITER
and stops streaming; the vehicle's own offboard-loss failsafe would do the same 0.5 s later).

Clock: the life cycle's timers (stream and mission retries, the wall-clock side of staleness,
OFFBOARD requests) use the clock passed to :meth:`PolicyPilot.poll` (default time.monotonic(),
divided by ``speedup`` where a simulated interval is meant). swarm fly's lockstep loop passes the
simulated time with speedup 1, so the pilot then behaves the same however fast the machine is;
:meth:`~PolicyPilot.prefetch` / :meth:`~PolicyPilot.receive` / :meth:`~PolicyPilot.advance` split
poll so the loop can decode while the SITL steps and act only between steps.

No torch, gymnasium or training code here (tests/test_layering.py): the policy is any callable
obs (M, obs_dim) float32 -> actions (M, 2); :func:`load_onnx_policy` reads
an exported policy with :mod:`deploy.onnx_policy` (onnxruntime + numpy only).
"""

from __future__ import annotations

import dataclasses
import enum
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

from autopilot.geo import LocalGeodetic  # noqa: E402
from autopilot.modes import FlightMode, mode_from_custom_mode  # noqa: E402
from autopilot.traffic import ICAO_BASE, TrafficTable  # noqa: E402
from deploy.onnx_policy import load_policy  # noqa: E402
from flightsim.control import PID, AttitudeSpeedGains, airspeed_pid  # noqa: E402
from flightsim.geodesy import GeodeticOrigin  # noqa: E402
from flightsim.policy_io import (  # noqa: E402
    ACTION_NAMES,
    AttitudeCommander,
    CommandConfig,
    ObservationConfig,
    build_observations,
    discrete_to_command,
    obs_dim,
    observation_names,
    ray_hits_body_m,
    traffic_in_heading_frame,
    traffic_slots_of,
)
from flightsim.presets import COURSE3D_PRESET, load_sections  # noqa: E402

FloatArray = NDArray[np.float64]
Policy = Callable[[NDArray[np.float32]], NDArray[Any]]

COMPANION_COMPID = int(M.MAV_COMP_ID_ONBOARD_COMPUTER)
"""The pilot's component id (191), as a PX4 companion computer."""
API_BASE_PORT = 14540
"""The pilot's local port for vehicle i: API_BASE_PORT + i + port offset (PX4 SITL layout)."""
DEFAULT_PRESET = COURSE3D_PRESET
"""Course3D's preset (a data file: reading it imports no RL code)."""

# rates the pilot asks for on its own link, Hz of simulated time (set to the decision rate at run time)
_STREAMS = (
    M.MAVLINK_MSG_ID_ATTITUDE,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    M.MAVLINK_MSG_ID_VFR_HUD,
    M.MAVLINK_MSG_ID_DISTANCE_SENSOR,
    M.MAVLINK_MSG_ID_MISSION_CURRENT,
)
HOLD_MODES = (FlightMode.LOITER, FlightMode.POSCTL)
"""The modes the pilot takes a vehicle over from: AUTO.LOITER (after a takeoff), POSCTL (an air start)."""
_ATT_THRUST_MASK = (
    M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
)
_ATT_ONLY_MASK = _ATT_THRUST_MASK | M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE


# --- what the policy is and which spec it must fit ------------------------------------------------


def course3d_spec(n_rays: int = 15, discrete: bool = False, traffic_slots: int = 0) -> dict[str, Any]:
    """Course3D's SpaceSpec fields (as :attr:`flightsim.envs.course3d.Course3DCore.spec`), without the env."""
    return {
        "env": "course3d",
        "obs_dim": obs_dim(n_rays, traffic_slots),
        "act_dim": 2,
        "discrete": bool(discrete),
        "n_choices": 3 if discrete else 0,
        "obs_names": list(observation_names(n_rays, traffic_slots)),
        "act_names": list(ACTION_NAMES),
    }


def load_preset_configs(
    path: str | Path = DEFAULT_PRESET, ray_range_m: float | None = None
) -> tuple[CommandConfig, ObservationConfig]:
    """The [command] and [observation] sections of a Course3D preset file, read as training reads them.

    ray_range_m replaces the observation's ray divisor (Course3D takes it from the scenario).
    Raises flightsim.presets.PresetError on an unknown key or a wrong type.
    """
    parts = load_sections(path, {"command": CommandConfig, "observation": ObservationConfig},
                          ignore=("reward", "episode"))
    cmd: CommandConfig = parts["command"]
    obs: ObservationConfig = parts["observation"]
    if ray_range_m is not None:
        obs = dataclasses.replace(obs, ray_range_m=float(ray_range_m))
    return cmd, obs


def load_onnx_policy(path: str | Path, env_spec: dict[str, Any] | None = None) -> Any:
    """An exported policy (deploy.onnx_policy: onnxruntime + numpy), checked against env_spec."""
    return load_policy(path, env_spec)


def guidance_weights(n_rays: int = 15, yaw_gain: float = 3.0, pitch_gain: float = 2.5) -> tuple[FloatArray, FloatArray]:
    """W (obs_dim, 2), b (2,) of a hand-made linear guidance policy ``tanh(obs @ W + b)``.

    yaw_cmd = tanh(yaw_gain * cp_dir_y) turns towards the checkpoint (heading frame: y right);
    pitch_cmd = tanh(pitch_gain * (vel_z * V_scale / 23 - cp_dir_z)) drives the climb rate towards
    the checkpoint's direction (z down). Not learned and blind to obstacles: a stand-in for a trained
    actor in tests (exported as a tiny ONNX graph). ``--policy scripted`` flies the baseline with
    avoidance, :class:`flightsim.avoidance.AvoidancePilot`, instead.
    """
    names = observation_names(n_rays)
    w = np.zeros((len(names), 2))
    b = np.zeros(2)
    ix = {n: k for k, n in enumerate(names)}
    w[ix["cp_dir_y"], 0] = yaw_gain
    w[ix["vel_z"], 1] = pitch_gain * ObservationConfig().velocity_scale_m_s / 23.0
    w[ix["cp_dir_z"], 1] = -pitch_gain
    return w, b


class GuidancePolicy:
    """The linear guidance of :func:`guidance_weights` as a policy callable (numpy; 'scripted')."""

    def __init__(self, n_rays: int = 15) -> None:
        self.w, self.b = guidance_weights(n_rays)
        self.spec = course3d_spec(n_rays)

    def __call__(self, obs: NDArray[Any]) -> NDArray[np.float32]:
        x = np.asarray(obs, dtype=np.float64)
        return np.tanh(x @ self.w + self.b).astype(np.float32)


# --- telemetry -> observation -----------------------------------------------------------------------


def ray_direction_from_quaternion(q_wxyz: Any) -> FloatArray:
    """(3,) unit body-frame direction of a DISTANCE_SENSOR's custom orientation: q applied to body x."""
    w, x, y, z = (float(v) for v in q_wxyz)
    n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)])


@dataclass
class Telemetry:
    """The latest readings of one vehicle; times are simulated seconds (time_boot_ms), wall in monotonic s."""

    n_rays: int
    pos_ned_m: FloatArray | None = None
    vel_ned_m_s: FloatArray | None = None
    euler_rad: FloatArray | None = None
    airspeed_m_s: float | None = None
    ray_dist_m: FloatArray = field(init=False)
    """(R,) distances, m (NaN until a reading arrived)."""
    ray_dirs_body: FloatArray = field(init=False)
    """(R, 3) unit body-frame directions from the readings' quaternions."""
    ray_range_m: float | None = None
    t_pos_s: float = -math.inf
    t_att_s: float = -math.inf
    t_ray_s: FloatArray = field(init=False)
    wall_pos_s: float = -math.inf
    wall_att_s: float = -math.inf
    mode: FlightMode | None = None
    armed: bool = False
    in_air: bool = False
    mission_seq: int = -1
    mission_total: int = -1
    traffic: TrafficTable = field(default_factory=TrafficTable)
    """The other aircraft heard of (ADSB_VEHICLE), stamped with the newest pose reading's time."""

    def __post_init__(self) -> None:
        self.ray_dist_m = np.full(self.n_rays, np.nan)
        self.ray_dirs_body = np.zeros((self.n_rays, 3))
        self.t_ray_s = np.full(self.n_rays, -math.inf)

    @property
    def time_s(self) -> float:
        """Simulated time of the newest pose reading, s."""
        return max(self.t_pos_s, self.t_att_s)

    def update(self, msg: Any, wall_s: float) -> None:
        """Fold one message in."""
        t = msg.get_type()
        if t == "LOCAL_POSITION_NED":
            self.pos_ned_m = np.array([msg.x, msg.y, msg.z], dtype=float)
            self.vel_ned_m_s = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
            self.t_pos_s, self.wall_pos_s = msg.time_boot_ms / 1000.0, wall_s
        elif t == "ATTITUDE":
            self.euler_rad = np.array([msg.roll, msg.pitch, msg.yaw], dtype=float)
            self.t_att_s, self.wall_att_s = msg.time_boot_ms / 1000.0, wall_s
        elif t == "VFR_HUD":
            self.airspeed_m_s = float(msg.airspeed)
        elif t == "DISTANCE_SENSOR":
            k = int(msg.id)
            if 0 <= k < self.n_rays:
                self.ray_dist_m[k] = msg.current_distance / 100.0
                self.ray_range_m = msg.max_distance / 100.0
                if int(msg.orientation) == M.MAV_SENSOR_ROTATION_CUSTOM:
                    self.ray_dirs_body[k] = ray_direction_from_quaternion(msg.quaternion)
                self.t_ray_s[k] = msg.time_boot_ms / 1000.0
        elif t == "HEARTBEAT":
            self.mode = mode_from_custom_mode(int(msg.custom_mode))
            self.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        elif t == "EXTENDED_SYS_STATE":
            self.in_air = int(msg.landed_state) == M.MAV_LANDED_STATE_IN_AIR
        elif t == "MISSION_CURRENT":
            self.mission_seq, self.mission_total = int(msg.seq), int(msg.total)
        elif t == "ADSB_VEHICLE":
            self.traffic.update(msg, self.time_s)

    def complete(self) -> bool:
        """True once pose, velocity, attitude and every ray have a reading."""
        return (
            self.pos_ned_m is not None
            and self.euler_rad is not None
            and bool(np.all(np.isfinite(self.ray_dist_m)))
        )


def observation_from_telemetry(
    tel: Telemetry,
    checkpoint_ned_m: FloatArray,
    config: ObservationConfig | None = None,
    traffic_ned: tuple[FloatArray, FloatArray] | None = None,
) -> NDArray[np.float32]:
    """(obs_dim,) Course3D observation from telemetry: the shared builder on the MAVLink readings.

    The ray divisor is the sensors' max_distance when config leaves the default (Course3D sets it
    from the scenario's ray range, which is what DISTANCE_SENSOR.max_distance carries).
    traffic_ned: (positions (J, 3) NED m, velocities (J, 3) NED m/s) of the aircraft heard of, for
    an observation with traffic slots (:meth:`autopilot.traffic.TrafficTable.states_ned`).
    """
    assert tel.pos_ned_m is not None and tel.vel_ned_m_s is not None and tel.euler_rad is not None
    cfg = config if config is not None else ObservationConfig()
    hits = ray_hits_body_m(tel.ray_dist_m, tel.ray_dirs_body)
    tp, tv = traffic_ned if traffic_ned is not None else (None, None)
    return build_observations(
        tel.vel_ned_m_s, tel.pos_ned_m, tel.euler_rad, np.asarray(checkpoint_ned_m, float), hits, cfg, np.float32,
        traffic_pos_ned_m=None if tp is None else tp[None], traffic_vel_ned_m_s=None if tv is None else tv[None],
    )  # fmt: skip


# --- the pilot ---------------------------------------------------------------------------------------


class Phase(enum.Enum):
    CONNECTING = "connecting"
    WAITING = "waiting"
    ENGAGING = "engaging"
    FLYING = "flying"
    STALE = "stale"
    STOPPED = "stopped"


@dataclass
class PilotConfig:
    """How one policy autopilot runs."""

    index: int = 0
    """Vehicle index i (sysid i + 1; local port API_BASE_PORT + i + port_offset)."""
    port_offset: int = 0
    host: str = "127.0.0.1"
    decision_hz: float = 10.0
    """Policy rate, Hz of simulated time (Course3D's control_hz: one decision per 0.1 s)."""
    speedup: float = 1.0
    """The SITL's real-time factor (wall-clock timers are divided by it; 1 when the clock given to
    :meth:`PolicyPilot.poll` is the simulated time, as in swarm fly's lockstep loop)."""
    stale_s: float = 0.5
    """Observations older than this (simulated s) make the pilot loiter (= COM_OF_LOSS_T)."""
    origin: GeodeticOrigin | None = None
    """Scenario origin (LOCAL_POSITION_NED's); None: derived from HOME_POSITION (x, y, z + lat/lon/alt)."""
    command: CommandConfig = field(default_factory=CommandConfig)
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    n_rays: int = 15
    discrete: bool = False
    """The policy returns choices {0, 1, 2} per component instead of [-1, 1]."""
    speed_gains: AttitudeSpeedGains | None = field(default_factory=AttitudeSpeedGains)
    """The speed loop whose throttle goes out as the setpoint's thrust (Course3D's, as in-process: PI on
    the airspeed error to ``command.airspeed_cmd_m_s``, integral from the throttle trim at each takeover);
    None: the thrust field is ignored and the vehicle holds its own airspeed setpoint."""


class PolicyPilot:
    """One vehicle's policy autopilot; call :meth:`poll` often (it never blocks) from one loop."""

    def __init__(self, policy: Policy, config: PilotConfig, connection: Any | None = None) -> None:
        self.policy = policy
        self.cfg = config
        self.sysid = config.index + 1
        port = API_BASE_PORT + config.index + config.port_offset
        self.conn = connection or mavutil.mavlink_connection(
            f"udpin:{config.host}:{port}", source_system=self.sysid, source_component=COMPANION_COMPID
        )
        self.tel = Telemetry(config.n_rays, traffic=TrafficTable(own_icao=ICAO_BASE + self.sysid))
        self.commander = AttitudeCommander(config.command, 1)
        self.speed_pid: PID | None = airspeed_pid(config.speed_gains) if config.speed_gains is not None else None
        self.thrust = math.nan
        """The thrust [0, 1] sent with the setpoints (NaN before the first decision or without a speed loop)."""
        self.phase = Phase.CONNECTING
        self.items_ned_m: list[FloatArray] = []
        """The downloaded mission's positions (K, 3) NED m about the scenario origin."""
        self._dl: dict[int, FloatArray] = {}
        self._dl_count = -1
        self._dl_wall_s = -math.inf
        self._home: tuple[FloatArray, LocalGeodetic] | None = None
        self._geo = LocalGeodetic(config.origin) if config.origin is not None else None
        self._next_decision_s = -math.inf
        self._last_cmd_wall_s = -math.inf
        self._streams_wall_s = -math.inf
        self._pending: list[Any] = []
        """Decoded by :meth:`prefetch`, not handled yet."""
        self.last_obs: NDArray[np.float32] | None = None
        self.last_action: FloatArray | None = None
        self.decisions = 0
        self.reengagements = 0
        """Times the pilot took the vehicle back after the vehicle's offboard-loss failsafe."""

    # --- io ---

    def _wall_scale(self, sim_s: float) -> float:
        """A simulated interval as wall seconds (at least 20 ms: pacing jitter)."""
        return max(sim_s / max(self.cfg.speedup, 1e-6), 0.02)

    def _command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(self.sysid, 1, cmd, 0, *p)

    def _set_mode(self, mode: FlightMode) -> None:
        main, sub = mode.value
        self._command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    def _request_streams(self) -> None:
        interval_us = 1e6 / self.cfg.decision_hz
        traffic = (M.MAVLINK_MSG_ID_ADSB_VEHICLE,) if self._hears_traffic() else ()
        for mid in (*_STREAMS, *traffic):
            self._command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, interval_us)
        self._command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)

    def poll(self, wall_s: float | None = None) -> None:
        """Read everything waiting, then advance the life cycle (and decide when a step is due).

        wall_s: the clock of the pilot's timers (retries, staleness), s; default time.monotonic().
        swarm fly's lockstep loop passes the simulated time (and a speedup of 1): then every timer
        is a simulated-time timer and the pilot's behaviour does not depend on the machine's speed.
        """
        now = time.monotonic() if wall_s is None else wall_s
        self.receive(now)
        self.advance(now)

    def prefetch(self) -> int:
        """Read and decode every datagram waiting (never blocks); the messages wait, in arrival order,
        for :meth:`receive`. swarm fly decodes while the SITL steps and acts only after its DONE.

        The connection's raw datagrams go straight to its parser (mavutil's per-message bookkeeping
        in recv_match cost more than the decoding, for 20 messages per UAV and decision).
        """
        n = 0
        while data := self.conn.recv():
            try:
                msgs = self.conn.mav.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - the connection's dialect's MAVError: a bad datagram is dropped
                continue
            for m in msgs:
                if m.get_type() != "BAD_DATA":
                    self._pending.append(m)
                    n += 1
        return n

    def receive(self, wall_s: float | None = None) -> int:
        """Read every message waiting (never blocks) and fold it in; returns how many were this vehicle's."""
        now = time.monotonic() if wall_s is None else wall_s
        self.prefetch()
        msgs, self._pending = self._pending, []
        n = 0
        for msg in msgs:
            if msg.get_srcSystem() != self.sysid or msg.get_srcComponent() != 1:
                continue
            self._on_message(msg, now)
            n += 1
        return n

    def advance(self, wall_s: float | None = None) -> None:
        """Advance the life cycle on what was received (decide, and send, when a decision is due)."""
        self._advance(time.monotonic() if wall_s is None else wall_s)

    @property
    def streaming(self) -> bool:
        """True while the pilot streams setpoints (ENGAGING or FLYING): it needs every decision's telemetry."""
        return self.phase in (Phase.ENGAGING, Phase.FLYING)

    def _on_message(self, msg: Any, now: float) -> None:
        t = msg.get_type()
        self.tel.update(msg, now)
        if t == "HOME_POSITION":
            h = np.array([msg.x, msg.y, msg.z], dtype=float)
            org = GeodeticOrigin(
                lat_deg=msg.latitude * 1e-7, lon_deg=msg.longitude * 1e-7, alt_m=msg.altitude / 1000.0
            )
            self._home = (h, LocalGeodetic(org))
        elif t == "STATUSTEXT" and "offboard lost" in str(msg.text) and self.phase != Phase.CONNECTING:
            # the vehicle's own setpoint-loss failsafe (this loop stalled): fly again once data is fresh
            self.phase = Phase.WAITING
            self.reengagements += 1
        elif t == "MISSION_COUNT" and self._dl_count < 0 <= self._dl_wall_s:
            self._dl_count = int(msg.count)
            self._dl = {}
            self._request_next_item(now)
        elif t in ("MISSION_ITEM_INT", "MISSION_ITEM") and self._dl_count >= 0:
            scale = 1e-7 if t == "MISSION_ITEM_INT" else 1.0
            self._dl[int(msg.seq)] = self._item_ned(msg.x * scale, msg.y * scale, float(msg.z), int(msg.frame))
            self._request_next_item(now)

    def _item_ned(self, lat_deg: float, lon_deg: float, alt_m: float, frame: int) -> FloatArray:
        rel = frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        if self._geo is not None:
            amsl = alt_m + (self._home_amsl() if rel else 0.0)
            return self._geo.lla_to_ned(lat_deg, lon_deg, amsl)
        assert self._home is not None
        h, g = self._home
        amsl = alt_m + (g.origin.alt_m if rel else 0.0)
        return h + g.lla_to_ned(lat_deg, lon_deg, amsl)

    def _home_amsl(self) -> float:
        if self._home is None:
            return 0.0
        return self._home[1].origin.alt_m

    def _request_next_item(self, now: float) -> None:
        missing = [k for k in range(self._dl_count) if k not in self._dl]
        if not missing:
            self.items_ned_m = [self._dl[k] for k in range(self._dl_count)]
            self.conn.mav.mission_ack_send(self.sysid, 1, M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_TYPE_MISSION)
            self._dl_count = -1
            self._dl_wall_s = -math.inf
            return
        self.conn.mav.mission_request_int_send(self.sysid, 1, missing[0], M.MAV_MISSION_TYPE_MISSION)
        self._dl_wall_s = now

    def _want_mission(self, now: float) -> None:
        """(Re)download the mission when the vehicle's item count differs from ours; retry every 1 s wall."""
        tel = self.tel
        if tel.mission_total <= 0 or tel.mission_total == len(self.items_ned_m):
            return
        if self._geo is None and self._home is None:
            if now - self._streams_wall_s > 1.0:
                self._command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
                self._streams_wall_s = now
            return
        if now - self._dl_wall_s > 1.0:
            self._dl_count = -1
            self._dl_wall_s = now
            self.conn.mav.mission_request_list_send(self.sysid, 1, M.MAV_MISSION_TYPE_MISSION)

    # --- life cycle ---

    def checkpoint_ned_m(self) -> FloatArray | None:
        """(3,) the current mission item's position, NED m, or None without a mission."""
        k = self.tel.mission_seq
        if not self.items_ned_m or k < 0:
            return None
        return self.items_ned_m[min(k, len(self.items_ned_m) - 1)]

    def _fresh(self, now: float) -> bool:
        tel = self.tel
        wall_lim = self._wall_scale(self.cfg.stale_s)
        if now - tel.wall_pos_s > wall_lim or now - tel.wall_att_s > wall_lim:
            return False
        # every input within stale_s of simulated time of the newest one (a stalled stream shows here)
        t = tel.time_s
        return t - min(tel.t_pos_s, tel.t_att_s, float(tel.t_ray_s.min())) <= self.cfg.stale_s

    def _advance(self, now: float) -> None:
        tel, ph = self.tel, self.phase
        if ph == Phase.CONNECTING:
            if tel.mode is not None:
                self._request_streams()
                self._streams_wall_s = now
                self.phase = Phase.WAITING
            return
        if ph in (Phase.STALE, Phase.STOPPED):
            return
        self._want_mission(now)
        if ph == Phase.WAITING:
            if tel.pos_ned_m is None and now - self._streams_wall_s > 2.0:
                self._request_streams()  # the first requests were lost (or the vehicle restarted)
                self._streams_wall_s = now
            ready = tel.armed and tel.in_air and tel.mode in HOLD_MODES and tel.complete()
            if not (ready and self.checkpoint_ned_m() is not None and self._fresh(now)):
                return
            assert tel.euler_rad is not None
            self.commander.reset(yaw_rad=tel.euler_rad[2])
            if self.speed_pid is not None:
                assert self.cfg.speed_gains is not None
                self.speed_pid.reset(self.cfg.speed_gains.throttle_trim)  # as an episode's hold starts
            self._command(M.MAV_CMD_DO_CHANGE_SPEED, 0, self.cfg.command.airspeed_cmd_m_s, -1)
            self.phase = Phase.ENGAGING
            self._engage_wall_s = -math.inf
            self._next_decision_s = -math.inf
            ph = Phase.ENGAGING  # on to the first decision now: the takeover is in the step it got ready
        # ENGAGING or FLYING: stream setpoints
        if not self._fresh(now):
            self._set_mode(FlightMode.LOITER)
            self.phase = Phase.STALE
            return
        if ph == Phase.ENGAGING:
            if tel.mode == FlightMode.OFFBOARD:
                self.phase = Phase.FLYING
        elif tel.mode != FlightMode.OFFBOARD:
            self.phase = Phase.STOPPED  # the ground station (or a failsafe) took the vehicle over
            return
        if tel.time_s >= self._next_decision_s - 1e-6:
            self._decide(now)
        elif now - self._last_cmd_wall_s > self._wall_scale(0.2):
            self._send_setpoint(now)  # keep the stream alive if telemetry times stall briefly
        if self.phase == Phase.ENGAGING and now - self._engage_wall_s > self._wall_scale(0.3) and self.decisions > 0:
            # OFFBOARD needs setpoints streaming: right behind the decision's setpoint (the vehicle
            # handles both in order, so the mode change takes effect with this decision)
            self._set_mode(FlightMode.OFFBOARD)
            self._engage_wall_s = now

    def _decide(self, now: float) -> None:
        tel = self.tel
        cp = self.checkpoint_ned_m()
        assert cp is not None and tel.euler_rad is not None
        cfg = self.cfg
        obs_cfg = cfg.observation
        if tel.ray_range_m is not None and obs_cfg.ray_range_m != tel.ray_range_m:
            obs_cfg = dataclasses.replace(obs_cfg, ray_range_m=tel.ray_range_m)
        obs = observation_from_telemetry(tel, cp, obs_cfg, self._traffic_ned() if obs_cfg.traffic_slots else None)
        # a pilot that flies around the other aircraft (the scripted one) gets what ADS-B In heard
        policy: Any = self.policy
        tr = {"traffic": self._traffic()} if getattr(policy, "uses_traffic", False) else {}
        a = np.asarray(policy(obs[None], **tr), dtype=float).reshape(-1)
        cmd = discrete_to_command(a.astype(np.int64)) if cfg.discrete else np.clip(a, -1.0, 1.0)
        dt = 1.0 / cfg.decision_hz
        self._sp = self.commander.update(
            cmd[0:1], cmd[1:2], dt, airspeed_m_s=tel.airspeed_m_s, yaw_rad=tel.euler_rad[2:3]
        )
        if self.speed_pid is not None and tel.airspeed_m_s is not None:
            self.thrust = self.speed_pid.update(cfg.command.airspeed_cmd_m_s - tel.airspeed_m_s, dt)
        self.last_obs, self.last_action = obs, cmd
        self.decisions += 1
        # the next decision on the simulated-time grid (no drift when telemetry arrives late)
        self._next_decision_s = max(self._next_decision_s + dt, tel.time_s + 0.5 * dt)
        self._send_setpoint(now)

    def _hears_traffic(self) -> bool:
        """Whether the policy needs ADSB_VEHICLE: its observation has traffic slots, or it flies around traffic."""
        return self.cfg.observation.traffic_slots > 0 or bool(getattr(self.policy, "uses_traffic", False))

    def _traffic_ned(self) -> tuple[FloatArray, FloatArray]:
        """(positions (J, 3) NED m, velocities (J, 3) NED m/s) of the aircraft heard of, at the telemetry's time."""
        tel = self.tel
        amsl = M.MAV_FRAME_GLOBAL  # ADSB_VEHICLE's geometric altitude: above mean sea level
        return tel.traffic.states_ned(tel.time_s, lambda lat, lon, alt: self._item_ned(lat, lon, alt, amsl))

    def _traffic(self) -> FloatArray:
        """(1, K, 6) the aircraft heard of, in this UAV's heading frame (:func:`traffic_in_heading_frame`)."""
        tel = self.tel
        assert tel.pos_ned_m is not None and tel.euler_rad is not None
        pos, vel = self._traffic_ned()
        return traffic_in_heading_frame(tel.pos_ned_m[None], tel.euler_rad[None], pos[None], vel[None])

    def _send_setpoint(self, now: float) -> None:
        q = self._sp.quaternion_wxyz()[0]
        t_ms = int(max(self.tel.time_s, 0.0) * 1000) & 0xFFFFFFFF
        with_thrust = math.isfinite(self.thrust)
        mask, thrust = (_ATT_THRUST_MASK, self.thrust) if with_thrust else (_ATT_ONLY_MASK, 0.0)
        self.conn.mav.set_attitude_target_send(
            t_ms, self.sysid, 1, mask, [float(x) for x in q], 0.0, 0.0, 0.0, float(thrust)
        )
        self._last_cmd_wall_s = now

    def stop(self) -> None:
        """Stop cleanly: a flying vehicle is put in AUTO.LOITER, and no more setpoints are sent."""
        if self.phase in (Phase.ENGAGING, Phase.FLYING):
            self._set_mode(FlightMode.LOITER)
        self.phase = Phase.STOPPED

    def close(self) -> None:
        self.conn.close()


def make_pilots(
    policy: Policy,
    count: int,
    port_offset: int = 0,
    speedup: float = 1.0,
    origin: GeodeticOrigin | None = None,
    ray_range_m: float | None = None,
    n_rays: int = 15,
    discrete: bool = False,
    preset: str | Path = DEFAULT_PRESET,
    decision_hz: float = 10.0,
) -> list[PolicyPilot]:
    """One :class:`PolicyPilot` per vehicle 0..count-1, sharing the policy and Course3D's preset.

    A policy with a memory (one that has ``fork(uav)``, as the scripted
    :class:`flightsim.avoidance.AvoidancePilot`) gives each vehicle its own fork, told the vehicle's
    fleet index (per-UAV state such as the scripted pilot's scan phase follows it, as in-process):
    the pilots call it one vehicle at a time. A policy whose observation names hold traffic slots
    (``nbr{i}_seen``) gets that many, built from ADSB_VEHICLE.
    """
    cmd, obs = load_preset_configs(preset, ray_range_m)
    spec = getattr(policy, "spec", None)
    obs = dataclasses.replace(obs, traffic_slots=traffic_slots_of((spec or {}).get("obs_names") or ()))
    fork = getattr(policy, "fork", None)
    return [
        PolicyPilot(
            fork(i) if callable(fork) else policy,
            PilotConfig(
                index=i, port_offset=port_offset, speedup=speedup, origin=origin, command=cmd, observation=obs,
                n_rays=n_rays, discrete=discrete, decision_hz=decision_hz,
            ),
        )  # fmt: skip
        for i in range(count)
    ]


__all__ = [
    "COMPANION_COMPID",
    "GuidancePolicy",
    "HOLD_MODES",
    "Phase",
    "PilotConfig",
    "PolicyPilot",
    "Telemetry",
    "course3d_spec",
    "guidance_weights",
    "load_onnx_policy",
    "load_preset_configs",
    "make_pilots",
    "observation_from_telemetry",
    "ray_direction_from_quaternion",
]
