"""One simulated fixed-wing UAV: a thin SI-unit wrapper that composes a JSBSim FGFDMExec.

Frames and units used throughout:

* positions (``pos_ned_m``) are in the local North-East-Down frame of the scenario's
  :class:`~flightsim.geodesy.GeodeticOrigin`, metres, converted from JSBSim's geodetic position
  with pymap3d;
* velocity, wind and attitude vectors are in JSBSim's local NED frame at the aircraft (what a GPS
  or an attitude estimator reports); over the few kilometres of a swarm scenario this frame and the
  origin's differ by under 0.01 deg per km of separation;
* body-frame vectors use x forward, y right, z down; Euler angles are Z-Y-X (yaw, pitch, roll);
* SI units everywhere (m, s, rad, kg, N) except latitude/longitude in degrees.

Per-step cost is kept close to a bare ``FGFDMExec.run()``: :meth:`Aircraft.step` runs JSBSim and
reads two properties to catch NaN; everything else is read lazily in :meth:`Aircraft.state`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NoReturn

import jsbsim
import numpy as np
from numpy.typing import ArrayLike, NDArray

from flightsim import properties as P
from flightsim.constants import KG_M3_PER_SLUG_FT3, KG_PER_SLUG, M_PER_FT, N_PER_LBF
from flightsim.geodesy import GeodeticOrigin
from flightsim.models import MODELS_ROOT

FloatArray = NDArray[np.float64]

MODELS_DIR = str(MODELS_ROOT)
"""JSBSim root directory shipped with the package (aircraft/, engine/, systems/)."""


# Columns of the raw per-aircraft rows a swarm reads for the whole fleet at once (JSBSim units):
# Aircraft.pose_getters -> (N, POSE_COLUMNS), Aircraft.kinematics_getters -> (N, KIN_COLUMNS).
POSE_LAT_DEG, POSE_LON_DEG, POSE_ALT_FT = 0, 1, 2
POSE_EULER_RAD = slice(3, 6)
"""roll, pitch, yaw, rad."""
POSE_COLUMNS = 6
KIN_VEL_NED_FT_S = slice(0, 3)
"""v_north, v_east, v_down, ft/s."""
KIN_BODY_RATES_RAD_S = slice(3, 6)
"""p, q, r, rad/s."""
KIN_FORCE_BODY_LBF = slice(6, 9)
"""f_x, f_y, f_z (aerodynamic + propulsive + ground), lbf."""
KIN_AIRSPEED_FT_S = 9
KIN_MASS_SLUG = 10
KIN_COLUMNS = 11

# Below ~60 Hz the shipped model's ground-contact springs (after a crash) and, below ~30 Hz, its
# propeller-RPM integration go numerically unstable.
MIN_PHYSICS_HZ = 60.0
MAX_PHYSICS_HZ = 2000.0

TURBULENCE_TYPES = {"milspec": 3, "tustin": 4}  # JSBSim atmosphere/turb-type codes
_HUGE = 1e300


class AircraftError(Exception):
    """A UAV could not be built or its simulation broke; the message names the UAV."""


@dataclass(frozen=True)
class AircraftState:
    """Snapshot of one aircraft, SI units. Arrays are read-only float64.

    Attributes:
        time_s: simulated time since the aircraft was initialised, s.
        pos_ned_m: (3,) position in the origin's NED frame, m.
        vel_ned_m_s: (3,) ground (inertial, Earth-relative) velocity, local NED, m/s.
        vel_air_ned_m_s: (3,) air-relative velocity, local NED, m/s (ground velocity minus wind).
        wind_ned_m_s: (3,) wind at the aircraft (steady + turbulence), local NED, m/s.
        euler_rad: (3,) roll, pitch, yaw (true heading) of the body relative to local NED, rad.
        quat_ned_body: (4,) unit quaternion (w, x, y, z) rotating body vectors into local NED.
        body_rates_rad_s: (3,) body angular rates p, q, r, rad/s.
        specific_force_body_m_s2: (3,) non-gravitational force per unit mass in body axes, m/s^2:
            what an ideal accelerometer at the CG reads (about (0, 0, -9.81) in level flight).
        airspeed_m_s: true airspeed, m/s.
        alpha_rad: angle of attack, rad.
        beta_rad: sideslip angle, rad.
        alt_m: height above the origin, m (= -pos_ned_m[2]).
        height_agl_m: JSBSim's height above the (flat) terrain at the origin's height, m.
        lat_deg: geodetic latitude, deg.
        lon_deg: longitude, deg.
        alt_geod_m: height above the WGS-84 ellipsoid, m.
        air_density_kg_m3: air density at the aircraft, kg/m^3.
        throttle: throttle seen by the motor, [0, 1].
        aileron_rad: aileron deflection after the servo, rad (> 0 rolls right).
        elevator_rad: elevator deflection after the servo, rad (> 0 trailing edge down, nose down).
        rudder_rad: rudder deflection after the servo, rad (> 0 trailing edge left, nose left).
        prop_rpm: propeller speed, rev/min.
        thrust_n: propeller thrust, N.
    """

    time_s: float
    pos_ned_m: FloatArray
    vel_ned_m_s: FloatArray
    vel_air_ned_m_s: FloatArray
    wind_ned_m_s: FloatArray
    euler_rad: FloatArray
    quat_ned_body: FloatArray
    body_rates_rad_s: FloatArray
    specific_force_body_m_s2: FloatArray
    airspeed_m_s: float
    alpha_rad: float
    beta_rad: float
    alt_m: float
    height_agl_m: float
    lat_deg: float
    lon_deg: float
    alt_geod_m: float
    air_density_kg_m3: float
    throttle: float
    aileron_rad: float
    elevator_rad: float
    rudder_rad: float
    prop_rpm: float
    thrust_n: float

    @property
    def roll_rad(self) -> float:
        """Roll (bank) angle, rad."""
        return float(self.euler_rad[0])

    @property
    def pitch_rad(self) -> float:
        """Pitch attitude, rad."""
        return float(self.euler_rad[1])

    @property
    def yaw_rad(self) -> float:
        """Yaw (true heading), rad, in [0, 2 pi)."""
        return float(self.euler_rad[2])


def _zero() -> float:
    return 0.0


def _readonly(values: list[float] | tuple[float, ...]) -> FloatArray:
    a = np.array(values, dtype=np.float64)
    a.flags.writeable = False
    return a


def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """Unit quaternion (4,) (w, x, y, z), w >= 0, of Z-Y-X Euler angles: rotates body vectors into NED."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    q = np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )
    return -q if q[0] < 0.0 else q


class _CaptureLogger(jsbsim.FGLogger):  # type: ignore[misc]
    """Collects JSBSim's warnings and errors so an AircraftError can quote them."""

    def __init__(self) -> None:
        super().__init__()
        self.records: list[str] = []
        self._level: Any = None
        self._parts: list[str] = []

    def set_level(self, level: Any) -> None:
        self._level = level
        self._parts = []

    def file_location(self, filename: str, line: int) -> None:
        self._parts.append(f"{filename}:{line}: ")

    def message(self, message: str) -> None:
        self._parts.append(message)

    def format(self, format: Any) -> None:  # noqa: A002 - JSBSim's callback name
        pass

    def flush(self) -> None:
        text = "".join(self._parts).strip()
        if text and self._level is not None and int(self._level) >= int(jsbsim.LogLevel.WARN):
            self.records.append(text)
        self._parts = []


class Aircraft:
    """One UAV simulated by its own JSBSim FGFDMExec (composed, not subclassed).

    The aircraft starts in wings-level flight at ``pos_ned_m`` with the given heading and true
    airspeed, flight-path angle zero and angle of attack ``alpha_rad``. JSBSim's own trim does not
    support the shipped electric propulsion, so settle it with a hold loop from
    :mod:`flightsim.control` (a few seconds).

    Args:
        name: the UAV's name, quoted in every error.
        origin: origin of the local NED frame; the terrain is flat at ``origin.alt_m``.
        pos_ned_m: (3,) initial position in the origin's NED frame, m; must be above ground.
        heading_rad: initial true heading, rad.
        airspeed_m_s: initial true airspeed, m/s (> 0).
        physics_hz: JSBSim integration rate, Hz.
        model: JSBSim model name under ``root_dir/aircraft``.
        alpha_rad: initial angle of attack, rad (pitch = alpha for level flight).
        root_dir: JSBSim root directory; defaults to the models shipped with the package.
    """

    def __init__(
        self,
        name: str,
        origin: GeodeticOrigin,
        pos_ned_m: ArrayLike,
        heading_rad: float,
        airspeed_m_s: float,
        physics_hz: float = 120.0,
        model: str = "aerosonde_uav",
        *,
        alpha_rad: float = 0.0,
        root_dir: str | None = None,
    ) -> None:
        self.name = name
        self.origin = origin
        self.model = model
        pos = np.asarray(pos_ned_m, dtype=float)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise AircraftError(f"UAV {name!r}: pos_ned_m must be 3 finite numbers, got {pos_ned_m!r}")
        for label, value in (("heading_rad", heading_rad), ("alpha_rad", alpha_rad)):
            if not math.isfinite(value):
                raise AircraftError(f"UAV {name!r}: {label} must be finite, got {value!r}")
        if not (math.isfinite(airspeed_m_s) and airspeed_m_s > 0.0):
            raise AircraftError(f"UAV {name!r}: airspeed_m_s must be finite and > 0, got {airspeed_m_s!r}")
        if not (math.isfinite(physics_hz) and MIN_PHYSICS_HZ <= physics_hz <= MAX_PHYSICS_HZ):
            raise AircraftError(
                f"UAV {name!r}: physics_hz must be in [{MIN_PHYSICS_HZ:g}, {MAX_PHYSICS_HZ:g}], got {physics_hz!r}"
            )
        if -pos[2] <= 0.0:
            raise AircraftError(
                f"UAV {name!r}: initial altitude {-pos[2]:.2f} m is at or below the ground at the origin "
                "(pos_ned_m[2] must be negative: NED z points down)"
            )
        self.physics_hz = float(physics_hz)
        self.dt_s = 1.0 / self.physics_hz
        self.root_dir = root_dir if root_dir is not None else MODELS_DIR

        self._fdm = self._load(model)
        self._fdm.set_dt(self.dt_s)
        pm = self._fdm.get_property_manager()

        lat, lon, h = origin.ned_to_geodetic(pos)
        fdm = self._fdm
        fdm[P.IC_TERRAIN_ELEVATION_FT] = origin.alt_m / M_PER_FT
        fdm[P.IC_LAT_GEOD_DEG] = float(lat)
        fdm[P.IC_LON_GC_DEG] = float(lon)
        fdm[P.IC_H_SL_FT] = float(h) / M_PER_FT
        # Order matters: JSBSim's IC setters recompute the orientation from the current airspeed,
        # so the speed goes first and the heading last (setting beta before vt zeroes psi).
        fdm[P.IC_VT_FPS] = float(airspeed_m_s) / M_PER_FT
        fdm[P.IC_ALPHA_RAD] = float(alpha_rad)
        fdm[P.IC_GAMMA_RAD] = 0.0
        fdm[P.IC_BETA_RAD] = 0.0
        fdm[P.IC_PHI_RAD] = 0.0
        fdm[P.IC_PSI_TRUE_RAD] = float(heading_rad)
        fdm[P.IC_P_RAD_S] = 0.0
        fdm[P.IC_Q_RAD_S] = 0.0
        fdm[P.IC_R_RAD_S] = 0.0
        self._run_ic()
        # JSBSim's h-sl is not exactly the ellipsoidal height pymap3d uses (0.6 mm per 100 m at
        # 47 deg): correct the IC once so the aircraft starts exactly at pos_ned_m.
        h_err_m = float(h) - fdm[P.POS_GEOD_ALT_FT] * M_PER_FT
        if abs(h_err_m) > 1e-6:
            fdm[P.IC_H_SL_FT] = (float(h) + h_err_m) / M_PER_FT
            self._run_ic()

        def getter(prop: str) -> Callable[[], float]:
            node = pm.get_node(prop)
            if node is None:
                raise AircraftError(f"UAV {name!r}: model {model!r} has no JSBSim property {prop!r}")
            return node.get_double_value  # type: ignore[no-any-return]

        def optional_getter(prop: str) -> Callable[[], float] | None:
            node = pm.get_node(prop)
            return None if node is None else node.get_double_value  # type: ignore[no-any-return]

        def setter(prop: str) -> Callable[[float], Any]:
            node = pm.get_node(prop)
            if node is None:
                raise AircraftError(f"UAV {name!r}: model {model!r} has no JSBSim property {prop!r}")
            return node.set_double_value  # type: ignore[no-any-return]

        # Bound node accessors: ~0.1 us each instead of a path lookup per read.
        self._g_time = getter(P.SIM_TIME_S)
        self._g_lat = getter(P.POS_LAT_GEOD_DEG)
        self._g_lon = getter(P.POS_LON_DEG)
        self._g_alt_ft = getter(P.POS_GEOD_ALT_FT)
        self._g_agl_ft = getter(P.POS_H_AGL_FT)
        self._g_vel = tuple(getter(p) for p in (P.VEL_NORTH_FPS, P.VEL_EAST_FPS, P.VEL_DOWN_FPS))
        self._g_uvw_aero = tuple(getter(p) for p in (P.VEL_U_AERO_FPS, P.VEL_V_AERO_FPS, P.VEL_W_AERO_FPS))
        self._g_wind = tuple(
            getter(p) for p in (P.ATMO_TOTAL_WIND_NORTH_FPS, P.ATMO_TOTAL_WIND_EAST_FPS, P.ATMO_TOTAL_WIND_DOWN_FPS)
        )
        self._g_euler = tuple(getter(p) for p in (P.ATT_PHI_RAD, P.ATT_THETA_RAD, P.ATT_PSI_RAD))
        self._g_pqr = tuple(getter(p) for p in (P.VEL_P_RAD_S, P.VEL_Q_RAD_S, P.VEL_R_RAD_S))
        self._g_force = tuple(getter(p) for p in (P.FORCE_BX_TOTAL_LBS, P.FORCE_BY_TOTAL_LBS, P.FORCE_BZ_TOTAL_LBS))
        self._g_mass = getter(P.INERTIA_MASS_SLUGS)
        self._g_vt = getter(P.VEL_VT_FPS)
        self._g_alpha = getter(P.AERO_ALPHA_RAD)
        self._g_beta = getter(P.AERO_BETA_RAD)
        self._g_rho = getter(P.ATMO_RHO_SLUGS_FT3)
        self._g_throttle = getter(P.FCS_THROTTLE_POS_NORM)
        self._g_surfaces = tuple(
            getter(p) for p in (P.FCS_AILERON_POS_RAD, P.FCS_ELEVATOR_POS_RAD, P.FCS_RUDDER_POS_RAD)
        )
        # Propeller properties exist only for propeller-driven models (0 for others).
        g_rpm = optional_getter(P.PROP_RPM)
        g_thrust = optional_getter(P.PROP_THRUST_LBS)
        self._g_rpm: Callable[[], float] = g_rpm if g_rpm is not None else _zero
        self._g_thrust: Callable[[], float] = g_thrust if g_thrust is not None else _zero
        # NaN watch, read after every step: airspeed (from the state JSBSim just integrated),
        # body x acceleration (computed last, from all forces) and the propeller speed (the one
        # state a NaN throttle reaches first).
        self._g_udot = getter(P.ACC_UDOT_FTPS2)
        self._g_watch3: Callable[[], float] = g_rpm if g_rpm is not None else _zero
        self._s_controls = tuple(
            setter(p)
            for p in (P.FCS_AILERON_CMD_NORM, P.FCS_ELEVATOR_CMD_NORM, P.FCS_RUDDER_CMD_NORM, P.FCS_THROTTLE_CMD_NORM)
        )
        self._failure: str | None = None
        self._check_finite("after initialisation")
        if self._g_agl_ft() <= 0.0:
            agl_m = self._g_agl_ft() * M_PER_FT
            raise AircraftError(f"UAV {name!r}: initial height above ground {agl_m:.2f} m is <= 0")

    # --- construction -------------------------------------------------------------------------

    def _load(self, model: str) -> Any:
        """A FGFDMExec with ``model`` loaded; JSBSim's log is captured and quoted on failure."""
        capture = _CaptureLogger()
        previous = jsbsim.get_logger()
        jsbsim.set_logger(capture)
        try:
            try:
                fdm = jsbsim.FGFDMExec(self.root_dir, None)
                fdm.set_debug_level(0)
                fdm.disable_output()
                ok = fdm.load_model(model)
            except jsbsim.BaseError as exc:
                raise AircraftError(
                    f"UAV {self.name!r}: JSBSim could not load model {model!r} from {self.root_dir!r}: {exc}".strip()
                ) from exc
        finally:
            jsbsim.set_logger(previous)
        if not ok:
            detail = "; ".join(capture.records[-3:]) or "load_model returned false"
            raise AircraftError(
                f"UAV {self.name!r}: JSBSim could not load model {model!r} from {self.root_dir!r}: {detail}"
            )
        return fdm

    def _run_ic(self) -> None:
        try:
            ok = self._fdm.run_ic()
        except jsbsim.BaseError as exc:
            raise AircraftError(f"UAV {self.name!r}: JSBSim failed to initialise model {self.model!r}: {exc}") from exc
        if not ok:
            raise AircraftError(
                f"UAV {self.name!r}: JSBSim failed to initialise model {self.model!r} (run_ic returned false)"
            )

    # --- raw access ---------------------------------------------------------------------------

    @property
    def fdm(self) -> Any:
        """The underlying jsbsim.FGFDMExec (for tools and tests; prefer the methods here)."""
        return self._fdm

    @property
    def time_s(self) -> float:
        """Simulated time since initialisation, s."""
        return float(self._g_time())

    def lla(self) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_geod_m): the raw geodetic position, cheap (three property reads).

        Swarm code collects these for many aircraft and converts them with one vectorised
        :meth:`GeodeticOrigin.geodetic_to_ned` call.
        """
        return self._g_lat(), self._g_lon(), self._g_alt_ft() * M_PER_FT

    def euler_rad(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) in rad, cheap (three property reads)."""
        g = self._g_euler
        return g[0](), g[1](), g[2]()

    def pose_raw(self) -> tuple[float, float, float, float, float, float]:
        """(lat_deg, lon_deg, alt_geod_m, roll_rad, pitch_rad, yaw_rad): :meth:`lla` and
        :meth:`euler_rad` in one call, for a swarm's per-physics-step collision poses."""
        g = self._g_euler
        return self._g_lat(), self._g_lon(), self._g_alt_ft() * M_PER_FT, g[0](), g[1](), g[2]()

    def pose_getters(self) -> tuple[Callable[[], float], ...]:
        """The six bound property readers behind :meth:`pose_raw`: (lat_deg, lon_deg, alt_geod_ft,
        roll_rad, pitch_rad, yaw_rad). The altitude is in **feet** (multiply by :data:`M_PER_FT`).

        For :class:`flightsim.swarm.Swarm`, which reads every aircraft's pose each physics step into
        one array (a flat list of readers avoids a Python call and a tuple per aircraft).
        """
        g = self._g_euler
        return self._g_lat, self._g_lon, self._g_alt_ft, g[0], g[1], g[2]

    def kinematics_getters(self) -> tuple[Callable[[], float], ...]:
        """The eleven bound property readers behind :meth:`kinematics_raw`, in JSBSim units:
        (v_n, v_e, v_d ft/s, p, q, r rad/s, f_x, f_y, f_z lbf, airspeed ft/s, mass slug).

        For :class:`flightsim.swarm.Swarm`, which converts the whole fleet's at once with the same
        operations as :meth:`kinematics_raw` (so the same bits).
        """
        return (*self._g_vel, *self._g_pqr, *self._g_force, self._g_vt, self._g_mass)

    def watch_getters(self) -> tuple[Callable[[], float], ...]:
        """The two bound readers of :meth:`check_finite` that neither :meth:`pose_getters` nor
        :meth:`kinematics_getters` has: (body x acceleration ft/s^2, propeller rpm or a constant 0).

        check_finite tests vt + udot + rpm + alt_ft + lat; :class:`flightsim.swarm.Swarm` reads these
        two with the others right after each aircraft's last step of a control period, makes the same
        test and calls check_finite (which names the culprits) only where it fails.
        """
        return self._g_udot, self._g_watch3

    def property_getters(self, props: tuple[str, ...]) -> tuple[Callable[[], float], ...]:
        """Bound readers of any JSBSim properties (JSBSim units), for a swarm's inner loops
        (:class:`flightsim.swarm.InnerLoop`); raises AircraftError naming the UAV for a missing one."""
        pm = self._fdm.get_property_manager()
        out = []
        for prop in props:
            node = pm.get_node(prop)
            if node is None:
                raise AircraftError(f"UAV {self.name!r}: model {self.model!r} has no JSBSim property {prop!r}")
            out.append(node.get_double_value)
        return tuple(out)

    def control_setters(self) -> tuple[Callable[[float], Any], ...]:
        """The four bound command writers behind :meth:`set_controls` (aileron, elevator, rudder,
        throttle), **without** its finite check and clipping: callers must do both (as
        :class:`flightsim.swarm.Swarm` does for the whole fleet at once)."""
        return self._s_controls

    # --- commands -----------------------------------------------------------------------------

    def set_controls(self, aileron: float, elevator: float, rudder: float, throttle: float) -> None:
        """Set normalised commands; they pass through the model's servos (lag, rate and travel limits).

        aileron, elevator, rudder: [-1, 1] of full travel (clipped). Signs follow JSBSim and
        Beard & McLain: aileron > 0 rolls right, elevator > 0 is trailing edge down (nose down),
        rudder > 0 is trailing edge left (nose left).
        throttle: [0, 1] (clipped).
        Raises AircraftError on a non-finite command.
        """
        if not all(math.isfinite(x) for x in (aileron, elevator, rudder, throttle)):
            raise AircraftError(
                f"UAV {self.name!r}: non-finite control command "
                f"(aileron={aileron!r}, elevator={elevator!r}, rudder={rudder!r}, throttle={throttle!r})"
            )
        sa, se, sr, st = self._s_controls
        sa(min(1.0, max(-1.0, float(aileron))))
        se(min(1.0, max(-1.0, float(elevator))))
        sr(min(1.0, max(-1.0, float(rudder))))
        st(min(1.0, max(0.0, float(throttle))))

    def set_wind(
        self,
        wind_ned_m_s: ArrayLike,
        turbulence_severity: int = 0,
        turbulence_wind_20ft_m_s: float = 0.0,
        seed: int | None = None,
        turbulence_model: str = "milspec",
    ) -> None:
        """Set JSBSim's own steady wind and turbulence for this aircraft.

        wind_ned_m_s: (3,) steady wind in local NED, m/s: the velocity of the air (a wind *from*
            the west is +east).
        turbulence_severity: MIL-F-8785C probability-of-exceedance index, 0 (off) to 7; 1 light,
            3 moderate, 5 severe. Used by JSBSim above ~2000 ft AGL.
        turbulence_wind_20ft_m_s: mean wind 20 ft above ground, m/s, which sets the turbulence
            intensity below ~1000 ft AGL.
        seed: seed of JSBSim's turbulence generator; None keeps the current stream. Set it once,
            not every step (re-seeding destroys the correlation of the gusts).
        turbulence_model: "milspec" (Dryden form) or "tustin".
        """
        w = np.asarray(wind_ned_m_s, dtype=float)
        if w.shape != (3,) or not np.all(np.isfinite(w)):
            raise AircraftError(f"UAV {self.name!r}: wind_ned_m_s must be 3 finite numbers, got {wind_ned_m_s!r}")
        if int(turbulence_severity) != turbulence_severity or not 0 <= turbulence_severity <= 7:
            raise AircraftError(
                f"UAV {self.name!r}: turbulence_severity must be an integer 0..7, got {turbulence_severity!r}"
            )
        if not (math.isfinite(turbulence_wind_20ft_m_s) and turbulence_wind_20ft_m_s >= 0.0):
            raise AircraftError(
                f"UAV {self.name!r}: turbulence_wind_20ft_m_s must be finite and >= 0, got {turbulence_wind_20ft_m_s!r}"
            )
        if turbulence_model not in TURBULENCE_TYPES:
            raise AircraftError(
                f"UAV {self.name!r}: turbulence_model must be one of {sorted(TURBULENCE_TYPES)}, "
                f"got {turbulence_model!r}"
            )
        fdm = self._fdm
        fdm[P.ATMO_WIND_NORTH_FPS] = w[0] / M_PER_FT
        fdm[P.ATMO_WIND_EAST_FPS] = w[1] / M_PER_FT
        fdm[P.ATMO_WIND_DOWN_FPS] = w[2] / M_PER_FT
        if seed is not None:
            fdm[P.ATMO_RANDOM_SEED] = float(int(seed))
        if turbulence_severity == 0:
            fdm[P.ATMO_TURB_TYPE] = 0.0
            fdm[P.ATMO_TURB_MILSPEC_SEVERITY] = 0.0
        else:
            fdm[P.ATMO_TURB_TYPE] = float(TURBULENCE_TYPES[turbulence_model])
            fdm[P.ATMO_TURB_MILSPEC_SEVERITY] = float(turbulence_severity)
        fdm[P.ATMO_TURB_MILSPEC_W20_FPS] = turbulence_wind_20ft_m_s / M_PER_FT

    # --- stepping -----------------------------------------------------------------------------

    def step(self, n: int = 1) -> None:
        """Advance n physics steps of dt_s each; raise AircraftError if the state turns NaN.

        Each step reads three properties that depend on everything else (airspeed, from the state
        JSBSim just integrated; body x acceleration, computed last from all forces; propeller
        speed), so a NaN anywhere is caught in the step that produced it.
        """
        if self._failure is not None:
            raise AircraftError(f"UAV {self.name!r}: cannot step, simulation already failed: {self._failure}")
        run = self._fdm.run
        vt = self._g_vt
        udot = self._g_udot
        rpm = self._g_watch3
        for _ in range(n):
            try:
                ok = run()
            except jsbsim.BaseError as exc:
                self._fail(f"JSBSim raised during a step: {exc}")
            if not ok:
                self._fail("JSBSim run() returned false")
            # One chained comparison is false for NaN and for +-inf.
            if not -_HUGE < vt() + udot() + rpm() < _HUGE:
                self._fail(self._nan_report())

    def kinematics_raw(self) -> tuple[float, ...]:
        """(v_n, v_e, v_d m/s, p, q, r rad/s, f_x, f_y, f_z m/s^2, airspeed m/s): the rates a swarm's truth
        needs every control step, without building a full :class:`AircraftState`."""
        f_per_m = N_PER_LBF / (self._g_mass() * KG_PER_SLUG)
        v, w, f = self._g_vel, self._g_pqr, self._g_force
        return (
            v[0]() * M_PER_FT,
            v[1]() * M_PER_FT,
            v[2]() * M_PER_FT,
            w[0](),
            w[1](),
            w[2](),
            f[0]() * f_per_m,
            f[1]() * f_per_m,
            f[2]() * f_per_m,
            self._g_vt() * M_PER_FT,
        )

    def advance(self) -> None:
        """One physics step without the per-step NaN watch of :meth:`step`.

        For :class:`flightsim.swarm.Swarm`, which tests every aircraft's pose for NaN after each
        physics step in one vectorised check and calls :meth:`check_finite` to name the culprit.
        """
        if self._failure is not None:
            raise AircraftError(f"UAV {self.name!r}: cannot step, simulation already failed: {self._failure}")
        try:
            ok = self._fdm.run()
        except jsbsim.BaseError as exc:
            self._fail(f"JSBSim raised during a step: {exc}")
        if not ok:
            self._fail("JSBSim run() returned false")

    @property
    def failure(self) -> str | None:
        """Why the simulation failed (then it cannot be stepped again), or None while it is healthy."""
        return self._failure

    def raise_step_failure(self, exc: BaseException | None) -> NoReturn:
        """Raise the AircraftError :meth:`advance` raises for a failed ``fdm.run()``.

        exc: what JSBSim raised (call this in the ``except`` block), or None if run() returned false.
        For :class:`flightsim.swarm.Swarm`, which calls every flying aircraft's ``fdm.run`` directly.
        """
        if exc is None:
            self._fail("JSBSim run() returned false")
        self._fail(f"JSBSim raised during a step: {exc}")

    def check_finite(self) -> None:
        """Raise AircraftError (naming the UAV and the non-finite properties) if the state is not finite."""
        if not -_HUGE < self._g_vt() + self._g_udot() + self._g_watch3() + self._g_alt_ft() + self._g_lat() < _HUGE:
            self._fail(self._nan_report())

    def _fail(self, what: str) -> NoReturn:
        self._failure = f"{what} (t = {self._g_time():.4f} s)"
        raise AircraftError(f"UAV {self.name!r}: {self._failure}")

    def _nan_report(self) -> str:
        watched = (P.VEL_VT_FPS, P.ACC_UDOT_FTPS2, P.PROP_RPM, P.POS_GEOD_ALT_FT, P.VEL_NORTH_FPS, P.ATT_THETA_RAD)
        pm = self._fdm.get_property_manager()
        bad = [p for p in watched if pm.hasNode(p) and not math.isfinite(self._fdm[p])]
        return f"non-finite state after a step (non-finite: {', '.join(bad) or 'unknown'})"

    def _check_finite(self, when: str) -> None:
        if not math.isfinite(self._g_vt() + self._g_alt_ft() + self._g_lat()):
            raise AircraftError(f"UAV {self.name!r}: non-finite state {when}")

    # --- observation --------------------------------------------------------------------------

    def state(self, pos_ned_m: ArrayLike | None = None) -> AircraftState:
        """Read the full state (SI units; see AircraftState for frames).

        pos_ned_m: optionally the (3,) position already converted from :meth:`lla` (a swarm
            converts all its aircraft in one vectorised call); by default it is converted here.
        """
        lat, lon, alt_geod_m = self.lla()
        if pos_ned_m is None:
            pos = self.origin.geodetic_to_ned(lat, lon, alt_geod_m)
        else:
            pos = np.array(pos_ned_m, dtype=np.float64)
            if pos.shape != (3,):
                raise AircraftError(f"UAV {self.name!r}: state(pos_ned_m=...) needs shape (3,), got {pos.shape}")
        pos.flags.writeable = False
        roll, pitch, yaw = (g() for g in self._g_euler)
        # Air velocity from JSBSim's body-axis air velocity rotated to NED: an independent path
        # from (ground velocity - wind), so tests can check that the two agree.
        u, v, w = (g() * M_PER_FT for g in self._g_uvw_aero)
        cr, sr = math.cos(roll), math.sin(roll)
        cp, sp = math.cos(pitch), math.sin(pitch)
        cy, sy = math.cos(yaw), math.sin(yaw)
        vel_air = _readonly(
            (
                cy * cp * u + (cy * sp * sr - sy * cr) * v + (cy * sp * cr + sy * sr) * w,
                sy * cp * u + (sy * sp * sr + cy * cr) * v + (sy * sp * cr - cy * sr) * w,
                -sp * u + cp * sr * v + cp * cr * w,
            )
        )
        f_per_m = N_PER_LBF / (self._g_mass() * KG_PER_SLUG)
        quat = quat_from_euler(roll, pitch, yaw)
        quat.flags.writeable = False
        return AircraftState(
            time_s=self._g_time(),
            pos_ned_m=pos,
            vel_ned_m_s=_readonly([g() * M_PER_FT for g in self._g_vel]),
            vel_air_ned_m_s=vel_air,
            wind_ned_m_s=_readonly([g() * M_PER_FT for g in self._g_wind]),
            euler_rad=_readonly((roll, pitch, yaw)),
            quat_ned_body=quat,
            body_rates_rad_s=_readonly([g() for g in self._g_pqr]),
            specific_force_body_m_s2=_readonly([g() * f_per_m for g in self._g_force]),
            airspeed_m_s=self._g_vt() * M_PER_FT,
            alpha_rad=self._g_alpha(),
            beta_rad=self._g_beta(),
            alt_m=float(-pos[2]),
            height_agl_m=self._g_agl_ft() * M_PER_FT,
            lat_deg=lat,
            lon_deg=lon,
            alt_geod_m=alt_geod_m,
            air_density_kg_m3=self._g_rho() * KG_M3_PER_SLUG_FT3,
            throttle=self._g_throttle(),
            aileron_rad=self._g_surfaces[0](),
            elevator_rad=self._g_surfaces[1](),
            rudder_rad=self._g_surfaces[2](),
            prop_rpm=self._g_rpm(),
            thrust_n=self._g_thrust() * N_PER_LBF,
        )

    def __repr__(self) -> str:
        return f"Aircraft(name={self.name!r}, model={self.model!r}, t={self.time_s:.3f} s)"
