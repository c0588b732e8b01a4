"""SITL with a real pymavlink client: heartbeat and modes, parameters, commands, missions, telemetry."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from autopilot.params import load_param_defs  # noqa: E402
from autopilot.testing import open_scenario, start_sitl, stop_sitl  # noqa: E402

pytestmark = pytest.mark.slow
OFFSET = 1000  # distinct per test file: ports 15540.., 15580.., 19570.., lockstep 5560
M = mavutil.mavlink


@pytest.fixture(scope="module")
def sitl(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    scn = open_scenario(tmp_path_factory.mktemp("sitl") / "open.toml")
    proc = start_sitl(scn, 2, OFFSET, "--speedup", "4", "--param", "FW_P_TC=0.4")
    conn = None
    try:
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14540 + OFFSET}", source_system=245)
        hb = conn.wait_heartbeat(timeout=30)
        assert hb is not None, "no heartbeat from the SITL"
        yield conn
    finally:
        if conn is not None:
            conn.close()
        out = stop_sitl(proc)
        if proc.returncode not in (0, None):
            print(out)


def recv(conn: Any, kind: str | list[str], timeout: float = 5.0, cond: Any = None) -> Any:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = conn.recv_match(type=kind, blocking=True, timeout=0.2)
        if m is not None and (cond is None or cond(m)):
            return m
    return None


def command(conn: Any, cmd: int, *params: float, timeout: float = 5.0) -> int:
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(1, 1, cmd, 0, *p)
    ack = recv(conn, "COMMAND_ACK", timeout, cond=lambda m: m.command == cmd)
    assert ack is not None, f"no COMMAND_ACK for {cmd}"
    return int(ack.result)


def test_heartbeat_identity_and_mode(sitl: Any) -> None:
    hb = recv(sitl, "HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1)
    assert hb.type == M.MAV_TYPE_FIXED_WING and hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert mavutil.mode_string_v10(hb) == "LOITER"
    assert hb.get_srcComponent() == 1
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    st = recv(sitl, "EXTENDED_SYS_STATE")
    assert st.landed_state == M.MAV_LANDED_STATE_ON_GROUND
    ss = recv(sitl, "SYS_STATUS")
    assert ss.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS
    assert ss.onboard_control_sensors_present & M.MAV_SYS_STATUS_PREARM_CHECK


def test_full_parameter_list_read_and_set(sitl: Any) -> None:
    defs = load_param_defs()
    sitl.mav.param_request_list_send(1, 1)
    got: dict[str, float] = {}
    end = time.monotonic() + 10
    while len(got) < len(defs) and time.monotonic() < end:
        m = recv(sitl, "PARAM_VALUE", 1.0)
        if m is not None:
            assert m.param_count == len(defs)
            got[m.param_id] = m.param_value
    assert set(got) == set(defs)
    assert got["FW_AIRSPD_TRIM"] == pytest.approx(23.0)
    # the Aerosonde's airframe defaults (autopilot/airframes/aerosonde_uav.toml), then the run's --param
    assert defs["FW_P_LIM_MAX"].default == 30.0 and got["FW_P_LIM_MAX"] == pytest.approx(45.0)
    assert got["FW_PR_I"] == pytest.approx(1.5)
    assert got["FW_P_TC"] == pytest.approx(0.4)
    sitl.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 80.0, M.MAV_PARAM_TYPE_REAL32)
    m = recv(sitl, "PARAM_VALUE", cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert m.param_value == pytest.approx(80.0)
    # out of range: rejected, the reply carries the value still in force
    sitl.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 1e6, M.MAV_PARAM_TYPE_REAL32)
    m = recv(sitl, "PARAM_VALUE", cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert m.param_value == pytest.approx(80.0)
    sitl.mav.param_request_read_send(1, 1, b"NAV_LOITER_RAD", -1)
    m = recv(sitl, "PARAM_VALUE", cond=lambda m: m.param_id == "NAV_LOITER_RAD")
    assert m.param_value == pytest.approx(80.0)
    sitl.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 50.0, M.MAV_PARAM_TYPE_REAL32)
    assert recv(sitl, "PARAM_VALUE", cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT").param_value == 50.0


def test_commands_ack_and_unsupported(sitl: Any) -> None:
    assert command(sitl, 31999) == M.MAV_RESULT_UNSUPPORTED
    assert command(sitl, M.MAV_CMD_COMPONENT_ARM_DISARM, 7) == M.MAV_RESULT_DENIED  # out of range
    assert command(sitl, M.MAV_CMD_DO_CHANGE_SPEED, 0, 500.0) == M.MAV_RESULT_DENIED
    sitl.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    av = recv(sitl, "AUTOPILOT_VERSION")
    assert av is not None
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    rate = command(sitl, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 100000)
    assert rate == M.MAV_RESULT_ACCEPTED
    assert recv(sitl, "HIL_STATE_QUATERNION") is not None
    command(sitl, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, -1)
    assert command(sitl, M.MAV_CMD_SET_MESSAGE_INTERVAL, 99999, 1000) == M.MAV_RESULT_DENIED
    sitl.mav.ping_send(12345, 7, 0, 0)
    assert recv(sitl, "PING", cond=lambda m: m.seq == 7 and m.target_system == 245) is not None
    sitl.mav.timesync_send(0, 424242)
    assert recv(sitl, "TIMESYNC", cond=lambda m: m.ts1 == 424242 and m.tc1 != 0) is not None


def test_telemetry_streams_present(sitl: Any) -> None:
    kinds = ["ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "GPS_RAW_INT",
             "VFR_HUD", "BATTERY_STATUS", "ALTITUDE", "HOME_POSITION", "DISTANCE_SENSOR"]  # fmt: skip
    seen: set[str] = set()
    ray_ids: set[int] = set()
    end = time.monotonic() + 10
    while time.monotonic() < end and (seen != set(kinds) or len(ray_ids) < 15):
        m = sitl.recv_match(type=kinds, blocking=True, timeout=0.5)
        if m is not None and m.get_srcSystem() == 1:
            seen.add(m.get_type())
            if m.get_type() == "DISTANCE_SENSOR":
                assert m.orientation == M.MAV_SENSOR_ROTATION_CUSTOM
                ray_ids.add(m.id)
    assert seen == set(kinds)
    assert ray_ids == set(range(15))


def _items(lat0: float, lon0: float) -> list[Any]:
    out = []
    for k, (dn, de) in enumerate([(300, 0), (300, 300), (0, 300), (0, 0)]):
        out.append(
            M.MAVLink_mission_item_int_message(
                1,
                1,
                k,
                M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                M.MAV_CMD_NAV_WAYPOINT,
                0,
                1,
                0,
                20.0,
                0,
                0,
                int((lat0 + dn * 9e-6) * 1e7),
                int((lon0 + de * 1.3e-5) * 1e7),
                60.0,
                0,
            )  # fmt: skip
        )
    return out


def upload(conn: Any, items: list[Any]) -> int:
    conn.mav.mission_count_send(1, 1, len(items), 0)
    while True:
        m = recv(conn, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"])
        assert m is not None, "mission upload stalled"
        if m.get_type() == "MISSION_ACK":
            return int(m.type)
        conn.mav.send(items[m.seq])


def test_mission_round_trip_and_errors(sitl: Any) -> None:
    pos = recv(sitl, "GLOBAL_POSITION_INT", cond=lambda m: m.get_srcSystem() == 1)
    items = _items(pos.lat * 1e-7, pos.lon * 1e-7)
    assert upload(sitl, items) == M.MAV_MISSION_ACCEPTED
    sitl.mav.mission_request_list_send(1, 1, 0)
    cnt = recv(sitl, "MISSION_COUNT")
    assert cnt.count == 4
    for k in range(4):
        sitl.mav.mission_request_int_send(1, 1, k, 0)
        it = recv(sitl, "MISSION_ITEM_INT", cond=lambda m, k=k: m.seq == k)
        assert (it.x, it.y, it.z, it.command) == (items[k].x, items[k].y, items[k].z, items[k].command)
    sitl.mav.mission_ack_send(1, 1, 0, 0)
    # bad sequence: answered with INVALID_SEQUENCE, the old mission stays
    sitl.mav.mission_count_send(1, 1, 2, 0)
    recv(sitl, "MISSION_REQUEST_INT")
    bad = items[3]
    sitl.mav.send(M.MAVLink_mission_item_int_message(1, 1, 1, bad.frame, bad.command, 0, 1, 0, 0, 0, 0,
                                                     bad.x, bad.y, bad.z, 0))  # fmt: skip
    ack = recv(sitl, "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_INVALID_SEQUENCE
    # unsupported frame
    sitl.mav.mission_count_send(1, 1, 1, 0)
    recv(sitl, "MISSION_REQUEST_INT")
    sitl.mav.send(M.MAVLink_mission_item_int_message(1, 1, 0, M.MAV_FRAME_BODY_FRD, M.MAV_CMD_NAV_WAYPOINT, 0, 1,
                                                     0, 0, 0, 0, bad.x, bad.y, bad.z, 0))  # fmt: skip
    assert recv(sitl, "MISSION_ACK").type == M.MAV_MISSION_UNSUPPORTED_FRAME
    sitl.mav.mission_request_list_send(1, 1, 0)
    assert recv(sitl, "MISSION_COUNT").count == 4
    sitl.mav.mission_set_current_send(1, 1, 9)
    assert recv(sitl, "MISSION_ACK").type == M.MAV_MISSION_INVALID_SEQUENCE
    sitl.mav.mission_clear_all_send(1, 1, 0)
    assert recv(sitl, "MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    sitl.mav.mission_request_list_send(1, 1, 0)
    assert recv(sitl, "MISSION_COUNT").count == 0


def _mode(conn: Any, sysid: int = 1) -> str:
    hb = recv(conn, "HEARTBEAT", cond=lambda m: m.get_srcSystem() == sysid)
    return str(mavutil.mode_string_v10(hb))


def test_mode_changes_takeoff_and_flight(sitl: Any) -> None:
    assert command(sitl, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    nan = float("nan")
    # param7 is AMSL (PX4): 1388 m is ~900 m above home, over MIS_TAKEOFF_ALT's max (500 m)
    assert command(sitl, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, 1388.0) == M.MAV_RESULT_DENIED
    assert command(sitl, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, nan) == M.MAV_RESULT_ACCEPTED
    assert _mode(sitl) == "TAKEOFF"
    # climbs to MIS_TAKEOFF_ALT (50 m) and loiters; the estimate is reported, not truth
    m = recv(sitl, "GLOBAL_POSITION_INT", 60, cond=lambda m: m.get_srcSystem() == 1 and m.relative_alt > 45000)
    assert m is not None
    end = time.monotonic() + 30
    while time.monotonic() < end and _mode(sitl) != "LOITER":
        pass
    assert _mode(sitl) == "LOITER"
    sitl.target_system = 1
    sitl.set_mode("RTL")
    assert recv(sitl, "COMMAND_ACK", cond=lambda m: m.command == M.MAV_CMD_DO_SET_MODE).result == 0
    assert _mode(sitl) == "RTL"
    # PX4-encoded SET_MODE message too
    sitl.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, (4 << 16) | (3 << 24))
    time.sleep(0.5)
    assert _mode(sitl) == "LOITER"
    # disarming in the air is refused without force
    assert command(sitl, M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_DENIED
    # a command for system 2 sent to vehicle 1's link is not vehicle 1's: no ACK from it
    sitl.mav.command_long_send(2, 1, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0, 0)
    ack = recv(sitl, "COMMAND_ACK", 1.5, cond=lambda m: m.command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    assert ack is None
    assert _mode(sitl) == "LOITER"


def test_mission_with_change_speed_and_rtl_items_is_flown(sitl: Any) -> None:
    """Vehicle 2 flies WP -> DO_CHANGE_SPEED 18 m/s -> WP -> RTL item: the speed changes, then it returns."""
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14541 + OFFSET}", source_system=246)
    try:
        assert conn.wait_heartbeat(timeout=20) is not None
        pos = recv(conn, "GLOBAL_POSITION_INT", cond=lambda m: m.get_srcSystem() == 2)
        lat0, lon0 = pos.lat * 1e-7, pos.lon * 1e-7

        def wp(seq: int, dn: float) -> Any:
            return M.MAVLink_mission_item_int_message(
                2, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 25.0, 0, 0,
                int((lat0 + dn * 9e-6) * 1e7), int(lon0 * 1e7), 60.0, 0)  # fmt: skip

        def cmd(seq: int, command: int, p1: float = 0.0, p2: float = 0.0) -> Any:
            return M.MAVLink_mission_item_int_message(
                2, 1, seq, M.MAV_FRAME_MISSION, command, 0, 1, p1, p2, 0, 0, 0, 0, 0.0, 0)  # fmt: skip

        items = [wp(0, 250.0), cmd(1, M.MAV_CMD_DO_CHANGE_SPEED, 0.0, 18.0), wp(2, 700.0),
                 cmd(3, M.MAV_CMD_NAV_RETURN_TO_LAUNCH)]  # fmt: skip
        conn.mav.mission_count_send(2, 1, len(items), 0)
        while True:
            m = recv(conn, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"])
            assert m is not None, "mission upload stalled"
            if m.get_type() == "MISSION_ACK":
                assert m.type == M.MAV_MISSION_ACCEPTED
                break
            conn.mav.send(items[m.seq])
        conn.mav.command_long_send(2, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert recv(conn, "COMMAND_ACK", cond=lambda m: m.command == M.MAV_CMD_COMPONENT_ARM_DISARM).result == 0
        conn.mav.command_long_send(2, 1, M.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0)
        assert recv(conn, "COMMAND_ACK", cond=lambda m: m.command == M.MAV_CMD_MISSION_START).result == 0
        # the first waypoint is reached, then the DO_CHANGE_SPEED item is consumed on the way to the second
        assert recv(conn, "MISSION_ITEM_REACHED", 90, cond=lambda m: m.seq == 0) is not None
        cur = recv(conn, "MISSION_CURRENT", 10, cond=lambda m: m.get_srcSystem() == 2 and m.seq == 2)
        assert cur is not None
        # slows from the 23 m/s trim to the new airspeed (VFR_HUD reports the estimate) and holds it
        slowed = recv(conn, "VFR_HUD", 60, cond=lambda m: m.get_srcSystem() == 2 and m.airspeed < 19.0)
        assert slowed is not None, "never slowed towards 18 m/s"
        hud = [recv(conn, "VFR_HUD", 5, cond=lambda m: m.get_srcSystem() == 2) for _ in range(60)]
        tail = [round(h.airspeed, 1) for h in hud[-20:]]
        assert abs(sum(tail) / len(tail) - 18.0) < 1.0, tail
        # the RTL item switches the vehicle to AUTO.RTL
        hb = recv(conn, "HEARTBEAT", 90, cond=lambda m: m.get_srcSystem() == 2 and mavutil.mode_string_v10(m) == "RTL")
        assert hb is not None
    finally:
        conn.close()


def test_adsb_vehicle_reports_the_other_uav_where_it_is(sitl: Any, tmp_path: Any) -> None:
    from autopilot.geo import LocalGeodetic
    from autopilot.sitl import PAD_HEIGHT_M
    from autopilot.traffic import ICAO_BASE
    from flightsim.scenario import load_scenario, start_poses, to3

    # vehicle 1 hears vehicle 2 (parked on its pad below its start pose) and never itself
    scn = load_scenario(open_scenario(tmp_path / "open.toml"))
    p = to3(start_poses(scn)[1].pos_ned_m)
    ground = scn.ground.alt_m if scn.ground.enabled else 0.0
    lat, lon, alt = LocalGeodetic(scn.origin).ned_to_lla(np.array([p[0], p[1], -(ground + PAD_HEIGHT_M)]))
    seen: dict[int, Any] = {}
    end = time.monotonic() + 10
    while time.monotonic() < end and len(seen) < 1:
        m = sitl.recv_match(type="ADSB_VEHICLE", blocking=True, timeout=0.5)
        if m is not None and m.get_srcSystem() == 1:
            seen[m.ICAO_address] = m
    assert list(seen) == [ICAO_BASE + 2]
    m = seen[ICAO_BASE + 2]
    assert m.callsign == "UAV2" and m.emitter_type == M.ADSB_EMITTER_TYPE_UAV
    # the airframe rests on its pad: within a metre of it, still
    assert abs(m.lat * 1e-7 - lat) * 111_320 < 1.0 and abs(m.lon * 1e-7 - lon) * 111_320 * np.cos(np.radians(lat)) < 1.0
    assert m.altitude / 1000.0 == pytest.approx(alt, abs=1.0) and m.hor_velocity < 50
