"""Unit checks of the autopilot pieces: parameter data vs gains, mode encoding, geodesy, mission validation."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from autopilot.controller import AttitudeGains, TecsGains, gains_from_params
from autopilot.geo import LocalGeodetic
from autopilot.mission import MissionItem, validate_item
from autopilot.modes import FlightMode, mode_from_custom_mode
from autopilot.params import ParamStore
from flightsim.geodesy import GeodeticOrigin


@pytest.mark.parametrize("cls", [AttitudeGains, TecsGains])
def test_gain_defaults_match_the_parameter_file(cls: type) -> None:
    built = gains_from_params(cls, ParamStore())
    for f in dataclasses.fields(cls):
        assert getattr(built, f.name) == pytest.approx(f.default), f.name


def test_param_set_changes_gains_and_checks_ranges() -> None:
    store = ParamStore()
    assert store.set("FW_R_LIM", 30.0) is None
    assert gains_from_params(AttitudeGains, store).roll_limit_rad == pytest.approx(np.radians(30.0))
    assert store.set("FW_R_LIM", 90.0) is not None and store["FW_R_LIM"] == 30.0
    assert store.set("NAV_DLL_ACT", 1.5) is not None
    assert store.decode("NAV_DLL_ACT", store.encode("NAV_DLL_ACT"), M.MAV_PARAM_TYPE_INT32) == store["NAV_DLL_ACT"]


def test_airframe_defaults_over_the_generic_ones_and_bad_files(tmp_path: Path) -> None:
    from autopilot.params import ParamError, airframe_param_defs, load_param_defs

    generic = load_param_defs()
    aero = airframe_param_defs("aerosonde_uav")
    assert generic["FW_P_LIM_MAX"].default == 30.0 and aero["FW_P_LIM_MAX"].default == 45.0
    assert aero["FW_P_LIM_MIN"].default == -45.0 and aero["FW_P_TC"].default == 0.3
    assert aero["FW_AIRSPD_TRIM"] == generic["FW_AIRSPD_TRIM"]  # untouched parameters stay generic
    assert ParamStore(aero)["FW_PR_I"] == 1.5
    assert airframe_param_defs("no_such_model", directory=tmp_path) == generic
    for text, why in {
        "[defaults]\nFW_NOPE = 1\n": "unknown parameter 'FW_NOPE'",
        "[defaults]\nFW_P_TC = 9.0\n": "FW_P_TC: 9 outside [0.2, 2]",
        "[defaults]\nFW_P_TC = 'x'\n": "FW_P_TC: not a number",
        "[params]\nFW_P_TC = 0.3\n": "unknown table(s) ['params']",
        "[defaults\n": "bad.toml",
    }.items():
        (tmp_path / "bad.toml").write_text(text)
        with pytest.raises(ParamError, match=None) as info:
            airframe_param_defs("bad", directory=tmp_path)
        assert str(tmp_path / "bad.toml") in str(info.value) and why in str(info.value), str(info.value)


def test_px4_mode_names_as_pymavlink_reads_them() -> None:
    names = {FlightMode.MISSION: "MISSION", FlightMode.LOITER: "LOITER", FlightMode.RTL: "RTL",
             FlightMode.OFFBOARD: "OFFBOARD", FlightMode.TAKEOFF: "TAKEOFF", FlightMode.MANUAL: "MANUAL",
             FlightMode.STABILIZED: "STABILIZED", FlightMode.LAND: "LAND", FlightMode.POSCTL: "POSCTL"}  # fmt: skip
    for mode, name in names.items():
        assert mavutil.interpret_px4_mode(mode.base_mode_flags, mode.custom_mode) == name
        assert mode_from_custom_mode(mode.custom_mode) == mode


def test_local_geodetic_round_trip_and_accuracy() -> None:
    o = GeodeticOrigin(47.397742, 8.545594, 488.0)
    g = LocalGeodetic(o)
    p = np.array([800.0, -600.0, -150.0])
    assert np.allclose(g.lla_to_ned(*g.ned_to_lla(p)), p, atol=1e-6)
    lat, lon, alt = o.ned_to_geodetic(p)
    assert np.allclose(g.lla_to_ned(float(lat), float(lon), float(alt)), p, atol=0.5)


def test_mission_item_validation() -> None:
    ok = MissionItem(0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 10, 0, 0,
                     473977420, 85455940, 50.0)  # fmt: skip
    assert validate_item(ok) == M.MAV_MISSION_ACCEPTED
    assert validate_item(dataclasses.replace(ok, frame=M.MAV_FRAME_BODY_FRD)) == M.MAV_MISSION_UNSUPPORTED_FRAME
    assert validate_item(dataclasses.replace(ok, command=M.MAV_CMD_DO_SET_SERVO)) == M.MAV_MISSION_UNSUPPORTED
    assert validate_item(dataclasses.replace(ok, x=2_000_000_000)) == M.MAV_MISSION_INVALID_PARAM5_X


def test_wire_frames_equal_pymavlinks_bytes() -> None:
    from autopilot.telemetry import distance_sensors
    from autopilot.wire import encode, frame

    class _Sink:
        def __init__(self) -> None:
            self.out: list[bytes] = []

        def write(self, b: bytes) -> None:
            self.out.append(bytes(b))

    sink = _Sink()
    mav = M.MAVLink(sink, srcSystem=7, srcComponent=1)
    msgs = [
        M.MAVLink_attitude_message(1234, 0.1, -0.2, 3.0, 0.0, 0.0, 0.0),  # trailing zeros: truncated
        M.MAVLink_heartbeat_message(1, 12, 29, 50593792, 3, 3),
        M.MAVLink_statustext_message(6, b"Mode AUTO.LOITER -> AUTO.RTL", 0, 0),
    ]
    for k, m in enumerate(msgs):
        mav.seq = 250 + k  # across the sequence wrap
        mav.send(m)
        assert frame(encode(m), 250 + k, 7, 1) == sink.out[-1]
    # the hand-packed DISTANCE_SENSOR equals the generated class's frame
    from types import SimpleNamespace

    from autopilot.ray_frame import RayFrame

    rays = RayFrame(np.array([12.5, 200.0]), np.array([[1.0, 0, 0, 0], [0.9, 0.1, 0.2, 0.3]]), 200.0)
    v = SimpleNamespace(rays=rays, time_s=3.25)
    for k, enc in enumerate(distance_sensors(v)):  # type: ignore[arg-type]
        q = [float(x) for x in rays.quats[k]]
        cm = int(rays.distance_m[k] * 100)
        ref = M.MAVLink_distance_sensor_message(3250, 1, 20000, cm, M.MAV_DISTANCE_SENSOR_LASER, k,
                                                M.MAV_SENSOR_ROTATION_CUSTOM, 255, 0.0, 0.0, q, 100)  # fmt: skip
        mav.seq = k
        mav.send(ref)
        assert frame(enc, k, 7, 1) == sink.out[-1]


def test_ekf_update_equals_filterpys() -> None:
    """NavEkf's written-out measurement update gives filterpy's ExtendedKalmanFilter.update result."""
    from autopilot.ekf import NavEkf

    a, b = NavEkf(np.zeros(3)), NavEkf(np.zeros(3))
    rng = np.random.default_rng(0)
    h_gps = np.hstack([np.eye(6), np.zeros((6, 3))])
    h_baro = np.zeros((1, 9))
    h_baro[0, 2], h_baro[0, 6] = -1.0, 1.0
    n = b.noise
    r_gps = np.diag([n.gps_pos_m**2, n.gps_pos_m**2, (2 * n.gps_pos_m) ** 2] + [n.gps_vel_m_s**2] * 3)
    for k in range(30):
        u = rng.normal(size=3)
        a.predict(u, 0.05, k * 0.05)
        b.predict(u, 0.05, k * 0.05)
        g = rng.normal(size=6)
        a.fuse_gps(g[:3], g[3:], k * 0.05)
        z = g + (b.kf.x[0:6, 0] - b._past(k * 0.05))
        b.kf.update(z.reshape(6, 1), lambda x: h_gps, lambda x: h_gps @ x, R=r_gps)
        a.fuse_baro(0.3 * k)
        b.kf.update(np.array([[0.3 * k]]), lambda x: h_baro, lambda x: h_baro @ x, R=np.array([[n.baro_m**2]]))
    assert np.allclose(a.kf.x, b.kf.x, atol=1e-10) and np.allclose(a.kf.P, b.kf.P, atol=1e-12)


def test_wire_frames_batch_equals_single_frames() -> None:
    from autopilot.wire import encode, frame, frames

    encs = [encode(M.MAVLink_attitude_message(k, 0.1 * k, 0.0, 0.0, 0.0, 0.0, 0.0)) for k in range(5)]
    out, nxt = frames(encs, 254, 3, 1)
    assert out == [frame(e, (254 + k) % 256, 3, 1) for k, e in enumerate(encs)] and nxt == 3


def test_wire_packer_equals_pymavlink_encoding() -> None:
    from autopilot.wire import encode, packer

    cases = [
        (M.MAVLink_attitude_message, (1234, 0.1, -0.2, 3.0, 0.01, 0.0, 0.0)),
        (M.MAVLink_attitude_quaternion_message, (99, 1.0, 0.0, 0.1, 0.0, 0.2, 0.0, 0.0, [0.0, 0.0, 0.0, 0.0])),
        (M.MAVLink_global_position_int_message, (5, 473977420, 85455940, 538000, 50000, 2300, -10, 5, 9000)),
        (M.MAVLink_vfr_hud_message, (23.0, 22.5, 90, 60, 538.2, -0.3)),
        (M.MAVLink_altitude_message, (5_000_000, 538.0, 538.0, 50.0, 49.5, 50.0, 50.0)),
    ]
    for cls, fields in cases:
        assert packer(cls)(*fields) == encode(cls(*fields)), cls.__name__


def test_streams_rates_phases_and_interval_changes() -> None:
    from autopilot.telemetry import Streams

    hb, att = M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_ATTITUDE
    s = Streams({hb: 1.0, att: 10.0}, phase=0.5)
    sent: dict[int, list[float]] = {hb: [], att: []}
    for k in range(400):  # 10 s at 40 Hz
        t = k / 40.0
        if k == 200:
            assert s.set_interval_us(att, 500_000)  # 2 Hz from t = 5 s, the first one at once
        for mid in s.due(t):
            sent[mid].append(t)
    assert sent[hb] == pytest.approx([0.5 + k for k in range(10)])  # phase 0.5 of a 1 s period
    assert len([t for t in sent[att] if t < 5.0]) == 50 and sent[att][0] == pytest.approx(0.05)
    assert [t for t in sent[att] if t >= 5.0] == pytest.approx([5.0 + 0.5 * k for k in range(10)])
    assert s.set_interval_us(att, 0) and s.interval_s[att] == pytest.approx(0.1)  # the link's default


def test_air_start_posctl_holds_then_follows_the_sticks(tmp_path: Path) -> None:
    """An air-started vehicle (in process, no client): at its start pose in POSCTL, armed, estimate exact;
    centred sticks hold the start course and height; a roll stick turns it right, and on release the new
    course is held; a pitch stick climbs."""
    from autopilot.sitl import Sitl, SitlConfig
    from autopilot.testing import open_scenario
    from flightsim.scenario import load_scenario, start_poses, to3

    scn = load_scenario(open_scenario(tmp_path / "open.toml"))
    sitl = Sitl(scn, SitlConfig(count=1, air_start=True, port_offset=3760))
    try:
        v = sitl.vehicles[0]
        p0 = to3(start_poses(scn)[0].pos_ned_m)
        assert v.mode == FlightMode.POSCTL and v.armed and v.in_air
        assert np.allclose(v.estimate.pos_ned_m, p0) and np.allclose(sitl.last.truth.pos_ned_m[0], p0)

        def fly(seconds: float) -> None:
            for _ in range(int(round(seconds * 40))):
                sitl.step()

        fly(8.0)  # centred sticks: north (the start heading), level
        tr = sitl.last.truth
        assert abs(tr.pos_ned_m[0, 1] - p0[1]) < 3.0 and abs(tr.pos_ned_m[0, 2] - p0[2]) < 3.0
        v.manual = (0.0, 0.5, 0.0, 0.5)  # roll stick half right: a right turn
        fly(4.0)
        v.manual = (0.0, 0.0, 0.0, 0.5)
        fly(1.0)
        course_deg = math.degrees(math.atan2(*sitl.last.truth.vel_ned_m_s[0, 1::-1]))
        assert 30.0 < course_deg < 150.0, course_deg
        fly(8.0)  # released: the course of the release is held
        later_deg = math.degrees(math.atan2(*sitl.last.truth.vel_ned_m_s[0, 1::-1]))
        assert abs(later_deg - course_deg) < 10.0, (course_deg, later_deg)
        h0 = -float(sitl.last.truth.pos_ned_m[0, 2])
        v.manual = (0.6, 0.0, 0.0, 0.5)  # pitch stick up: climb
        fly(5.0)
        assert -float(sitl.last.truth.pos_ned_m[0, 2]) - h0 > 5.0
    finally:
        sitl.close()
