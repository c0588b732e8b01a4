"""The flight controller of one simulated UAV: modes, estimator, guidance and control.

Transport-free: :class:`Vehicle` takes sensor readings and commands (method calls) and returns
normalised controls; the MAVLink side (autopilot.node) turns messages into those calls.

Launch and landing: the sim has no runway and no landing gear. A disarmed vehicle sits *parked* on
its pad (the ground point below its scenario start pose, heading as the pose). Takeoff is an air /
hand launch: the sim re-creates the airframe ``SIM_LAUNCH_ALT`` above the pad at trim airspeed on
the pad heading (it requests this through :attr:`Vehicle.launch_request`), and the vehicle climbs
out to ``MIS_TAKEOFF_ALT`` then loiters. AUTO.LAND glides down along the current course and, at
``FW_LND_FLALT`` above ground, the sim declares touchdown and parks the airframe where it is.

Air start (``swarm sitl --air-start``): the vehicle boots in the air instead, where the sim created
its airframe (the scenario start pose, flying at the fleet airspeed, as the in-process environments
start), armed and in POSCTL: :meth:`Vehicle.air_start` seats the estimator on that state. POSCTL is
PX4's fixed-wing Position mode: with the sticks centred (no MANUAL_CONTROL is centred) it flies
straight and level, holding the course line and the height it entered with, at the commanded
airspeed; a roll or pitch stick banks or climbs, and the course or height is captured again on
release.

Frames: positions NED metres from the scenario origin, altitudes metres above the origin unless
named ``_amsl`` (heights above the ellipsoid, reported as AMSL: no geoid is modelled).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink

from autopilot.controller import AttitudeController, AttitudeGains, Tecs, TecsGains, gains_from_params
from autopilot.ekf import AttitudeFilter, EkfNoise, Estimate, NavEkf, quat_from_euler, quat_to_euler
from autopilot.fence import Geofence
from autopilot.geo import LocalGeodetic
from autopilot.guidance import L1Gains, L1Guidance
from autopilot.mission import LOITER_COMMANDS, POSITION_COMMANDS, MissionItem
from autopilot.modes import FlightMode
from autopilot.params import ParamStore
from autopilot.ray_frame import RayFrame
from autopilot.traffic import TrafficReport
from flightsim.constants import G_M_S2
from flightsim.geodesy import GeodeticOrigin

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]
M = mavlink
_DEG = math.pi / 180.0
ARM_FORCE_MAGIC = 21196.0
EKF_RATE_DIVIDER = 2
"""The navigation EKF runs at control_hz / EKF_RATE_DIVIDER."""
ACC_COMP_TAU_S = 0.3
"""Time constant of the low-pass on the EKF speed's rate that the attitude filter compensates, s."""
POSCTL_DEADZONE = 0.05
"""POSCTL: stick deflections (normalised) up to this count as centred."""
ABEAM_FACTOR = 2.0
"""A waypoint passed abeam (beyond the line square to its leg) within this many acceptance radii counts as reached."""
LOITER_ITEMS = LOITER_COMMANDS
POSITION_ITEMS = POSITION_COMMANDS
LOITER_EXIT_TOL_RAD = 15.0 * math.pi / 180.0
"""A loiter item with 'heading required' ends when the course is this close to the bearing of the next waypoint."""
LAND_FLARE_SINK_M_S = 0.6
"""Mission landing: the sink rate flown in the flare (below FW_LND_FLALT), m/s."""
LAND_TOUCHDOWN_M = 1.0
"""Mission landing: the sim declares touchdown this high above the ground (the estimate's height), m."""
OFFBOARD_IDLE_MASK = 0x4000
"""SET_POSITION_TARGET type_mask setpoint type 'idle' (PX4 fixed-wing: zero throttle, wings level)."""
OFFBOARD_LOITER_MASK = 0x3000
"""... 'loiter': circle NAV_LOITER_RAD about the position (PX4 fixed-wing)."""


@dataclass
class SensorSample:
    """One vehicle's sensor readings at one control step (from flightsim.sensors)."""

    time_s: float
    gyro_rad_s: FloatArray
    """(3,) body rates with noise and bias, rad/s."""
    accel_m_s2: FloatArray
    """(3,) specific force, body axes, m/s^2."""
    baro_alt_m: float
    """Baro altitude above the origin (held between samples), m."""
    airspeed_m_s: float
    """Airspeed (held between samples), m/s."""
    gps_pos_ned_m: FloatArray | None = None
    """(3,) a GPS fix delivered in this step, NED m (None when none arrived)."""
    gps_vel_ned_m_s: FloatArray | None = None
    """(3,) its velocity, NED m/s."""
    gps_time_s: float = 0.0
    """When that fix was measured, s."""


@dataclass
class TruthSample:
    """One vehicle's true state (for SIM_EST_TRUTH and the debug stream)."""

    pos_ned_m: FloatArray
    vel_ned_m_s: FloatArray
    euler_rad: tuple[float, float, float]
    rates_rad_s: FloatArray
    airspeed_m_s: float
    accel_body_m_s2: FloatArray


@dataclass
class LaunchRequest:
    """The sim should (re)create the airframe here, flying at airspeed_m_s on heading_rad."""

    pos_ned_m: FloatArray
    heading_rad: float
    airspeed_m_s: float


@dataclass
class OffboardSetpoint:
    """The last SET_ATTITUDE_TARGET."""

    time_s: float
    quat: FloatArray | None
    """(4,) attitude (w, x, y, z), or None when the attitude is ignored (rate control)."""
    body_rates_rad_s: FloatArray | None
    """(3,) body-rate setpoint, or None when ignored."""
    thrust: float | None
    """Throttle [0, 1], or None when ignored (then TECS holds the airspeed)."""


@dataclass
class PositionTarget:
    """The last SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT, converted to NED about the origin."""

    time_s: float
    pos_ned_m: FloatArray | None
    """(3,) position setpoint; a NaN down component: hold the current height. None: no position."""
    vel_ned_m_s: FloatArray | None
    """(3,) velocity setpoint (used when there is no position), NED m/s."""
    idle: bool = False
    """Setpoint type idle: zero throttle, wings level."""


@dataclass
class Battery:
    """A simple LiPo model: charge drawn by a throttle-dependent current."""

    capacity_mah: float
    cells: int
    max_current_a: float
    used_mah: float = 0.0
    current_a: float = 0.0

    @property
    def remaining(self) -> float:
        """Remaining charge, fraction [0, 1]."""
        return max(0.0, 1.0 - self.used_mah / self.capacity_mah)

    @property
    def cell_voltage_v(self) -> float:
        return 3.5 + 0.7 * self.remaining - 0.004 * self.current_a

    def update(self, throttle: float, dt_s: float, armed: bool) -> None:
        self.current_a = (0.5 + self.max_current_a * max(0.0, throttle) ** 1.5) if armed else 0.3
        self.used_mah += self.current_a * dt_s / 3.6


@dataclass
class Events:
    """What happened since the node last looked (it turns these into messages)."""

    texts: list[tuple[int, str]] = field(default_factory=list)
    """(MAV_SEVERITY, text) to send as STATUSTEXT."""
    reached: list[int] = field(default_factory=list)
    """Mission items reached (MISSION_ITEM_REACHED)."""
    mission_current_changed: bool = False


def _rotate(q: FloatArray, f: FloatArray) -> FloatArray:
    """(3,) R(q) f + (0, 0, g): body specific force f (3,) m/s^2 to NED acceleration, q = (w, x, y, z)."""
    w, x, y, z = q.tolist()
    a, b, c = f.tolist()
    return np.array(
        [
            (1 - 2 * (y * y + z * z)) * a + 2 * (x * y - w * z) * b + 2 * (x * z + w * y) * c,
            2 * (x * y + w * z) * a + (1 - 2 * (x * x + z * z)) * b + 2 * (y * z - w * x) * c,
            2 * (x * z - w * y) * a + 2 * (y * z + w * x) * b + (1 - 2 * (x * x + y * y)) * c + G_M_S2,
        ]
    )


class Vehicle:
    """Flight controller of one UAV; see the module docstring."""

    def __init__(
        self,
        index: int,
        origin: GeodeticOrigin,
        pad_pos_ned_m: FloatArray,
        pad_heading_rad: float,
        ground_alt_m: float,
        params: ParamStore | None = None,
    ) -> None:
        """index: fleet index (sysid = index + 1); origin: the scenario origin; pad_pos_ned_m: (3,)
        the pad (home) on the ground; ground_alt_m: ground height above the origin, m."""
        self.index = index
        self.sysid = index + 1
        self.origin = origin
        self.geo = LocalGeodetic(origin)
        self.params = params if params is not None else ParamStore()
        self.pad_pos_ned_m = np.asarray(pad_pos_ned_m, dtype=float).copy()
        self.pad_heading_rad = float(pad_heading_rad)
        self.ground_alt_m = float(ground_alt_m)
        self.home_ned_m = self.pad_pos_ned_m.copy()
        self.events = Events()
        self.armed = False
        self.mode = FlightMode.LOITER  # PX4 fixed-wing boots into hold
        self.landed = True
        self.crashed = False
        self.landing = False
        self.launch_request: LaunchRequest | None = None
        self.park_request = False
        self.time_s = 0.0
        self.mission: list[MissionItem] = []
        self.mission_current = 0
        self._mission_leg_start_ne: FloatArray | None = None
        self._mission_was_past = False
        """The last mission step found the vehicle past the current waypoint (for the abeam crossing)."""
        self.airspeed_sp_m_s = self.params["FW_AIRSPD_TRIM"]
        self._speed_override: float | None = None
        self.loiter_center_ne_m = self.pad_pos_ned_m[:2].copy()
        self.loiter_alt_m = self.params["MIS_TAKEOFF_ALT"] + self.ground_alt_m
        self.loiter_radius_m = self.params["NAV_LOITER_RAD"]
        self.takeoff_alt_m = self.params["MIS_TAKEOFF_ALT"]
        self._takeoff_then: FlightMode = FlightMode.LOITER
        self._land_course_rad = 0.0
        self._hold_line_ne: tuple[FloatArray, FloatArray] | None = None
        """POSCTL's course line (a point on it, unit direction), NE m; None: capture it at the next step."""
        self._hold_alt_m: float | None = None
        """POSCTL's height above the origin, m; None: capture it at the next step."""
        self.offboard: OffboardSetpoint | None = None
        self.position_target: PositionTarget | None = None
        """The last position/velocity setpoint (OFFBOARD flies whichever kind came last)."""
        self.loiter_ccw = False
        """AUTO.LOITER's direction (DO_ORBIT / DO_REPOSITION may loiter counter-clockwise)."""
        self.fence_items: list[MissionItem] = []
        self.rally_items: list[MissionItem] = []
        self.geofence = Geofence()
        self._fence_breach: str | None = None
        """The breach being acted on (GF_ACTION fires once per breach, again after a return inside)."""
        self.terminated = False
        """Flight termination (GF_ACTION 4): actuators to their failsafe values until a reboot."""
        self._jump_counts: dict[int, int] = {}
        """DO_JUMP item seq -> jumps made (PX4 keeps do_jump_current_count per item)."""
        self._item_reached_s: float | None = None
        """When the current loiter item's circle was reached (simulated s); None: not yet."""
        self._item_angle_rad: float | None = None
        self._item_swept_rad = 0.0
        """Angle swept about the current loiter item's centre since it was reached (LOITER_TURNS)."""
        self._flaring = False
        self.manual = (0.0, 0.0, 0.0, 0.5)  # MANUAL_CONTROL (pitch, roll, yaw, throttle) normalised
        self.controls = np.zeros(4)
        self.battery = Battery(self.params["BAT1_CAPACITY"], int(self.params["BAT1_N_CELLS"]), 30.0)
        self.gcs_heartbeat_s: float | None = None
        self._dl_lost = False
        self.setpoints = (0.0, 0.0, 0.0)  # roll, pitch, throttle last commanded (debug)
        self.truth: TruthSample | None = None
        """The true state at the last step (debug stream only; the controller never reads it unless SIM_EST_TRUTH)."""
        self.rays: RayFrame | None = None
        """The latest ray distances (set by the sim)."""
        self.traffic: list[TrafficReport] = []
        """The other aircraft its ADS-B In receiver hears now (set by the sim; streamed as ADSB_VEHICLE)."""
        self.last_gps: tuple[FloatArray, FloatArray] | None = None
        """The latest raw GPS fix (pos NED m, vel NED m/s)."""
        self._armed_s = 0.0
        """When the vehicle was last armed (simulated s): COM_DISARM_PRFLT counts from it."""
        self._taken_off_since_arming = False
        self._landed_s: float | None = None
        """When the vehicle last touched down (simulated s), for COM_DISARM_LAND; None: not since arming."""
        self.params.set("MAV_SYS_ID", self.sysid)  # each vehicle's own id (an id over 250 keeps the default)
        self._build_estimator()
        self._apply_params()
        self.params.on_change(lambda _n, _v: self._apply_params())

    # --- set-up -------------------------------------------------------------------------------

    def _apply_params(self) -> None:
        p = self.params
        att_gains = gains_from_params(AttitudeGains, p)
        tecs_gains = gains_from_params(TecsGains, p)
        if not hasattr(self, "att"):
            self.att = AttitudeController(att_gains)
            self.tecs = Tecs(tecs_gains)
            self.l1 = L1Guidance()
        self.att.gains = att_gains
        self.tecs.gains = tecs_gains
        self.l1.gains = L1Gains(period_s=p["FW_L1_PERIOD"], damping=p["FW_L1_DAMPING"])
        self.ekf.noise = EkfNoise(
            gps_pos_m=p["EKF2_GPS_P_NOISE"],
            gps_vel_m_s=p["EKF2_GPS_V_NOISE"],
            baro_m=p["EKF2_BARO_NOISE"],
            airspeed_m_s=p["EKF2_EAS_NOISE"],
            accel_m_s2=p["EKF2_ACC_NOISE"],
            gps_delay_s=p["EKF2_GPS_DELAY"] / 1000.0,
        )
        self.battery.capacity_mah = p["BAT1_CAPACITY"]
        self.battery.cells = int(p["BAT1_N_CELLS"])
        self.battery.max_current_a = p["SIM_BAT_MAX_A"]
        if self._speed_override is None:
            self.airspeed_sp_m_s = p["FW_AIRSPD_TRIM"]

    def _build_estimator(self) -> None:
        self.attitude = AttitudeFilter(yaw_rad=self.pad_heading_rad)
        self.ekf = NavEkf(self.pad_pos_ned_m)
        self._last_baro = math.nan
        self._launch_time_s = -math.inf
        self._acc_sum = np.zeros(3)
        self._acc_n = 0
        self._acc_dt = 0.0
        self._ekf_phase = self.index
        self._gps_pending: tuple[FloatArray, FloatArray, float] | None = None
        self._ekf_pos = self.pad_pos_ned_m.copy()
        self._ekf_vel = np.zeros(3)
        self._ekf_wind = np.zeros(3)
        self._ekf_time_s = 0.0
        self._speed_rate = 0.0
        """Low-passed rate of change of the EKF's speed |v|, m/s^2 (the attitude filter compensates it)."""
        self._last_airspeed = math.nan
        self.estimate = Estimate(
            pos_ned_m=self.pad_pos_ned_m.copy(),
            vel_ned_m_s=np.zeros(3),
            quat=quat_from_euler(0.0, 0.0, self.pad_heading_rad),
            euler_rad=(0.0, 0.0, self.pad_heading_rad % (2 * math.pi)),
            rates_rad_s=np.zeros(3),
            airspeed_m_s=0.0,
            wind_ned_m_s=np.zeros(3),
            accel_body_m_s2=np.array([0.0, 0.0, -G_M_S2]),
        )

    # --- helpers ------------------------------------------------------------------------------

    def say(self, text: str, severity: int = M.MAV_SEVERITY_INFO) -> None:
        """Queue a STATUSTEXT (and log it)."""
        log.info("vehicle %d: %s", self.sysid, text)
        self.events.texts.append((severity, text))  # long texts go out in chunks (autopilot.statustext)

    @property
    def in_air(self) -> bool:
        return not self.landed and not self.crashed

    @property
    def home_alt_m(self) -> float:
        """Home height above the origin, m."""
        return float(-self.home_ned_m[2])

    def lla_to_ned(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> FloatArray:
        return self.geo.lla_to_ned(lat_deg, lon_deg, alt_amsl_m)

    def ned_to_lla(self, pos_ned_m: FloatArray) -> tuple[float, float, float]:
        return self.geo.ned_to_lla(pos_ned_m)

    def item_target_ned(self, item: MissionItem) -> FloatArray:
        """NED position (3,) of a global-frame mission item; relative altitudes are above home."""
        alt_amsl = item.z + (self.origin.alt_m + self.home_alt_m if item.relative_alt else 0.0)
        return self.lla_to_ned(item.lat_deg, item.lon_deg, alt_amsl)

    # --- commands (called by the MAVLink side; each returns a MAV_RESULT) -----------------------

    def arm(self, force: bool = False) -> int:
        if self.crashed:
            self.say("Arming denied: vehicle crashed", M.MAV_SEVERITY_CRITICAL)
            return int(M.MAV_RESULT_DENIED)
        if self.armed:
            return int(M.MAV_RESULT_ACCEPTED)
        if self.mode == FlightMode.OFFBOARD and not force:
            self.say("Arming denied: switch to a flight mode first", M.MAV_SEVERITY_WARNING)
            return int(M.MAV_RESULT_DENIED)
        self.armed = True
        self._armed_s, self._taken_off_since_arming, self._landed_s = self.time_s, self.in_air, None
        self.say("Armed")
        return int(M.MAV_RESULT_ACCEPTED)

    def disarm(self, force: bool = False) -> int:
        if not self.armed:
            return int(M.MAV_RESULT_ACCEPTED)
        if self.in_air and not force:
            self.say("Disarming denied: in air", M.MAV_SEVERITY_WARNING)
            return int(M.MAV_RESULT_DENIED)
        self.armed = False
        self.say("Disarmed")
        return int(M.MAV_RESULT_ACCEPTED)

    def set_mode(self, mode: FlightMode, quiet: bool = False) -> int:
        """Switch mode (as DO_SET_MODE does); OFFBOARD needs setpoints streaming."""
        if self.crashed:
            return int(M.MAV_RESULT_DENIED)
        if mode == FlightMode.OFFBOARD and not self._offboard_fresh():
            self.say("Offboard denied: no setpoints", M.MAV_SEVERITY_WARNING)
            return int(M.MAV_RESULT_TEMPORARILY_REJECTED)
        if mode == self.mode:
            return int(M.MAV_RESULT_ACCEPTED)
        prev = self.mode
        self.mode = mode
        self.landing = mode == FlightMode.LAND
        if mode == FlightMode.LOITER:
            self._enter_loiter_here()
        elif mode == FlightMode.MISSION:
            self._mission_leg_start_ne = self.estimate.pos_ned_m[:2].copy()
            self._mission_was_past = False
            self._reset_item_state()
        elif mode == FlightMode.TAKEOFF:
            self._takeoff_then = FlightMode.LOITER
        elif mode in (FlightMode.POSCTL, FlightMode.OFFBOARD):
            self._hold_line_ne, self._hold_alt_m = None, None  # captured from the estimate when flown
        elif mode == FlightMode.LAND:
            v = self.estimate.vel_ned_m_s
            self._land_course_rad = math.atan2(v[1], v[0]) if math.hypot(v[0], v[1]) > 3 else self.estimate.euler_rad[2]
        if not quiet:
            self.say(f"Mode {prev.px4_name} -> {mode.px4_name}")
        return int(M.MAV_RESULT_ACCEPTED)

    def takeoff(self, alt_above_home_m: float | None = None) -> int:
        """NAV_TAKEOFF: launch (if parked) and climb to alt_above_home_m, as PX4 v1.15's navigator
        (Takeoff::set_takeoff_position): the height is at least MIS_TAKEOFF_ALT above home (None, i.e.
        param7 NaN, or a lower target: "Using minimum takeoff altitude"), and a target below the
        vehicle is not descended to ("Already higher than takeoff altitude"). Above MIS_TAKEOFF_ALT's
        max: DENIED (a sim limit)."""
        if not self.armed:
            self.say("Takeoff denied: disarmed", M.MAV_SEVERITY_WARNING)
            return int(M.MAV_RESULT_DENIED)
        here = float(-self.estimate.pos_ned_m[2]) - self.home_alt_m if self.in_air else 0.0
        minimum = self.params["MIS_TAKEOFF_ALT"]
        if alt_above_home_m is not None and not alt_above_home_m <= self.params.defs["MIS_TAKEOFF_ALT"].max:
            self.say(f"Takeoff denied: altitude {alt_above_home_m:.0f} m above home out of range",
                     M.MAV_SEVERITY_WARNING)  # fmt: skip
            return int(M.MAV_RESULT_DENIED)
        if alt_above_home_m is None or alt_above_home_m < minimum:
            alt = minimum
            self.say(f"Using minimum takeoff altitude: {minimum:.2f} m")
        else:
            alt = alt_above_home_m
        if alt < here:
            self.say("Already higher than takeoff altitude", M.MAV_SEVERITY_CRITICAL)
            alt = here
        self.takeoff_alt_m = alt
        self.set_mode(FlightMode.TAKEOFF)
        return int(M.MAV_RESULT_ACCEPTED)

    def rtl(self) -> int:
        if self.landed:
            return int(M.MAV_RESULT_DENIED)
        return self.set_mode(FlightMode.RTL)

    def land(self) -> int:
        """NAV_LAND: AUTO.LAND here; on the ground too (PX4 v1.15 accepts it there: the mode changes,
        the vehicle stays put)."""
        if self.crashed:
            return int(M.MAV_RESULT_DENIED)
        self.say("Landing at current position")
        result = self.set_mode(FlightMode.LAND)
        self.landing = self.landing and self.in_air  # on the ground: nothing to land
        return result

    def reposition(self, lat_deg: float, lon_deg: float, alt_amsl_m: float, radius_m: float, speed_m_s: float) -> int:
        """DO_REPOSITION: loiter at the given point (NaN keeps the current value of that field)."""
        if not self.in_air:
            return int(M.MAV_RESULT_DENIED)
        if math.isfinite(speed_m_s) and speed_m_s > 0:
            r = self.change_speed(speed_m_s)
            if r != M.MAV_RESULT_ACCEPTED:
                return r
        self.set_mode(FlightMode.LOITER)
        if math.isfinite(lat_deg) and math.isfinite(lon_deg):
            pos = self.lla_to_ned(lat_deg, lon_deg, self.origin.alt_m)
            self.loiter_center_ne_m = pos[:2].copy()
        else:
            self._enter_loiter_here()  # PX4: no position given -> hold where the vehicle is (a mission pause)
        if math.isfinite(alt_amsl_m):
            self.loiter_alt_m = alt_amsl_m - self.origin.alt_m
        if math.isfinite(radius_m) and radius_m != 0:
            self.loiter_radius_m = max(25.0, abs(radius_m))
            self.loiter_ccw = radius_m < 0
        self.say("Repositioning")
        return int(M.MAV_RESULT_ACCEPTED)

    def orbit(self, radius_m: float, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> int:
        """DO_ORBIT on a fixed-wing, as PX4 v1.15 (Commander: "for fixed wings the behavior of orbit is
        the same as loiter"): AUTO.LOITER about (lat, lon) (NaN: here) at alt (NaN: the current
        height), radius |radius_m| (NaN or 0: NAV_LOITER_RAD; under 25 m: 25 m), counter-clockwise
        when negative. The velocity and yaw behaviour parameters are ignored, as on PX4 fixed-wing."""
        if not self.in_air:
            self.say("Orbit command rejected", M.MAV_SEVERITY_CRITICAL)
            return int(M.MAV_RESULT_TEMPORARILY_REJECTED)
        self.set_mode(FlightMode.LOITER)
        if math.isfinite(lat_deg) and math.isfinite(lon_deg):
            self.loiter_center_ne_m = self.lla_to_ned(lat_deg, lon_deg, self.origin.alt_m)[:2].copy()
        else:
            self.loiter_center_ne_m = self.estimate.pos_ned_m[:2].copy()
        if math.isfinite(alt_amsl_m):
            self.loiter_alt_m = alt_amsl_m - self.origin.alt_m
        r = radius_m if math.isfinite(radius_m) and radius_m != 0 else self.params["NAV_LOITER_RAD"]
        self.loiter_radius_m = max(25.0, abs(r))
        self.loiter_ccw = r < 0
        return int(M.MAV_RESULT_ACCEPTED)

    def set_home(self, use_current: bool, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> int:
        """DO_SET_HOME as PX4 v1.15's Commander: param1 > 0.5 -> here (the estimate; on the ground the
        pad point below it); else the given position (all three finite, else DENIED)."""
        if use_current:
            self.home_ned_m = self.estimate.pos_ned_m.copy()
        elif math.isfinite(lat_deg) and math.isfinite(lon_deg) and math.isfinite(alt_amsl_m):
            self.home_ned_m = self.lla_to_ned(lat_deg, lon_deg, alt_amsl_m)
        else:
            return int(M.MAV_RESULT_DENIED)
        lat, lon, alt = self.ned_to_lla(self.home_ned_m)
        self.say(f"Home set: {lat:.6f}, {lon:.6f}, {alt:.1f} m")
        return int(M.MAV_RESULT_ACCEPTED)

    def reboot(self, what: int) -> int:
        """PREFLIGHT_REBOOT_SHUTDOWN param1, as PX4 v1.15 SITL answers it: 0 ACCEPTED (nothing to do);
        1 reboot / 3 reboot to bootloader: ACCEPTED when disarmed, else DENIED; 2 shutdown: DENIED (a
        SITL board has no power control); anything else DENIED. A reboot here restarts the flight
        controller's state (PX4 SITL's process exits instead; the swarm's other vehicles fly on): mode
        hold, offboard setpoints, speed override, geofence breach and termination cleared; the
        airframe, the parameters, the plans (kept in PX4's dataman) and home stay."""
        if what == 0:
            return int(M.MAV_RESULT_ACCEPTED)
        if what not in (1, 3) or self.armed:
            return int(M.MAV_RESULT_DENIED)
        self.say("Reboot: flight controller restarting")
        self.mode = FlightMode.LOITER
        self.offboard, self.position_target = None, None
        self._speed_override = None
        self.airspeed_sp_m_s = self.params["FW_AIRSPD_TRIM"]
        self._fence_breach, self.terminated = None, False
        self.mission_current = 0
        self._jump_counts.clear()
        self.events.mission_current_changed = True
        return int(M.MAV_RESULT_ACCEPTED)

    def land_start(self) -> int:
        """DO_LAND_START as a command (PX4 v1.15's navigator): fly the mission from its DO_LAND_START
        item (AUTO.MISSION); FAILED when the mission has none."""
        seq = next((i for i, it in enumerate(self.mission) if it.command == M.MAV_CMD_DO_LAND_START), None)
        if seq is None or not self.in_air:
            self.say("No landing sequence in the mission", M.MAV_SEVERITY_WARNING)
            return int(M.MAV_RESULT_FAILED)
        self.set_mission_current(seq)
        return self.set_mode(FlightMode.MISSION)

    def change_speed(self, airspeed_m_s: float) -> int:
        """DO_CHANGE_SPEED (airspeed); -1 keeps, -2 restores FW_AIRSPD_TRIM."""
        if airspeed_m_s == -1.0:
            return int(M.MAV_RESULT_ACCEPTED)
        if airspeed_m_s == -2.0:
            self._speed_override = None
            self.airspeed_sp_m_s = self.params["FW_AIRSPD_TRIM"]
            return int(M.MAV_RESULT_ACCEPTED)
        lo, hi = self.params["FW_AIRSPD_MIN"], self.params["FW_AIRSPD_MAX"]
        if not (math.isfinite(airspeed_m_s) and lo <= airspeed_m_s <= hi):
            self.say(f"Speed {airspeed_m_s:g} m/s outside [{lo:g}, {hi:g}]", M.MAV_SEVERITY_WARNING)
            return int(M.MAV_RESULT_DENIED)
        self._speed_override = airspeed_m_s
        self.airspeed_sp_m_s = airspeed_m_s
        return int(M.MAV_RESULT_ACCEPTED)

    def set_attitude_target(
        self, quat: FloatArray | None, body_rates: FloatArray | None, thrust: float | None, time_s: float
    ) -> None:
        self.offboard = OffboardSetpoint(time_s, quat, body_rates, thrust)
        self.position_target = None  # OFFBOARD flies the kind of setpoint that came last

    def set_position_target(self, target: PositionTarget) -> None:
        """SET_POSITION_TARGET_* (autopilot.node decodes frames and type masks into NED m about the origin)."""
        self.position_target = target
        self.offboard = None

    def _offboard_fresh(self) -> bool:
        t = self.offboard.time_s if self.offboard is not None else None
        if self.position_target is not None:
            t = self.position_target.time_s
        return t is not None and self.time_s - t < self.params["COM_OF_LOSS_T"]

    # --- mission ------------------------------------------------------------------------------

    def set_mission(self, items: list[MissionItem]) -> None:
        self.mission = list(items)
        self.mission_current = 0
        self._jump_counts.clear()
        self._reset_item_state()
        self.events.mission_current_changed = True
        self.say(f"Mission accepted: {len(items)} items" if items else "Mission cleared")

    def set_fence(self, items: list[MissionItem]) -> None:
        """The FENCE plan (autopilot.fence); enforced by GF_ACTION."""
        self.fence_items = list(items)
        self.geofence = Geofence.from_items(self.fence_items, self.lla_to_ned)
        self._fence_breach = None
        self.say(f"Geofence accepted: {len(items)} items" if items else "Geofence cleared")

    def set_rally(self, items: list[MissionItem]) -> None:
        """The RALLY plan: RTL goes to the closest of home and these (PX4 RTL_TYPE 0)."""
        self.rally_items = list(items)
        self.say(f"Rally points accepted: {len(items)}" if items else "Rally points cleared")

    def rtl_destination(self) -> tuple[FloatArray, str]:
        """(NED (3,) m, 'home' or 'rally point k'): the closest of home and the rally points, horizontally,
        as PX4 v1.15's RTL with RTL_TYPE 0; a rally point's height is its own (relative frames: above home)."""
        pos = self.estimate.pos_ned_m[:2]
        best, name = self.home_ned_m, "home"
        d_best = float(np.hypot(*(self.home_ned_m[:2] - pos)))
        for k, item in enumerate(self.rally_items):
            p = self.item_target_ned(item)
            d = float(np.hypot(*(p[:2] - pos)))
            if d < d_best:
                best, name, d_best = p, f"rally point {k}", d
        return best, name

    def set_mission_current(self, seq: int) -> bool:
        if not 0 <= seq < max(1, len(self.mission)):
            return False
        self.mission_current = seq
        self._mission_leg_start_ne = self.estimate.pos_ned_m[:2].copy()
        self._mission_was_past = False
        self._reset_item_state()
        self.events.mission_current_changed = True
        return True

    def _reset_item_state(self) -> None:
        self._item_reached_s, self._item_angle_rad, self._item_swept_rad = None, None, 0.0
        self._flaring = False

    # --- sim events ---------------------------------------------------------------------------

    def on_collision(self, detail: str) -> None:
        if self.crashed:
            return
        self.crashed = True
        self.armed = False
        self.say(f"Collision with {detail}: crashed", M.MAV_SEVERITY_CRITICAL)

    def on_out_of_bounds(self, detail: str) -> None:
        self.say(f"Geofence: left the world {detail}", M.MAV_SEVERITY_WARNING)

    def on_launched(self, pos_ned_m: FloatArray, heading_rad: float, airspeed_m_s: float) -> None:
        """The sim launched the airframe: re-seat the estimator on the release pose."""
        self.landed = False
        self._taken_off_since_arming, self._landed_s = True, None
        self._launch_time_s = self.time_s
        vel = np.array([math.cos(heading_rad), math.sin(heading_rad), 0.0]) * airspeed_m_s
        self.ekf.reset_at(pos_ned_m, vel)
        self._ekf_pos, self._ekf_vel, self._ekf_time_s = pos_ned_m.copy(), vel, self.time_s
        self._speed_rate = 0.0
        self._acc_sum, self._acc_n, self._acc_dt = np.zeros(3), 0, 0.0
        self.attitude.q = quat_from_euler(0.0, 0.0, heading_rad)
        self.att.reset()
        self.tecs.reset()
        self.tecs.i_pitch = 0.05
        self.say("Launch detected")

    def air_start(
        self, pos_ned_m: FloatArray, vel_ned_m_s: FloatArray, euler_rad: tuple[float, float, float],
        airspeed_m_s: float,
    ) -> None:  # fmt: skip
        """Boot in the air (module docstring): armed, POSCTL, the estimator seated on this state.

        pos_ned_m (3,) m and vel_ned_m_s (3,) m/s NED about the origin, euler_rad (roll, pitch, yaw),
        airspeed_m_s: the airframe as the sim created it (the estimate starts exact, as after a launch).
        """
        self.landed = False
        self.armed = True
        self._taken_off_since_arming = True
        self.mode = FlightMode.POSCTL
        pos = np.asarray(pos_ned_m, dtype=float).copy()
        vel = np.asarray(vel_ned_m_s, dtype=float).copy()
        roll, pitch, yaw = (float(x) for x in euler_rad)
        self.ekf.reset_at(pos, vel)
        self._ekf_pos, self._ekf_vel, self._ekf_time_s = pos.copy(), vel.copy(), self.time_s
        self._speed_rate = 0.0
        self.attitude.q = quat_from_euler(roll, pitch, yaw)
        self.att.reset()
        self.tecs.reset()
        self.tecs.i_pitch = pitch  # level flight at the start airspeed: the airframe's pitch is the trim
        self.estimate = Estimate(
            pos_ned_m=pos, vel_ned_m_s=vel, quat=self.attitude.q, euler_rad=(roll, pitch, yaw % (2 * math.pi)),
            rates_rad_s=np.zeros(3), airspeed_m_s=float(airspeed_m_s), wind_ned_m_s=np.zeros(3),
            accel_body_m_s2=np.array([0.0, 0.0, -G_M_S2]),
        )  # fmt: skip
        self._hold_line_ne, self._hold_alt_m = None, None
        self.say("Air start: armed, in the air, POSCTL")

    def on_parked(self) -> None:
        """Touchdown: parked where it is; it disarms COM_DISARM_LAND later (:meth:`_auto_disarm`)."""
        self.landed = True
        self.landing = False
        self._landed_s = self.time_s
        self.say("Landing detected")
        self.mode = FlightMode.LOITER

    def _auto_disarm(self) -> None:
        """PX4 v1.15's Commander::handleAutoDisarm: armed on the ground without a takeoff for
        COM_DISARM_PRFLT s, or COM_DISARM_LAND s after a touchdown (not while landed amid a mission)."""
        if not self.armed or self.in_air:
            return
        p = self.params
        if self._taken_off_since_arming:
            amid_mission = self.mode == FlightMode.MISSION and self.mission_current < len(self.mission)
            t = p["COM_DISARM_LAND"]
            if t > 0 and not amid_mission and self._landed_s is not None and self.time_s - self._landed_s >= t:
                self.armed = False
                self.say("Disarmed by landing")
        elif p["COM_DISARM_PRFLT"] > 0 and self.time_s - self._armed_s >= p["COM_DISARM_PRFLT"]:
            self.armed = False
            self.say("Disarmed by auto preflight disarming")

    # --- the control step ---------------------------------------------------------------------

    def _estimate_step(self, s: SensorSample, dt_s: float) -> None:
        ekf = self.ekf
        airspeed = s.airspeed_m_s if math.isfinite(s.airspeed_m_s) else 0.0
        course = None
        v = self._ekf_vel
        w = self._ekf_wind
        if self.in_air and math.hypot(v[0], v[1]) > 5.0 and airspeed > 8.0:
            course = math.atan2(v[1] - w[1], v[0] - w[0])
        self.attitude.update(
            s.gyro_rad_s, s.accel_m_s2, airspeed if self.in_air else 0.0, dt_s, course,
            self._speed_rate if self.in_air else 0.0,
        )  # fmt: skip
        rot_q = self.attitude.q
        if not self.landed:
            # body specific force to NED plus gravity (R(q) f + g, written out: no 3x3 matrix per step)
            self._acc_sum += _rotate(rot_q, s.accel_m_s2)
        self._acc_n += 1
        self._acc_dt += dt_s
        self._ekf_phase += 1
        # the EKF runs at EKF_RATE_DIVIDER-th of the control rate on the mean acceleration (cost:
        # filterpy's matrix algebra dominates a vehicle's step), vehicles in turn (the phase is
        # offset by the vehicle index, so a swarm's steps cost about the same); between runs the
        # estimate is extrapolated with the velocity
        if s.gps_pos_ned_m is not None and s.gps_vel_ned_m_s is not None:
            self.last_gps = (s.gps_pos_ned_m, s.gps_vel_ned_m_s)
            if s.gps_time_s > self._launch_time_s:
                # fixes measured before a launch describe the parked airframe: never fuse them after it
                self._gps_pending = (s.gps_pos_ned_m, s.gps_vel_ned_m_s, s.gps_time_s)
        if self._ekf_phase % EKF_RATE_DIVIDER == 0:
            ekf.predict(self._acc_sum / self._acc_n, self._acc_dt, s.time_s)
            self._acc_sum = np.zeros(3)
            self._acc_n = 0
            self._acc_dt = 0.0
            if self._gps_pending is not None:
                ekf.fuse_gps(*self._gps_pending)
                self._gps_pending = None
            if math.isfinite(s.baro_alt_m) and s.baro_alt_m != self._last_baro:
                self._last_baro = s.baro_alt_m
                ekf.fuse_baro(s.baro_alt_m)
            elif self.in_air and math.isfinite(s.airspeed_m_s) and s.airspeed_m_s != self._last_airspeed:
                # baro and airspeed alternate: each is fused at about half the EKF rate
                self._last_airspeed = s.airspeed_m_s
                if s.airspeed_m_s > 8.0 and self.time_s - self._launch_time_s > 3.0:
                    ekf.fuse_airspeed(s.airspeed_m_s)
            dt_ekf = s.time_s - self._ekf_time_s
            if dt_ekf > 0.0:
                # the speed's rate, low-passed (ACC_COMP_TAU_S): GPS noise on a 20 Hz difference is large
                a = (math.hypot(*ekf.vel_ned_m_s.tolist()) - math.hypot(*self._ekf_vel.tolist())) / dt_ekf
                self._speed_rate += (a - self._speed_rate) * (dt_ekf / (ACC_COMP_TAU_S + dt_ekf))
            self._ekf_pos = ekf.pos_ned_m
            self._ekf_vel = ekf.vel_ned_m_s
            self._ekf_wind = ekf.wind_ned_m_s
            self._ekf_time_s = s.time_s
        lag = s.time_s - self._ekf_time_s
        pos = self._ekf_pos + self._ekf_vel * lag
        vel = self._ekf_vel
        if self.landed:
            pos = self._ekf_pos
        # rot_q is the filter's own new array of this step (it never changes it in place): no copy
        self.estimate = Estimate(pos, vel, rot_q, quat_to_euler(rot_q), self.attitude.rates_rad_s, airspeed,
                                 self._ekf_wind, s.accel_m_s2)  # fmt: skip

    def update(self, sensors: SensorSample, truth: TruthSample | None, dt_s: float) -> FloatArray:
        """One control step at sensors.time_s; returns (4,) aileron, elevator, rudder, throttle."""
        self.time_s = sensors.time_s
        self.truth = truth
        self._estimate_step(sensors, dt_s)
        if truth is not None and self.params["SIM_EST_TRUTH"] >= 1 and self.in_air:
            roll, pitch, yaw = truth.euler_rad
            self.estimate = Estimate(
                pos_ned_m=truth.pos_ned_m.copy(),
                vel_ned_m_s=truth.vel_ned_m_s.copy(),
                quat=quat_from_euler(roll, pitch, yaw),
                euler_rad=(roll, pitch, yaw % (2 * math.pi)),
                rates_rad_s=truth.rates_rad_s.copy(),
                airspeed_m_s=truth.airspeed_m_s,
                wind_ned_m_s=self.estimate.wind_ned_m_s,
                accel_body_m_s2=truth.accel_body_m_s2.copy(),
            )
        self._auto_disarm()
        self._failsafes()
        controls = self._fly(dt_s)
        self.controls = controls
        self.battery.update(float(controls[3]), dt_s, self.armed)
        return controls

    def _check_geofence(self) -> None:
        """GF_ACTION on a geofence breach (PX4 v1.15: 0 none, 1 warning, 2 hold, 3 return, 4 terminate,
        5 land), while armed in the air: the uploaded fence (autopilot.fence) and GF_MAX_HOR_DIST /
        GF_MAX_VER_DIST about home, on the current estimate. The action fires once per breach; back
        inside, the next breach fires it again (a mode switch out of the action is allowed meanwhile)."""
        act = int(self.params["GF_ACTION"])
        if act == 0 or self.terminated or not (self.in_air and self.armed):
            return
        pos = self.estimate.pos_ned_m
        why = self.geofence.violation(pos[:2])
        max_hor, max_ver = self.params["GF_MAX_HOR_DIST"], self.params["GF_MAX_VER_DIST"]
        if why is None and max_hor > 0 and float(np.hypot(*(pos[:2] - self.home_ned_m[:2]))) > max_hor:
            why = f"more than {max_hor:g} m from home"
        if why is None and max_ver > 0 and float(-pos[2]) - self.home_alt_m > max_ver:
            why = f"more than {max_ver:g} m above home"
        if why is None or self._fence_breach is not None:
            self._fence_breach = why
            return
        self._fence_breach = why
        if act == 1:
            self.say(f"Geofence breached: {why}", M.MAV_SEVERITY_WARNING)
        elif act == 4:
            self.terminated = True
            self.say(f"Geofence breached: {why}, flight termination", M.MAV_SEVERITY_EMERGENCY)
        else:
            target = {3: FlightMode.RTL, 5: FlightMode.LAND}.get(act, FlightMode.LOITER)
            self.say(f"Geofence breached: {why}, {target.px4_name}", M.MAV_SEVERITY_CRITICAL)
            self.set_mode(target, quiet=True)

    def _failsafes(self) -> None:
        self._check_geofence()
        if self.mode == FlightMode.OFFBOARD and not self._offboard_fresh():
            act = int(self.params["COM_OBL_RC_ACT"])
            target = {3: FlightMode.RTL, 4: FlightMode.LAND}.get(act, FlightMode.LOITER)
            self.say(f"Failsafe: offboard lost, switching to {target.px4_name}", M.MAV_SEVERITY_WARNING)
            self.set_mode(target, quiet=True)
        if self.gcs_heartbeat_s is not None and self.in_air and self.armed:
            lost = self.time_s - self.gcs_heartbeat_s > self.params["COM_DL_LOSS_T"]
            if lost and not self._dl_lost:
                self._dl_lost = True
                act = int(self.params["NAV_DLL_ACT"])
                dll = {1: FlightMode.LOITER, 2: FlightMode.RTL, 3: FlightMode.LAND}.get(act)
                if dll is None:
                    self.say("Failsafe: GCS link lost (no action)", M.MAV_SEVERITY_WARNING)
                else:
                    self.say(f"Failsafe: GCS link lost, {dll.px4_name}", M.MAV_SEVERITY_CRITICAL)
                    self.set_mode(dll, quiet=True)
            elif not lost and self._dl_lost:
                self._dl_lost = False
                self.say("GCS link regained")

    # --- guidance per mode --------------------------------------------------------------------

    def _enter_loiter_here(self) -> None:
        """Loiter centred so that the vehicle is already on the circle (clockwise), at its height."""
        e = self.estimate
        self.loiter_radius_m = self.params["NAV_LOITER_RAD"]
        if not self.in_air:
            self.loiter_center_ne_m = self.pad_pos_ned_m[:2].copy()
            return
        yaw = math.atan2(e.vel_ned_m_s[1], e.vel_ned_m_s[0])
        right = np.array([-math.sin(yaw), math.cos(yaw)])
        self.loiter_center_ne_m = e.pos_ned_m[:2] + right * self.loiter_radius_m
        self.loiter_alt_m = max(float(-e.pos_ned_m[2]), self.ground_alt_m + 10.0)
        self.loiter_ccw = False

    def _fly(self, dt_s: float) -> FloatArray:
        if self.crashed or not self.armed or self.terminated:
            return np.array([0.0, 0.0, 0.0, 0.0])  # termination: surfaces neutral, throttle off
        if self.landed:
            if self.mode in (FlightMode.TAKEOFF, FlightMode.MISSION):
                self._request_launch()
            return np.array([0.0, 0.0, 0.0, 0.0])
        e = self.estimate
        pos_ne, vel_ne = e.pos_ned_m[:2], e.vel_ned_m_s[:2]
        alt = float(-e.pos_ned_m[2])
        climb = float(-e.vel_ned_m_s[2])
        roll_lim = self.att.gains.roll_limit_rad
        speed_sp = self.airspeed_sp_m_s
        pitch_min: float | None = None
        climb_sp: float | None = None
        mode = self.mode
        if mode == FlightMode.OFFBOARD:
            return self._fly_offboard(dt_s)
        if mode in (FlightMode.MANUAL, FlightMode.STABILIZED):
            return self._fly_manual(dt_s)
        if mode == FlightMode.POSCTL:
            accel, alt_sp, roll_stick, climb_sp = self._fly_posctl(pos_ne, vel_ne, alt)
            roll_sp = roll_stick * roll_lim if accel is None else self.l1.roll_for_accel(accel, roll_lim)
            pitch_sp, throttle = self.tecs.update(alt, climb, e.airspeed_m_s, alt_sp, speed_sp, dt_s,
                                                  climb_rate_sp_m_s=climb_sp)  # fmt: skip
            return self._attitude(roll_sp, pitch_sp, throttle, dt_s)
        if mode == FlightMode.TAKEOFF:
            a = self.pad_pos_ned_m[:2]
            b = a + 5000.0 * np.array([math.cos(self.pad_heading_rad), math.sin(self.pad_heading_rad)])
            accel = self.l1.line(pos_ne, vel_ne, a, b)
            # a target under the hand launch's release height: hold that height (PX4 climbs out, then loiters)
            alt_sp = self.home_alt_m + max(self.takeoff_alt_m, self.params["SIM_LAUNCH_ALT"])
            pitch_min = self.params["FW_TKO_PITCH_MIN"] * _DEG if alt < alt_sp - 10.0 else None
            roll_lim = min(roll_lim, 15 * _DEG)
            if alt > alt_sp - 3.0:
                self.say("Takeoff finished")
                self.set_mode(self._takeoff_then)
                self.loiter_alt_m = max(alt_sp, alt)  # a target under the climb-out: loiter there (not lower)
        elif mode == FlightMode.MISSION:
            accel, alt_sp, land = self._fly_mission(pos_ne, vel_ne, alt)
            if land is not None:
                speed_sp, climb_sp, pitch_min = land
                if self._flaring:
                    throttle_max = self.params["FW_THR_MIN"]
                    roll_sp = self.l1.roll_for_accel(accel, min(roll_lim, 10 * _DEG))
                    pitch_sp, _ = self.tecs.update(alt, climb, e.airspeed_m_s, alt_sp, speed_sp, dt_s,
                                                   climb_rate_sp_m_s=climb_sp)  # fmt: skip
                    return self._attitude(roll_sp, max(pitch_sp, 0.0), throttle_max, dt_s)
        elif mode == FlightMode.RTL:
            dest, _ = self.rtl_destination()
            dest_ne = dest[:2]
            r = self.params["NAV_LOITER_RAD"]
            rtl_alt = self.home_alt_m + self.params["RTL_RETURN_ALT"]
            # return at least RTL_RETURN_ALT high (keeping a higher altitude up to 120 m), then loiter at it
            near = float(np.hypot(*(pos_ne - dest_ne))) < 3 * r
            alt_sp = rtl_alt if near else max(rtl_alt, min(alt, self.home_alt_m + 120.0))
            accel = self.l1.loiter(pos_ne, vel_ne, dest_ne, r, clockwise=True)
        elif mode == FlightMode.LAND:
            course = self._land_course_rad
            b = pos_ne + 1000.0 * np.array([math.cos(course), math.sin(course)])
            accel = self.l1.line(pos_ne, vel_ne, pos_ne - 10.0 * np.array([math.cos(course), math.sin(course)]), b)
            speed_sp = max(self.params["FW_AIRSPD_MIN"] + 2.0, 14.0)
            climb_sp = -max(e.airspeed_m_s, 10.0) * math.tan(self.params["FW_LND_ANG"] * _DEG)
            alt_sp = self.ground_alt_m
            if alt - self.ground_alt_m < self.params["FW_LND_FLALT"]:
                self.park_request = True
        else:  # LOITER
            accel = self.l1.loiter(pos_ne, vel_ne, self.loiter_center_ne_m, self.loiter_radius_m, not self.loiter_ccw)
            alt_sp = self.loiter_alt_m
        roll_sp = self.l1.roll_for_accel(accel, roll_lim)
        pitch_sp, throttle = self.tecs.update(
            alt, climb, e.airspeed_m_s, alt_sp, speed_sp, dt_s, pitch_min_rad=pitch_min, climb_rate_sp_m_s=climb_sp
        )
        return self._attitude(roll_sp, pitch_sp, throttle, dt_s)

    def _attitude(self, roll_sp: float, pitch_sp: float, throttle: float, dt_s: float) -> FloatArray:
        e = self.estimate
        self.setpoints = (roll_sp, pitch_sp, throttle)
        rates_sp = self.att.rates_for_angles(e.euler_rad, roll_sp, pitch_sp, e.airspeed_m_s)
        ail, ele, rud = self.att.surfaces_for_rates(e.rates_rad_s, rates_sp, e.airspeed_m_s, dt_s)
        return np.array([ail, ele, rud, throttle])

    def _fly_posctl(
        self, pos_ne: FloatArray, vel_ne: FloatArray, alt: float
    ) -> tuple[float | None, float, float, float | None]:
        """POSCTL (module docstring): (lateral acceleration m/s^2, or None while the roll stick banks),
        height setpoint m above the origin, roll stick [-1, 1], climb-rate setpoint m/s (None: hold)."""
        pitch_in, roll_in, _, _ = self.manual
        accel: float | None = None
        if abs(roll_in) > POSCTL_DEADZONE:
            self._hold_line_ne = None  # banking by stick: the course is captured again on release
        else:
            roll_in = 0.0
            if self._hold_line_ne is None:
                speed = float(np.hypot(*vel_ne))
                course = math.atan2(vel_ne[1], vel_ne[0]) if speed > 3.0 else self.estimate.euler_rad[2]
                self._hold_line_ne = (pos_ne.copy(), np.array([math.cos(course), math.sin(course)]))
            a, u = self._hold_line_ne
            accel = self.l1.line(pos_ne, vel_ne, a, a + 5000.0 * u)
        climb_sp: float | None = None
        if abs(pitch_in) > POSCTL_DEADZONE:
            self._hold_alt_m = None
            climb_sp = pitch_in * (self.params["FW_T_CLMB_MAX"] if pitch_in > 0 else self.params["FW_T_SINK_MAX"])
        elif self._hold_alt_m is None:
            self._hold_alt_m = alt
        alt_sp = alt if self._hold_alt_m is None else self._hold_alt_m
        return accel, alt_sp, roll_in, climb_sp

    def _request_launch(self) -> None:
        if self.launch_request is not None:
            return
        pos = self.pad_pos_ned_m.copy()
        pos[2] -= self.params["SIM_LAUNCH_ALT"]
        if self.mode == FlightMode.MISSION:
            self._takeoff_then = FlightMode.MISSION
            self.takeoff_alt_m = self.params["MIS_TAKEOFF_ALT"]
            self.mode = FlightMode.TAKEOFF
        self.launch_request = LaunchRequest(pos, self.pad_heading_rad, self.params["FW_AIRSPD_TRIM"])

    def _fly_mission(
        self, pos_ne: FloatArray, vel_ne: FloatArray, alt: float
    ) -> tuple[float, float, tuple[float, float | None, float | None] | None]:
        """AUTO.MISSION: (lateral acceleration m/s^2, height setpoint m above the origin, and for a
        landing (airspeed m/s, climb-rate m/s or None, pitch floor or None), else None); sequences the
        items (DO items at once, DO_JUMP as PX4: jump param2 times, -1 for ever, then go on)."""
        for _ in range(2 * len(self.mission) + 2):  # non-position items are consumed immediately
            if self.mission_current >= len(self.mission):
                # the end of the mission: loiter at the last position item (PX4 fixed-wing behaviour)
                self.set_mode(FlightMode.LOITER)
                return self.l1.loiter(pos_ne, vel_ne, self.loiter_center_ne_m, self.loiter_radius_m, True), alt, None
            item = self.mission[self.mission_current]
            c = item.command
            if c == M.MAV_CMD_DO_CHANGE_SPEED:
                if item.param2 > 0:
                    self.change_speed(item.param2)
                elif item.param2 == -2.0:
                    self.change_speed(-2.0)
                self._advance()
                continue
            if c == M.MAV_CMD_DO_LAND_START:
                self._advance()
                continue
            if c == M.MAV_CMD_DO_JUMP:
                done, repeat = self._jump_counts.get(item.seq, 0), int(item.param2)
                if repeat < 0 or done < repeat:
                    self._jump_counts[item.seq] = done + 1
                    self.mission_current = int(item.param1)
                    self.events.mission_current_changed = True
                    self._reset_item_state()
                    self._mission_was_past = False
                else:
                    log.info("vehicle %d: DO_JUMP %d: %d repetitions completed", self.sysid, item.seq, repeat)
                    self._advance()
                continue
            if c == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                self._advance(reached=True)
                self.set_mode(FlightMode.RTL)
                return 0.0, alt, None
            break
        else:  # only DO items jumping among themselves: hold here
            return self.l1.loiter(pos_ne, vel_ne, self.loiter_center_ne_m, self.loiter_radius_m, True), alt, None
        target = self.item_target_ned(item)
        tgt_ne = target[:2]
        if self._mission_leg_start_ne is None:
            self._mission_leg_start_ne = pos_ne.copy()
        start = self._mission_leg_start_ne
        if item.command == M.MAV_CMD_NAV_LAND:
            return self._fly_landing(target, start, pos_ne, vel_ne, alt)
        if item.command in LOITER_ITEMS:
            return self._fly_loiter_item(item, target, pos_ne, vel_ne, alt), float(-target[2]), None
        alt_sp = float(-target[2])
        acc_r = self.acceptance_radius_m(item.param2, float(np.hypot(*vel_ne)))
        dist = float(np.hypot(*(tgt_ne - pos_ne)))
        leg = tgt_ne - start
        leg_m = float(np.hypot(*leg))
        # past the waypoint: beyond the line through it square to the leg (from the leg's start)
        past = leg_m > 1.0 and float(leg @ (pos_ne - tgt_ne)) > 0.0
        crossed, self._mission_was_past = past and not self._mission_was_past, past
        # fixed-wing acceptance (PX4): horizontally within the acceptance radius, or crossing abeam of
        # it within ABEAM_FACTOR times that; and within NAV_FW_ALT_RAD of the waypoint's height
        near = dist <= acc_r or (crossed and dist <= ABEAM_FACTOR * acc_r)
        if near and abs(alt - alt_sp) <= self.params["NAV_FW_ALT_RAD"]:
            self.loiter_center_ne_m = tgt_ne.copy()
            self.loiter_alt_m = alt_sp
            self.loiter_radius_m = self.params["NAV_LOITER_RAD"]
            self._advance(reached=True)
            self._mission_leg_start_ne = tgt_ne.copy()
            self._mission_was_past = False
            return self.l1.line(pos_ne, vel_ne, start, tgt_ne), alt_sp, None
        if past:
            # missed it (too far off, or not yet at its height): turn back and fly straight at it, as
            # PX4's fixed-wing guidance does past a waypoint, instead of flying its line on for ever
            return self.l1.line(pos_ne, vel_ne, pos_ne, tgt_ne), alt_sp, None
        return self.l1.line(pos_ne, vel_ne, start, tgt_ne), alt_sp, None

    def _next_position_item(self) -> MissionItem | None:
        for item in self.mission[self.mission_current + 1 :]:
            if item.command in POSITION_ITEMS:
                return item
        return None

    def _fly_loiter_item(
        self, item: MissionItem, target: FloatArray, pos_ne: FloatArray, vel_ne: FloatArray, alt: float
    ) -> float:
        """A loiter item as PX4's fixed-wing navigator flies it; returns the lateral acceleration.

        Circle the item's point (radius: LOITER_TO_ALT param2, else param3; not finite or 0:
        NAV_LOITER_RAD; under 25 m: 25 m; negative: counter-clockwise) at its height. The item's
        position counts as reached within max(1.2 x radius, the acceptance radius) of the centre and
        (not for LOITER_TO_ALT) NAV_FW_ALT_RAD of its height (PX4's MissionBlock::is_mission_item_reached);
        from then LOITER_TIME waits param1 s, LOITER_TURNS param1 turns (the angle swept about the
        centre), LOITER_TO_ALT until the height is within NAV_FW_ALT_RAD; LOITER_UNLIM never ends.
        With 'heading required' (param2; LOITER_TO_ALT param1) the item ends only when the course
        points at the next waypoint (LOITER_EXIT_TOL_RAD), so the aircraft leaves on the tangent."""
        c = item.command
        tgt_ne = target[:2]
        alt_sp = float(-target[2])
        r_param = item.param2 if c == M.MAV_CMD_NAV_LOITER_TO_ALT else item.param3
        if math.isfinite(r_param) and r_param != 0:
            r = math.copysign(max(25.0, abs(r_param)), r_param)
        else:
            r = self.params["NAV_LOITER_RAD"]
        self.loiter_center_ne_m, self.loiter_alt_m = tgt_ne.copy(), alt_sp
        self.loiter_radius_m, self.loiter_ccw = abs(r), r < 0
        accel = self.l1.loiter(pos_ne, vel_ne, tgt_ne, abs(r), clockwise=r > 0)
        if c == M.MAV_CMD_NAV_LOITER_UNLIM:
            return accel
        rel = pos_ne - tgt_ne
        dist = float(np.hypot(*rel))
        at_alt = abs(alt - alt_sp) <= self.params["NAV_FW_ALT_RAD"]
        angle = math.atan2(float(rel[1]), float(rel[0]))
        if self._item_reached_s is None:
            reach_m = max(1.2 * abs(r), self.acceptance_radius_m(0.0, float(np.hypot(*vel_ne))))
            if dist <= reach_m and (at_alt or c == M.MAV_CMD_NAV_LOITER_TO_ALT):
                self._item_reached_s, self._item_angle_rad, self._item_swept_rad = self.time_s, angle, 0.0
            return accel
        assert self._item_angle_rad is not None
        self._item_swept_rad += (angle - self._item_angle_rad + math.pi) % (2 * math.pi) - math.pi
        self._item_angle_rad = angle
        if c == M.MAV_CMD_NAV_LOITER_TIME:
            done = self.time_s - self._item_reached_s >= item.param1
        elif c == M.MAV_CMD_NAV_LOITER_TURNS:
            done = abs(self._item_swept_rad) >= 2 * math.pi * item.param1
        else:
            done = at_alt
        heading_required = item.param1 if c == M.MAV_CMD_NAV_LOITER_TO_ALT else item.param2
        nxt = self._next_position_item()
        if done and math.isfinite(heading_required) and heading_required != 0 and nxt is not None:
            p = self.item_target_ned(nxt)[:2] - pos_ne
            bearing = math.atan2(float(p[1]), float(p[0]))
            course = math.atan2(float(vel_ne[1]), float(vel_ne[0]))
            done = abs((bearing - course + math.pi) % (2 * math.pi) - math.pi) <= LOITER_EXIT_TOL_RAD
        if done:
            self._advance(reached=True)
            self._mission_leg_start_ne = pos_ne.copy()
            self._mission_was_past = False
            self._reset_item_state()
        return accel

    def _fly_landing(
        self, target: FloatArray, start_ne: FloatArray, pos_ne: FloatArray, vel_ne: FloatArray, alt: float
    ) -> tuple[float, float, tuple[float, float | None, float | None]]:
        """A mission NAV_LAND as PX4's fixed-wing landing: approach on the line from the previous
        waypoint through the touchdown point, holding the previous waypoint's height until the glide
        slope (FW_LND_ANG up from the touchdown point) is met, then down the slope at the landing
        airspeed (max(FW_AIRSPD_MIN + 2, 14) m/s); below FW_LND_FLALT above the ground: flare (throttle
        FW_THR_MIN, nose not below level, sinking LAND_FLARE_SINK_M_S); touchdown at LAND_TOUCHDOWN_M
        (the sim parks the airframe; COM_DISARM_LAND disarms it). The touchdown height is the item's
        altitude, not below the ground."""
        touch_ne = target[:2]
        touch_alt = max(float(-target[2]), self.ground_alt_m)
        approach = touch_ne - start_ne
        n = float(np.hypot(*approach))
        if n < 1.0:
            v = float(np.hypot(*vel_ne))
            approach = vel_ne / v if v > 1.0 else np.array([math.cos(self.estimate.euler_rad[2]),
                                                              math.sin(self.estimate.euler_rad[2])])  # fmt: skip
        else:
            approach = approach / n
        accel = self.l1.line(pos_ne, vel_ne, touch_ne - 1000.0 * approach, touch_ne + 1000.0 * approach)
        to_go_m = max(0.0, float(approach @ (touch_ne - pos_ne)))
        slope = math.tan(self.params["FW_LND_ANG"] * _DEG)
        glide_alt = touch_alt + to_go_m * slope
        speed_sp = max(self.params["FW_AIRSPD_MIN"] + 2.0, 14.0)
        height = alt - self.ground_alt_m
        if height < self.params["FW_LND_FLALT"]:
            self._flaring = True
        if self._flaring:
            if height < LAND_TOUCHDOWN_M and not self.park_request:
                self.park_request = True
                self._advance(reached=True)
            return accel, touch_alt, (speed_sp, -LAND_FLARE_SINK_M_S, None)
        if glide_alt < self.loiter_alt_m:
            # on the slope (within 5 m of it): its sink rate as the climb demand; above it TECS descends
            on_slope = alt - glide_alt < 5.0
            return accel, glide_alt, (speed_sp, -float(np.hypot(*vel_ne)) * slope if on_slope else None, None)
        return accel, self.loiter_alt_m, (speed_sp, None, None)

    def acceptance_radius_m(self, item_radius_m: float, ground_speed_m_s: float) -> float:
        """Horizontal waypoint acceptance, m: the item's radius (param2; NAV_ACC_RAD when not > 0) or
        the L1 distance at this ground speed (capped at 500 m), whichever is larger (PX4 fixed-wing:
        Navigator::get_acceptance_radius takes the position controller's switch distance)."""
        r = item_radius_m if math.isfinite(item_radius_m) and item_radius_m > 0 else self.params["NAV_ACC_RAD"]
        return max(r, min(self.l1.l1_distance_m(ground_speed_m_s), 500.0))

    def _advance(self, reached: bool = False) -> None:
        if reached:
            self.events.reached.append(self.mission_current)
            self.say(f"Reached mission item {self.mission_current}")
        self.mission_current += 1
        self.events.mission_current_changed = True

    def _fly_offboard_position(self, target: PositionTarget, dt_s: float) -> FloatArray:
        """OFFBOARD on a position or velocity setpoint, as PX4 v1.15's fixed-wing position controller
        flies them: a position is flown to directly and, within 2 NAV_LOITER_RAD, circled clockwise at
        NAV_LOITER_RAD (a fixed-wing cannot stop on it), at its height (down not given: the current one);
        a velocity gives the course (its horizontal direction; the airspeed stays the commanded one) and
        the climb rate (its down part; 0 holds the height); setpoint type idle: throttle off, wings level."""
        e = self.estimate
        pos_ne, vel_ne = e.pos_ned_m[:2], e.vel_ned_m_s[:2]
        alt, climb = float(-e.pos_ned_m[2]), float(-e.vel_ned_m_s[2])
        if target.idle:
            return self._attitude(0.0, 0.0, 0.0, dt_s)
        climb_sp: float | None = None
        if target.pos_ned_m is not None:
            tgt = target.pos_ned_m
            tgt_ne = tgt[:2]
            if math.isfinite(float(tgt[2])):
                self._hold_alt_m = float(-tgt[2])
            elif self._hold_alt_m is None:
                self._hold_alt_m = alt
            alt_sp = self._hold_alt_m
            r = self.params["NAV_LOITER_RAD"]
            if float(np.hypot(*(tgt_ne - pos_ne))) < 2.0 * r:
                accel = self.l1.loiter(pos_ne, vel_ne, tgt_ne, r, clockwise=True)
            else:
                accel = self.l1.line(pos_ne, vel_ne, pos_ne, tgt_ne)
        else:
            v = target.vel_ned_m_s if target.vel_ned_m_s is not None else np.zeros(3)
            h = float(np.hypot(v[0], v[1]))
            accel = self.l1.line(pos_ne, vel_ne, pos_ne, pos_ne + 1000.0 * v[:2] / h) if h > 0.5 else 0.0
            if abs(float(v[2])) > 0.1:
                climb_sp, self._hold_alt_m = -float(v[2]), None
            elif self._hold_alt_m is None:
                self._hold_alt_m = alt
            alt_sp = alt if self._hold_alt_m is None else self._hold_alt_m
        roll_sp = self.l1.roll_for_accel(accel, self.att.gains.roll_limit_rad)
        pitch_sp, throttle = self.tecs.update(alt, climb, e.airspeed_m_s, alt_sp, self.airspeed_sp_m_s, dt_s,
                                              climb_rate_sp_m_s=climb_sp)  # fmt: skip
        return self._attitude(roll_sp, pitch_sp, throttle, dt_s)

    def _fly_offboard(self, dt_s: float) -> FloatArray:
        if self.position_target is not None:
            return self._fly_offboard_position(self.position_target, dt_s)
        sp = self.offboard
        assert sp is not None
        e = self.estimate
        if sp.thrust is not None:
            throttle = max(0.0, min(1.0, sp.thrust))
        else:
            # the speed loop alone (the setpoint's pitch decides the climb): TECS with the climb being
            # flown as its climb-rate demand, so a commanded climb gets its throttle instead of being
            # fought as an energy error (the airspeed would sag by several m/s in a climb)
            climb = float(-e.vel_ned_m_s[2])
            _, throttle = self.tecs.update(
                float(-e.pos_ned_m[2]), climb, e.airspeed_m_s, float(-e.pos_ned_m[2]), self.airspeed_sp_m_s, dt_s,
                climb_rate_sp_m_s=climb,
            )  # fmt: skip
        if sp.quat is not None:
            roll_sp, pitch_sp, _ = quat_to_euler(sp.quat)
            self.setpoints = (roll_sp, pitch_sp, throttle)
            rates = self.att.rates_for_angles(e.euler_rad, roll_sp, pitch_sp, e.airspeed_m_s)
            if sp.body_rates_rad_s is not None:
                rates = tuple(a + b for a, b in zip(rates, sp.body_rates_rad_s, strict=True))  # type: ignore[assignment]
        elif sp.body_rates_rad_s is not None:
            rates = (float(sp.body_rates_rad_s[0]), float(sp.body_rates_rad_s[1]), float(sp.body_rates_rad_s[2]))
        else:
            rates = (0.0, 0.0, 0.0)
        ail, ele, rud = self.att.surfaces_for_rates(e.rates_rad_s, rates, e.airspeed_m_s, dt_s)
        return np.array([ail, ele, rud, throttle])

    def _fly_manual(self, dt_s: float) -> FloatArray:
        """MANUAL: MANUAL_CONTROL sticks straight to the surfaces; STABILIZED: sticks as roll/pitch angles."""
        pitch_in, roll_in, yaw_in, thr = self.manual
        if self.mode == FlightMode.MANUAL:
            return np.array([roll_in, -pitch_in, -yaw_in, thr])
        g = self.att.gains
        roll_sp = roll_in * g.roll_limit_rad
        pitch_sp = pitch_in * (g.pitch_max_rad if pitch_in > 0 else -g.pitch_min_rad)
        return self._attitude(roll_sp, pitch_sp, thr, dt_s)
