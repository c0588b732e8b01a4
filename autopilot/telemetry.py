"""Telemetry: message builders from a vehicle's estimate and per-link streams at configurable rates.

Every builder reports the *estimate* (the EKF), except GPS_RAW_INT (the raw receiver fix, as on a
real autopilot) and HIL_STATE_QUATERNION, the debug stream of the true state (off by default; turn
it on with SET_MESSAGE_INTERVAL or ask for one with REQUEST_MESSAGE). Rates are in simulation time:
with ``--speedup X`` a 10 Hz stream arrives 10 X times per wall-clock second.

Range rays: each of the scenario's rays (15 by default) is one DISTANCE_SENSOR per stream tick,
``id`` = ray index, ``orientation`` = MAV_SENSOR_ROTATION_CUSTOM with the ray's direction in the
``quaternion`` field (the rotation taking the body x axis onto the ray), distances in cm.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink

from autopilot.traffic import FLAGS as ADSB_FLAGS
from autopilot.traffic import ICAO_BASE
from autopilot.wire import Encoded, packer, truncate
from flightsim.constants import G_M_S2

if TYPE_CHECKING:
    from autopilot.vehicle import Vehicle

M = mavlink
FloatArray = NDArray[np.float64]
U16_MAX = 65535

SENSORS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | M.MAV_SYS_STATUS_AHRS
    | M.MAV_SYS_STATUS_SENSOR_BATTERY
    | M.MAV_SYS_STATUS_PREARM_CHECK
)
"""SYS_STATUS bits present, enabled and healthy (no magnetometer, no RC receiver are simulated)."""

CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)


def _time_ms(v: Vehicle) -> int:
    return int(v.time_s * 1000) & 0xFFFFFFFF


def _time_us(v: Vehicle) -> int:
    return int(v.time_s * 1e6)


def _lla(v: Vehicle, pos_ned_m: FloatArray) -> tuple[int, int, float]:
    lat, lon, alt = v.ned_to_lla(pos_ned_m)
    return int(round(lat * 1e7)), int(round(lon * 1e7)), alt


def heartbeat(v: Vehicle) -> Any:
    base = v.mode.base_mode_flags | (M.MAV_MODE_FLAG_SAFETY_ARMED if v.armed else 0)
    if v.terminated:
        state = M.MAV_STATE_FLIGHT_TERMINATION
    elif v.crashed:
        state = M.MAV_STATE_EMERGENCY
    elif v.armed:
        state = M.MAV_STATE_ACTIVE
    else:
        state = M.MAV_STATE_STANDBY
    return M.MAVLink_heartbeat_message(
        type=M.MAV_TYPE_FIXED_WING, autopilot=M.MAV_AUTOPILOT_PX4, base_mode=base,
        custom_mode=v.mode.custom_mode, system_status=state, mavlink_version=3,
    )  # fmt: skip


def sys_status(v: Vehicle) -> Any:
    b = v.battery
    health = SENSORS if not v.crashed else SENSORS & ~M.MAV_SYS_STATUS_PREARM_CHECK
    return M.MAVLink_sys_status_message(
        onboard_control_sensors_present=SENSORS, onboard_control_sensors_enabled=SENSORS,
        onboard_control_sensors_health=health, load=200,
        voltage_battery=int(b.cell_voltage_v * b.cells * 1000), current_battery=int(b.current_a * 100),
        battery_remaining=int(b.remaining * 100), drop_rate_comm=0, errors_comm=0,
        errors_count1=0, errors_count2=0, errors_count3=0, errors_count4=0,
    )  # fmt: skip


def extended_sys_state(v: Vehicle) -> Any:
    if v.landed or v.crashed:
        landed = M.MAV_LANDED_STATE_ON_GROUND
    elif v.landing:
        landed = M.MAV_LANDED_STATE_LANDING
    elif v.mode.px4_name == "AUTO.TAKEOFF":
        landed = M.MAV_LANDED_STATE_TAKEOFF
    else:
        landed = M.MAV_LANDED_STATE_IN_AIR
    return M.MAVLink_extended_sys_state_message(vtol_state=M.MAV_VTOL_STATE_UNDEFINED, landed_state=landed)


def home_position(v: Vehicle) -> Any:
    lat, lon, alt = _lla(v, v.home_ned_m)
    h = v.home_ned_m
    return M.MAVLink_home_position_message(
        latitude=lat, longitude=lon, altitude=int(alt * 1000), x=float(h[0]), y=float(h[1]), z=float(h[2]),
        q=[1.0, 0.0, 0.0, 0.0], approach_x=0.0, approach_y=0.0, approach_z=0.0, time_usec=_time_us(v),
    )  # fmt: skip


# the 10 Hz / 5 Hz streams are packed without pymavlink message objects (autopilot.wire.packer;
# fields in the constructor's order, as the pymavlink class documents them)
_pack_attitude = packer(M.MAVLink_attitude_message)
_pack_attitude_quaternion = packer(M.MAVLink_attitude_quaternion_message)
_pack_global_position_int = packer(M.MAVLink_global_position_int_message)
_pack_local_position_ned = packer(M.MAVLink_local_position_ned_message)
_pack_vfr_hud = packer(M.MAVLink_vfr_hud_message)
_pack_altitude = packer(M.MAVLink_altitude_message)
_NO_OFFSET_Q = (0.0, 0.0, 0.0, 0.0)


def attitude(v: Vehicle) -> Encoded:
    e = v.estimate
    r, p, y = e.euler_rad
    y = (y + math.pi) % (2 * math.pi) - math.pi
    wx, wy, wz = e.rates_rad_s.tolist()
    return _pack_attitude(_time_ms(v), r, p, y, wx, wy, wz)


def attitude_quaternion(v: Vehicle) -> Encoded:
    e = v.estimate
    q0, q1, q2, q3 = e.quat.tolist()
    wx, wy, wz = e.rates_rad_s.tolist()
    return _pack_attitude_quaternion(_time_ms(v), q0, q1, q2, q3, wx, wy, wz, _NO_OFFSET_Q)


def global_position_int(v: Vehicle) -> Encoded:
    e = v.estimate
    lat, lon, alt = _lla(v, e.pos_ned_m)
    vn, ve, vd = e.vel_ned_m_s.tolist()
    hdg = int(round(math.degrees(e.euler_rad[2]) * 100)) % 36000
    return _pack_global_position_int(
        _time_ms(v), lat, lon, int(alt * 1000), int((-float(e.pos_ned_m[2]) - v.home_alt_m) * 1000),
        int(vn * 100), int(ve * 100), int(vd * 100), hdg,
    )  # fmt: skip


def local_position_ned(v: Vehicle) -> Encoded:
    e = v.estimate
    pn, pe, pd = e.pos_ned_m.tolist()
    vn, ve, vd = e.vel_ned_m_s.tolist()
    return _pack_local_position_ned(_time_ms(v), pn, pe, pd, vn, ve, vd)


def gps_raw_int(v: Vehicle) -> Any:
    fix = v.last_gps
    pos = fix[0] if fix is not None else v.pad_pos_ned_m
    vel = fix[1] if fix is not None else np.zeros(3)
    lat, lon, alt = _lla(v, pos)
    gs = math.hypot(vel[0], vel[1])
    cog = int(round(math.degrees(math.atan2(vel[1], vel[0])) * 100)) % 36000 if gs > 0.5 else U16_MAX
    return M.MAVLink_gps_raw_int_message(
        time_usec=_time_us(v), fix_type=M.GPS_FIX_TYPE_3D_FIX if fix is not None else M.GPS_FIX_TYPE_NO_FIX,
        lat=lat, lon=lon, alt=int(alt * 1000), eph=80, epv=120, vel=int(gs * 100), cog=cog,
        satellites_visible=14, alt_ellipsoid=int(alt * 1000), h_acc=800, v_acc=1500, vel_acc=100,
        hdg_acc=0, yaw=0,
    )  # fmt: skip


def vfr_hud(v: Vehicle) -> Any:
    e = v.estimate
    _, _, alt = v.ned_to_lla(e.pos_ned_m)
    return M.MAVLink_vfr_hud_message(
        airspeed=float(e.airspeed_m_s), groundspeed=float(math.hypot(e.vel_ned_m_s[0], e.vel_ned_m_s[1])),
        heading=int(round(math.degrees(e.euler_rad[2]))) % 360, throttle=int(round(v.controls[3] * 100)),
        alt=float(alt), climb=float(-e.vel_ned_m_s[2]),
    )  # fmt: skip


def battery_status(v: Vehicle) -> Any:
    b = v.battery
    cells = [int(b.cell_voltage_v * 1000)] * b.cells + [U16_MAX] * (10 - b.cells)
    return M.MAVLink_battery_status_message(
        id=0, battery_function=M.MAV_BATTERY_FUNCTION_ALL, type=M.MAV_BATTERY_TYPE_LIPO, temperature=32767,
        voltages=cells[:10], current_battery=int(b.current_a * 100), current_consumed=int(b.used_mah),
        energy_consumed=-1, battery_remaining=int(b.remaining * 100), time_remaining=0,
        charge_state=M.MAV_BATTERY_CHARGE_STATE_OK, voltages_ext=[0, 0, 0, 0], mode=0, fault_bitmask=0,
    )  # fmt: skip


def altitude(v: Vehicle) -> Any:
    e = v.estimate
    alt_local = float(-e.pos_ned_m[2])
    amsl = alt_local + v.origin.alt_m
    return M.MAVLink_altitude_message(
        time_usec=_time_us(v), altitude_monotonic=amsl, altitude_amsl=amsl, altitude_local=alt_local,
        altitude_relative=alt_local - v.home_alt_m, altitude_terrain=alt_local - v.ground_alt_m,
        bottom_clearance=alt_local - v.ground_alt_m,
    )  # fmt: skip


def mission_current(v: Vehicle) -> Any:
    n = len(v.mission)
    if n == 0:
        state = M.MISSION_STATE_NO_MISSION
    elif v.mission_current >= n:
        state = M.MISSION_STATE_COMPLETE
    elif v.mode.px4_name == "AUTO.MISSION":
        state = M.MISSION_STATE_ACTIVE
    else:
        state = M.MISSION_STATE_PAUSED if v.mission_current > 0 else M.MISSION_STATE_NOT_STARTED
    return M.MAVLink_mission_current_message(
        seq=min(v.mission_current, max(n - 1, 0)), total=n, mission_state=state,
        mission_mode=1 if v.mode.px4_name == "AUTO.MISSION" else 0,
    )  # fmt: skip


def hil_state_quaternion(v: Vehicle) -> Any:
    """The true state (debug stream)."""
    t = v.truth
    if t is None:
        return None
    lat, lon, alt = _lla(v, t.pos_ned_m)
    from autopilot.ekf import quat_from_euler

    q = quat_from_euler(*t.euler_rad)
    acc_mg = np.asarray(t.accel_body_m_s2) / G_M_S2 * 1000.0
    vel = t.vel_ned_m_s
    return M.MAVLink_hil_state_quaternion_message(
        _time_us(v), [float(x) for x in q], float(t.rates_rad_s[0]), float(t.rates_rad_s[1]),
        float(t.rates_rad_s[2]), lat, lon, int(alt * 1000), int(vel[0] * 100), int(vel[1] * 100),
        int(vel[2] * 100), int(t.airspeed_m_s * 100), int(t.airspeed_m_s * 100),
        int(acc_mg[0]), int(acc_mg[1]), int(acc_mg[2]),
    )  # fmt: skip


_DIST = M.MAVLink_distance_sensor_message
_DIST_HEAD = struct.Struct("<IHHH")
"""DISTANCE_SENSOR's leading fields: time_boot_ms, min, max, current distance (cm); the rest of the
payload (type, id, orientation, covariance, fovs, quaternion, signal quality) is fixed per ray."""
_dist_tails: dict[int, tuple[FloatArray, list[bytes]]] = {}


def _ray_tails(quats: FloatArray) -> list[bytes]:
    """The fixed payload tail of each ray (cached per quaternion array: the sim's ray layout)."""
    hit = _dist_tails.get(id(quats))
    if hit is not None and hit[0] is quats:
        return hit[1]
    full = _DIST.unpacker
    tails = [
        full.pack(0, 0, 0, 0, M.MAV_DISTANCE_SENSOR_LASER, k, M.MAV_SENSOR_ROTATION_CUSTOM, 255, 0.0, 0.0,
                  *(float(x) for x in q), 100)[_DIST_HEAD.size:]
        for k, q in enumerate(quats)
    ]  # fmt: skip
    _dist_tails[id(quats)] = (quats, tails)
    return tails


def distance_sensors(v: Vehicle) -> list[Encoded]:
    """One DISTANCE_SENSOR per ray (see the module docstring), packed straight from the ray arrays.

    15 rays a tick on two links made these the most numerous messages: no pymavlink message objects;
    per ray one 4-field ``struct`` call on the fixed tail (the generated class's payload layout).
    """
    rays = v.rays
    if rays is None:
        return []
    t = _time_ms(v)
    max_cm = min(int(rays.range_m * 100), U16_MAX - 1)
    head = _DIST_HEAD.pack
    mid, extra = int(_DIST.id), int(_DIST.crc_extra)
    tails = _ray_tails(rays.quats)
    # the tail ends in signal_quality = 100: nothing to truncate
    return [
        (mid, extra, head(t, 1, max_cm, min(int(d * 100), max_cm)) + tail)
        for d, tail in zip(rays.distance_m.tolist(), tails, strict=True)
    ]


def adsb_vehicles(v: Vehicle) -> list[Any]:
    """One ADSB_VEHICLE per aircraft the vehicle's ADS-B In receiver hears (v.traffic; autopilot.traffic)."""
    out = []
    for r in v.traffic:
        lat, lon, alt = v.ned_to_lla(r.pos_ned_m)
        vn, ve, vd = (float(x) for x in r.vel_ned_m_s)
        track_cdeg = int(round(math.degrees(math.atan2(ve, vn)) * 100)) % 36000
        out.append(
            M.MAVLink_adsb_vehicle_message(
                ICAO_address=ICAO_BASE + r.sysid, lat=int(round(lat * 1e7)), lon=int(round(lon * 1e7)),
                altitude_type=M.ADSB_ALTITUDE_TYPE_GEOMETRIC, altitude=int(round(alt * 1000)), heading=track_cdeg,
                hor_velocity=min(int(round(math.hypot(vn, ve) * 100)), 0xFFFF),
                ver_velocity=max(-0x7FFF, min(int(round(-vd * 100)), 0x7FFF)),
                callsign=f"UAV{r.sysid}".encode(), emitter_type=M.ADSB_EMITTER_TYPE_UAV, tslc=0, flags=ADSB_FLAGS,
                squawk=0,
            )  # fmt: skip
        )
    return out


def autopilot_version(v: Vehicle) -> Any:
    return M.MAVLink_autopilot_version_message(
        capabilities=CAPABILITIES, flight_sw_version=(1 << 24) | (15 << 16) | (0 << 8) | 255,
        middleware_sw_version=0, os_sw_version=0, board_version=0, flight_custom_version=[0] * 8,
        middleware_custom_version=[0] * 8, os_custom_version=[0] * 8, vendor_id=0, product_id=0,
        uid=0x5157A000 + v.sysid, uid2=[0] * 18,
    )  # fmt: skip


PROTOCOL_VERSION_ID = 300
"""PROTOCOL_VERSION's message id. The message left the MAVLink XML in 2025 (deprecated; pymavlink
2.4.50's dialects lack it) but PX4 v1.15/v1.16 still answer MAV_CMD_REQUEST_PROTOCOL_VERSION and
REQUEST_MESSAGE 300 with it, and QGroundControl asks: it is packed here from its definition."""
PROTOCOL_VERSION_CRC_EXTRA = 217
"""CRC extra of PROTOCOL_VERSION (uint16 version, min_version, max_version; uint8[8] spec_version_hash,
library_version_hash), computed as mavgen does (tests/test_px4_units.py checks it)."""
_PROTOCOL_VERSION = struct.Struct("<HHH8s8s")


def protocol_version(v: Vehicle) -> Encoded:
    """PROTOCOL_VERSION (MAVLink 2 only): speaks 2.0, accepts 1.0..2.0, as PX4 on a MAVLink 2 link; the
    spec and library git hashes are zero (no MAVLink C library to take them from)."""
    payload = _PROTOCOL_VERSION.pack(200, 100, 200, bytes(8), bytes(8))
    return truncate(PROTOCOL_VERSION_ID, PROTOCOL_VERSION_CRC_EXTRA, payload)


Builder = Callable[["Vehicle"], Any]
"""Returns a pymavlink message, an autopilot.wire.Encoded, a list of either, or None (nothing to send)."""

BUILDERS: dict[int, Builder] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
    M.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
    M.MAVLINK_MSG_ID_HOME_POSITION: home_position,
    M.MAVLINK_MSG_ID_ATTITUDE: attitude,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: attitude_quaternion,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int,
    M.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status,
    M.MAVLINK_MSG_ID_ALTITUDE: altitude,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: mission_current,
    M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION: hil_state_quaternion,
    M.MAVLINK_MSG_ID_DISTANCE_SENSOR: distance_sensors,
    M.MAVLINK_MSG_ID_ADSB_VEHICLE: adsb_vehicles,
}
"""Streamable messages (a builder may return a list or None)."""

ON_REQUEST: dict[int, Builder] = {
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: autopilot_version,
    PROTOCOL_VERSION_ID: protocol_version,
}
"""Messages sent only on REQUEST_MESSAGE."""

DEFAULT_RATES_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 5.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    M.MAVLINK_MSG_ID_ALTITUDE: 5.0,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    M.MAVLINK_MSG_ID_DISTANCE_SENSOR: 2.0,
    M.MAVLINK_MSG_ID_ADSB_VEHICLE: 10.0,
}
"""Default stream rates of the API link (simulation-time Hz); HIL_STATE_QUATERNION is off by default.
ADSB_VEHICLE at the policy autopilot's decision rate: one report per other aircraft each 0.1 s."""

GCS_DEFAULT_RATES_HZ: dict[int, float] = {
    **{k: v for k, v in DEFAULT_RATES_HZ.items() if k != M.MAVLINK_MSG_ID_ADSB_VEHICLE},
    M.MAVLINK_MSG_ID_ATTITUDE: 4.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 1.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 4.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 2.0,
    M.MAVLINK_MSG_ID_ALTITUDE: 1.0,
    M.MAVLINK_MSG_ID_DISTANCE_SENSOR: 0.5,
}
"""Default rates of the GCS link: what a ground station displays, at map / HUD refresh rates (as PX4's
"normal" link mode is lower than its "onboard" API link). A swarm's GCS link is shared by all vehicles, so
ADSB_VEHICLE (the others, which it shows already) is off there unless a ground station asks for it."""


class Streams:
    """Stream schedule of one link: interval per message id, sent when due (simulation time)."""

    def __init__(self, rates_hz: dict[int, float] | None = None, phase: float = 0.0, align: bool = False) -> None:
        """rates_hz: the link's default rates (SET_MESSAGE_INTERVAL 0 restores them); DEFAULT_RATES_HZ if None.
        phase: in [0, 1), each stream's first slot is phase x its interval (vehicles of a swarm take turns).
        align: a stream that (re)starts (SET_MESSAGE_INTERVAL, or one that fell behind) sends once now,
        then on the multiples of its interval in simulation time (the SITL's lockstep mode: a client that
        samples every 0.1 s finds the 10 Hz readings of exactly that time)."""
        self.defaults_hz = dict(rates_hz if rates_hz is not None else DEFAULT_RATES_HZ)
        self.phase = phase % 1.0
        self.align = align
        self.interval_s: dict[int, float] = {}
        self._next_s: dict[int, float] = {}
        self._soonest_s = 0.0
        """No stream is due before this simulation time (a lower bound; any change resets it to 0)."""
        for mid, hz in self.defaults_hz.items():
            self.set_rate(mid, hz)

    def set_rate(self, msg_id: int, rate_hz: float) -> None:
        """Stream msg_id at rate_hz (<= 0 stops it)."""
        self._soonest_s = 0.0
        if rate_hz <= 0:
            self.interval_s.pop(msg_id, None)
            self._next_s.pop(msg_id, None)
        else:
            self.interval_s[msg_id] = 1.0 / rate_hz
            self._next_s.setdefault(msg_id, self.phase / rate_hz)

    def set_interval_us(self, msg_id: int, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL semantics: -1 stop, 0 default rate, > 0 that interval; False if not streamable."""
        if msg_id not in BUILDERS:
            return False
        self._soonest_s = 0.0
        if interval_us == -1:
            self.set_rate(msg_id, 0.0)
        elif interval_us == 0:
            self.set_rate(msg_id, self.defaults_hz.get(msg_id, 0.0))
        elif interval_us > 0:
            self.interval_s[msg_id] = max(interval_us * 1e-6, 1e-3)
            self._next_s[msg_id] = 0.0  # the first one now
        else:
            return False
        return True

    def due(self, time_s: float) -> list[int]:
        """Message ids due at time_s (each advances to its next slot, without drift)."""
        if time_s + 1e-9 < self._soonest_s:
            return []  # most steps: nothing due (a 10 Hz stream is due every 4th step at 40 Hz)
        out = []
        soonest = math.inf
        for mid, nxt in self._next_s.items():
            if time_s + 1e-9 >= nxt:
                out.append(mid)
                iv = self.interval_s[mid]
                nxt += iv
                if nxt < time_s:  # fell behind (or just started): resume from now
                    # aligned: the next multiple of the interval (the tolerance absorbs float steps)
                    nxt = (math.floor(time_s / iv + 1e-6) + 1) * iv if self.align else time_s + iv
                self._next_s[mid] = nxt
            if nxt < soonest:
                soonest = nxt
        self._soonest_s = soonest
        return out
