"""The JSBSim Aerosonde model and the Aircraft wrapper, flown for real (no mocks).

Each flight test closes simple hold loops from flightsim.control at the physics rate (120 Hz) and
checks a known answer: trimmed cruise, the analytic stall speed, the coordinated-turn rate, the wind
triangle, the NED frame, and clear errors on bad input.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from flightsim import properties as P
from flightsim.aircraft import MODELS_DIR, Aircraft, AircraftError, AircraftState, quat_from_euler
from flightsim.control import PID, AltitudeGains, AltitudeHold, AttitudeSpeedHold, HeadingHold
from flightsim.geodesy import GeodeticOrigin

ORIGIN = GeodeticOrigin(lat_deg=47.0, lon_deg=8.0, alt_m=400.0)
ALT_M = 100.0
CRUISE_M_S = 23.0
G_M_S2 = 9.80665
MODEL_XML = Path(MODELS_DIR) / "aircraft" / "aerosonde_uav" / "aerosonde_uav.xml"


def make_aircraft(name: str = "uav-1", heading_rad: float = 0.0, physics_hz: float = 120.0) -> Aircraft:
    """Level at ALT_M above the origin, cruise speed, near the trim angle of attack."""
    return Aircraft(
        name, ORIGIN, [0.0, 0.0, -ALT_M], heading_rad, CRUISE_M_S, physics_hz=physics_hz, alpha_rad=math.radians(4.0)
    )


class Pilot:
    """AttitudeSpeedHold + AltitudeHold (+ optional heading hold), updated every physics step."""

    def __init__(self, ac: Aircraft, alt_gains: AltitudeGains | None = None) -> None:
        self.ac = ac
        self.hold = AttitudeSpeedHold()
        self.alt = AltitudeHold(alt_gains)
        self.heading = HeadingHold()

    def fly(
        self,
        duration_s: float,
        roll_cmd_rad: float | None = 0.0,
        airspeed_cmd_m_s: float = CRUISE_M_S,
        heading_cmd_rad: float | None = None,
        throttle_override: float | None = None,
        record: Callable[[AircraftState], None] | None = None,
        until: Callable[[AircraftState], bool] | None = None,
    ) -> AircraftState:
        dt = self.ac.dt_s
        s = self.ac.state()
        for _ in range(round(duration_s / dt)):
            if heading_cmd_rad is not None:
                roll = self.heading.update(s, heading_cmd_rad)
            else:
                roll = roll_cmd_rad if roll_cmd_rad is not None else 0.0
            pitch = self.alt.update(s, ALT_M, dt)
            a, e, r, t = self.hold.update(s, roll, pitch, airspeed_cmd_m_s, dt)
            self.ac.set_controls(a, e, r, t if throttle_override is None else throttle_override)
            self.ac.step()
            s = self.ac.state()
            if record is not None:
                record(s)
            if until is not None and until(s):
                break
        return s


def model_lift_table() -> np.ndarray:
    """The CL(alpha) table of the shipped model, (N, 2): alpha_rad, CL."""
    root = ET.parse(MODEL_XML).getroot()
    for fn in root.iter("function"):
        if fn.get("name") == "aero/force/lift_alpha":
            data = fn.find(".//tableData")
            assert data is not None and data.text is not None
            return np.array([[float(x) for x in line.split()] for line in data.text.strip().splitlines()])
    raise AssertionError("lift_alpha table not found in the model")


def model_scalar(tag: str) -> float:
    el = ET.parse(MODEL_XML).getroot().find(f".//{tag}")
    assert el is not None and el.text is not None
    return float(el.text)


# --- 1. trimmed cruise ----------------------------------------------------------------------------


def test_cruise_trim_holds_altitude_and_airspeed_for_120_s() -> None:
    """After 10 s of settling, the hold loops keep alt +-3 m and airspeed +-1.5 m/s for 120 s, on a
    partial throttle that leaves a climb margin."""
    ac = make_aircraft()
    pilot = Pilot(ac)
    pilot.fly(10.0)
    alts, speeds, throttles, elevators, alphas, thrusts = [], [], [], [], [], []

    def rec(s: AircraftState) -> None:
        thrusts.append(s.thrust_n)
        alts.append(s.alt_m)
        speeds.append(s.airspeed_m_s)
        throttles.append(s.throttle)
        elevators.append(s.elevator_rad)
        alphas.append(s.alpha_rad)

    s = pilot.fly(120.0, record=rec)
    assert s.time_s == pytest.approx(130.0, abs=0.05)
    alt_err = np.abs(np.array(alts) - ALT_M)
    v_err = np.abs(np.array(speeds) - CRUISE_M_S)
    assert alt_err.max() < 3.0, f"altitude deviation {alt_err.max():.2f} m"
    assert v_err.max() < 1.5, f"airspeed deviation {v_err.max():.2f} m/s"
    throttle = float(np.mean(throttles[-1200:]))
    assert 0.3 < throttle < 0.9, f"cruise throttle {throttle:.3f} is not a partial throttle"
    # Known answer: the trim of Beard & McLain's linear model at this lift coefficient,
    #   CL0 + CLa a + CLde de = CL,  Cm0 + Cma a + Cmde de = 0.
    alpha = float(np.mean(alphas[-1200:]))
    elevator = float(np.mean(elevators[-1200:]))
    qbar_pa = 0.5 * s.air_density_kg_m3 * s.airspeed_m_s**2
    cl = 11.0 * G_M_S2 / (qbar_pa * 0.55)
    a_mat = np.array([[5.61, 0.13], [-2.74, -0.99]])
    alpha_trim, elevator_trim = np.linalg.solve(a_mat, [cl - 0.23, -0.0135])
    assert math.degrees(alpha) == pytest.approx(math.degrees(alpha_trim), abs=0.3)
    assert math.degrees(elevator) == pytest.approx(math.degrees(elevator_trim), abs=0.5)
    # ... and thrust balances the drag of the book's parabolic polar (thrust along the body axis)
    cd = 0.043 + (0.23 + 5.61 * alpha) ** 2 / (math.pi * 0.9 * 2.8956**2 / 0.55) + 0.0135 * abs(elevator)
    drag_polar_n = qbar_pa * 0.55 * cd
    assert float(np.mean(thrusts[-1200:])) * math.cos(alpha) == pytest.approx(drag_polar_n, rel=0.03)
    # level flight: an accelerometer reads ~1 g up in body z
    assert s.specific_force_body_m_s2[2] == pytest.approx(-G_M_S2 * math.cos(s.pitch_rad), abs=0.1)
    # climb margin: full throttle at cruise speed gives thrust for > 2 m/s of climb
    drag_n = float(s.thrust_n)  # level and unaccelerated: thrust balances drag
    pilot.fly(1.0, throttle_override=1.0)
    full = ac.state()
    climb_rate_m_s = (full.thrust_n - drag_n) * full.airspeed_m_s / (11.0 * G_M_S2)
    assert climb_rate_m_s > 2.0, f"climb margin only {climb_rate_m_s:.2f} m/s"


# --- 2. stall ---------------------------------------------------------------------------------


def test_power_off_stall_speed_matches_the_analytic_stall_speed() -> None:
    """Throttle to idle while holding altitude: the airspeed decays (~0.6 m/s^2) until the wing stalls
    (alpha past the lift-curve peak, then altitude lost with the elevator at full up). The speed at
    the break is V_stall = sqrt(2 m g / (rho S CLmax)) from the model's own data, within 10 %."""
    table = model_lift_table()
    i_max = int(np.argmax(table[:, 1]))
    alpha_peak_rad, cl_max = float(table[i_max, 0]), float(table[i_max, 1])
    assert 1.4 < cl_max < 1.7 and 13.0 < math.degrees(alpha_peak_rad) < 16.0
    mass_kg = model_scalar("emptywt")
    wing_area_m2 = model_scalar("wingarea")

    ac = make_aircraft()
    pilot = Pilot(ac, AltitudeGains(pitch_limit_rad=math.radians(35.0)))
    pilot.fly(10.0)
    alpha_break = alpha_peak_rad + math.radians(1.0)
    s = pilot.fly(60.0, throttle_override=0.0, until=lambda st: st.alpha_rad > alpha_break)
    assert s.alpha_rad > alpha_break, "never stalled"
    v_stall_measured = s.airspeed_m_s
    v_stall_analytic = math.sqrt(2.0 * mass_kg * G_M_S2 / (s.air_density_kg_m3 * wing_area_m2 * cl_max))
    assert v_stall_measured == pytest.approx(v_stall_analytic, rel=0.10), (v_stall_measured, v_stall_analytic)
    # the lift collapses: with the elevator at its stop the aircraft cannot hold altitude
    alt_at_break = s.alt_m
    low: list[float] = []
    elev: list[float] = []

    def rec(st: AircraftState) -> None:
        low.append(st.alt_m)
        elev.append(st.elevator_rad)

    pilot.fly(3.0, throttle_override=0.0, record=rec)
    assert min(elev) < -math.radians(44.0)
    assert min(low) < alt_at_break - 3.0


# --- 3. coordinated turn ----------------------------------------------------------------------


def test_coordinated_30_deg_bank_turn_rate_is_g_tan_phi_over_v() -> None:
    ac = make_aircraft()
    pilot = Pilot(ac)
    pilot.fly(5.0)
    pilot.fly(15.0, roll_cmd_rad=math.radians(30.0))
    t, yaw, roll, speed, beta, alt = [], [], [], [], [], []

    def rec(s: AircraftState) -> None:
        t.append(s.time_s)
        yaw.append(s.yaw_rad)
        roll.append(s.roll_rad)
        speed.append(s.airspeed_m_s)
        beta.append(s.beta_rad)
        alt.append(s.alt_m)

    pilot.fly(20.0, roll_cmd_rad=math.radians(30.0), record=rec)
    turn_rate_rad_s = float(np.polyfit(t, np.unwrap(yaw), 1)[0])
    phi = float(np.mean(roll))
    predicted = G_M_S2 * math.tan(phi) / float(np.mean(speed))
    assert math.degrees(phi) == pytest.approx(30.0, abs=1.0)
    assert np.abs(np.degrees(beta)).max() < 0.5, "turn not coordinated"
    assert np.abs(np.array(alt) - ALT_M).max() < 3.0
    assert turn_rate_rad_s == pytest.approx(predicted, rel=0.10), (turn_rate_rad_s, predicted)


# --- 4. wind ----------------------------------------------------------------------------------


def test_steady_wind_is_ground_minus_air_velocity() -> None:
    wind = np.array([5.0, -3.0, 0.5])
    ac = make_aircraft()
    ac.set_wind(wind)
    pilot = Pilot(ac)
    errors: list[float] = []
    pilot.fly(1.0)  # the wind enters the air data from the first step on
    # gentle manoeuvring, so that the check covers bank and pitch, not just one attitude
    pilot.fly(
        8.0,
        roll_cmd_rad=math.radians(20.0),
        record=lambda s: errors.append(float(np.abs(s.vel_ned_m_s - s.vel_air_ned_m_s - wind).max())),
    )
    s = ac.state()
    assert max(errors) < 1e-3
    np.testing.assert_allclose(s.wind_ned_m_s, wind, atol=1e-9)
    # with the wind the ground speed differs from the airspeed; the airspeed is |air velocity|
    assert np.linalg.norm(s.vel_air_ned_m_s) == pytest.approx(s.airspeed_m_s, abs=1e-3)
    assert abs(np.linalg.norm(s.vel_ned_m_s) - s.airspeed_m_s) > 1.0


def test_turbulence_is_seeded_and_reproducible() -> None:
    def airspeeds(seed: int) -> np.ndarray:
        ac = make_aircraft(f"uav-turb-{seed}")
        ac.set_wind([2.0, 0.0, 0.0], turbulence_severity=3, turbulence_wind_20ft_m_s=8.0, seed=seed)
        out: list[float] = []
        Pilot(ac).fly(10.0, record=lambda s: out.append(s.airspeed_m_s))
        return np.array(out)

    a, b, c = airspeeds(42), airspeeds(42), airspeeds(7)
    assert a.std() > 0.1, "no turbulence"
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.1


# --- 5. bad input -----------------------------------------------------------------------------


def test_unknown_model_raises_naming_the_uav() -> None:
    with pytest.raises(AircraftError, match=r"uav-x.*no_such_plane"):
        Aircraft("uav-x", ORIGIN, [0.0, 0.0, -ALT_M], 0.0, CRUISE_M_S, model="no_such_plane")


def test_malformed_model_xml_raises_naming_the_uav(tmp_path: Path) -> None:
    folder = tmp_path / "aircraft" / "broken"
    folder.mkdir(parents=True)
    (folder / "broken.xml").write_text('<?xml version="1.0"?>\n<fdm_config name="broken"><metrics><wing')
    with pytest.raises(AircraftError, match=r"uav-b.*broken"):
        Aircraft("uav-b", ORIGIN, [0.0, 0.0, -ALT_M], 0.0, CRUISE_M_S, model="broken", root_dir=str(tmp_path))


@pytest.mark.parametrize("down_m", [0.0, 5.0])
def test_start_at_or_below_ground_raises(down_m: float) -> None:
    with pytest.raises(AircraftError, match=r"uav-g.*ground"):
        Aircraft("uav-g", ORIGIN, [0.0, 0.0, down_m], 0.0, CRUISE_M_S)


@pytest.mark.parametrize("prop", [P.FCS_ELEVATOR_CMD_NORM, P.ATMO_WIND_NORTH_FPS, P.FCS_THROTTLE_CMD_NORM])
def test_nan_injected_into_the_exec_raises_after_the_next_step(prop: str) -> None:
    ac = make_aircraft("uav-nan")
    ac.step(12)
    ac.fdm[prop] = float("nan")
    with pytest.raises(AircraftError, match=r"uav-nan.*non-finite"):
        ac.step()
    with pytest.raises(AircraftError, match=r"uav-nan.*already failed"):
        ac.step()


def test_watch_getters_and_step_failures_for_a_fleet_stepper() -> None:
    """What Swarm uses to step FDMs directly: check_finite's other readers, the failure and the errors
    Aircraft.advance raises for a failed run()."""
    ac = make_aircraft("uav-w")
    ac.step(3)
    g_udot, g_watch = ac.watch_getters()
    assert g_udot() == ac.fdm[P.ACC_UDOT_FTPS2] and g_watch() == ac.fdm[P.PROP_RPM]
    assert ac.failure is None
    with pytest.raises(AircraftError, match=r"uav-w.*run\(\) returned false \(t = 0.0250 s\)"):
        ac.raise_step_failure(None)
    assert ac.failure is not None and "returned false" in ac.failure
    with pytest.raises(AircraftError, match="uav-w.*already failed"):
        ac.advance()
    ac = make_aircraft("uav-x")
    with pytest.raises(AircraftError, match="uav-x.*JSBSim raised during a step: boom"):
        ac.raise_step_failure(RuntimeError("boom"))


def test_bad_arguments_raise() -> None:
    ac = make_aircraft("uav-args")
    with pytest.raises(AircraftError, match="uav-args"):
        ac.set_controls(0.0, float("nan"), 0.0, 0.5)
    with pytest.raises(AircraftError, match="uav-args"):
        ac.set_wind([1.0, 2.0])
    with pytest.raises(AircraftError, match="uav-args"):
        ac.set_wind([0.0, 0.0, 0.0], turbulence_severity=9)
    with pytest.raises(AircraftError, match="uav-hz"):
        make_aircraft("uav-hz", physics_hz=10.0)
    with pytest.raises(AircraftError, match="uav-v"):
        Aircraft("uav-v", ORIGIN, [0.0, 0.0, -ALT_M], 0.0, -3.0)
    # out-of-range commands are clipped to the servo travel, not an error
    ac.set_controls(5.0, -5.0, 0.0, 2.0)
    ac.step(120)
    s = ac.state()
    assert s.throttle == pytest.approx(1.0)
    assert s.elevator_rad == pytest.approx(-math.radians(45.0), abs=1e-4)
    assert s.aileron_rad == pytest.approx(math.radians(30.0), abs=1e-4)


# --- 6. frames --------------------------------------------------------------------------------


@pytest.mark.parametrize("heading_deg", [0.0, 90.0])
def test_straight_flight_moves_along_the_heading_in_ned(heading_deg: float) -> None:
    heading = math.radians(heading_deg)
    ac = make_aircraft("uav-ned", heading_rad=heading)
    pilot = Pilot(ac)
    s0 = pilot.fly(5.0, heading_cmd_rad=heading)
    ground_speeds: list[float] = []
    s1 = pilot.fly(
        10.0,
        heading_cmd_rad=heading,
        record=lambda s: ground_speeds.append(float(np.hypot(s.vel_ned_m_s[0], s.vel_ned_m_s[1]))),
    )
    d = s1.pos_ned_m - s0.pos_ned_m
    along = d[0] * math.cos(heading) + d[1] * math.sin(heading)
    across = -d[0] * math.sin(heading) + d[1] * math.cos(heading)
    expected = float(np.mean(ground_speeds)) * 10.0
    assert expected == pytest.approx(CRUISE_M_S * 10.0, rel=0.02)
    assert along == pytest.approx(expected, rel=0.005)
    assert abs(across) < 1.0
    assert s1.alt_m == -s1.pos_ned_m[2]
    assert s1.alt_m == pytest.approx(ALT_M, abs=1.0)
    assert s1.height_agl_m == pytest.approx(s1.alt_m, abs=0.05)  # flat terrain at the origin height
    # the NED position is the geodetic position seen from the origin (pymap3d), both ways
    np.testing.assert_allclose(ORIGIN.geodetic_to_ned(s1.lat_deg, s1.lon_deg, s1.alt_geod_m), s1.pos_ned_m)
    assert ac.lla() == (s1.lat_deg, s1.lon_deg, s1.alt_geod_m)
    # attitude: quaternion of the Euler angles, unit norm
    np.testing.assert_allclose(s1.quat_ned_body, quat_from_euler(*s1.euler_rad))
    assert np.linalg.norm(s1.quat_ned_body) == pytest.approx(1.0)
    assert 0.0 <= s1.yaw_rad < 2.0 * math.pi
    assert math.remainder(s1.yaw_rad - heading, 2.0 * math.pi) == pytest.approx(0.0, abs=math.radians(1.0))


def test_initial_state_matches_the_request() -> None:
    ac = Aircraft("uav-0", ORIGIN, [120.0, -40.0, -80.0], math.radians(135.0), 20.0)
    s = ac.state()
    assert s.time_s == 0.0
    np.testing.assert_allclose(s.pos_ned_m, [120.0, -40.0, -80.0], atol=1e-6)
    assert s.airspeed_m_s == pytest.approx(20.0)
    assert s.yaw_rad == pytest.approx(math.radians(135.0))
    with pytest.raises(ValueError):
        s.pos_ned_m[0] = 0.0  # state arrays are read-only snapshots


# --- geodesy and control units ----------------------------------------------------------------


def test_geodesy_round_trip_is_vectorised() -> None:
    rng = np.random.default_rng(0)
    pos = rng.uniform(-3000.0, 3000.0, size=(50, 3))
    lat, lon, alt = ORIGIN.ned_to_geodetic(pos)
    assert lat.shape == lon.shape == alt.shape == (50,)
    np.testing.assert_allclose(ORIGIN.geodetic_to_ned(lat, lon, alt), pos, atol=1e-6)
    # 1 km north is about 1/111.2 of a degree of latitude at 47 deg N
    lat1, _, _ = ORIGIN.ned_to_geodetic([1000.0, 0.0, 0.0])
    assert float(lat1) - ORIGIN.lat_deg == pytest.approx(1000.0 / 111_180.0, rel=0.01)
    with pytest.raises(ValueError):
        GeodeticOrigin(95.0, 0.0, 0.0)


def test_pid_limits_and_anti_windup() -> None:
    pid = PID(kp=1.0, ki=1.0, out_min=-1.0, out_max=1.0)
    for _ in range(1000):
        u = pid.update(10.0, 0.01)
    assert u == 1.0
    assert pid.integral < 1.0  # did not wind up while saturated
    # recovers as soon as the error changes sign
    assert pid.update(-0.5, 0.01) < 1.0
