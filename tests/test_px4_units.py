"""Unit checks of the PX4-parity pieces without a SITL process: STATUSTEXT chunks, PROTOCOL_VERSION,
the MAVLink FTP NAK, the parameter names, takeoff altitudes and auto-disarm on a Vehicle, tlog stamps."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from autopilot.modes import FlightMode
from autopilot.params import load_param_defs
from autopilot.statustext import CHUNK_CHARS, StatusTexts
from autopilot.vehicle import SensorSample, Vehicle
from flightsim.geodesy import GeodeticOrigin


def _reassemble(msgs: list[M.MAVLink_statustext_message]) -> str:
    return "".join(m.text for m in sorted(msgs, key=lambda m: m.chunk_seq))


def test_statustext_short_texts_are_one_message_with_id_0() -> None:
    st = StatusTexts()
    for text in ("Armed", "x" * CHUNK_CHARS):
        (m,) = st.messages(M.MAV_SEVERITY_INFO, text)
        assert (m.id, m.chunk_seq, m.text) == (0, 0, text)


def test_statustext_long_texts_are_chunks_with_one_id() -> None:
    st = StatusTexts()
    text = "param set rejected: FW_AIRSPD_TRIM: 1e+09 outside [14, 30] and more words to pass a hundred"
    msgs = st.messages(M.MAV_SEVERITY_WARNING, text)
    assert len(msgs) == 2 and {m.id for m in msgs} == {1} and [m.chunk_seq for m in msgs] == [0, 1]
    assert all(m.severity == M.MAV_SEVERITY_WARNING for m in msgs)
    assert _reassemble(msgs) == text
    # a multiple of 50: an empty last chunk carries the NUL that ends it; the next text has the next id
    msgs = st.messages(M.MAV_SEVERITY_INFO, "y" * 100)
    assert [m.chunk_seq for m in msgs] == [0, 1, 2] and msgs[2].text == "" and {m.id for m in msgs} == {2}
    # the wire form: MAVLink 2 frames decode to the same chunks (extension fields kept)
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    for m in st.messages(M.MAV_SEVERITY_INFO, "z" * 120):
        back = mav.parse_char(m.pack(mav))
        assert (back.id, back.text) == (3, m.text)


def test_statustext_ids_wrap_and_skip_0() -> None:
    st = StatusTexts()
    st._last_id = 0xFFFF
    assert {m.id for m in st.messages(0, "w" * 60)} == {1}


def test_protocol_version_crc_extra_is_mavgens() -> None:
    """PROTOCOL_VERSION (gone from pymavlink's dialects) packed by hand: the CRC extra as mavgen computes it."""
    from pymavlink.generator.mavcrc import x25crc

    from autopilot.telemetry import PROTOCOL_VERSION_CRC_EXTRA, protocol_version

    crc = x25crc()
    crc.accumulate_str("PROTOCOL_VERSION ")
    for typ, name, n in (("uint16_t", "version", 0), ("uint16_t", "min_version", 0), ("uint16_t", "max_version", 0),
                         ("uint8_t", "spec_version_hash", 8), ("uint8_t", "library_version_hash", 8)):  # fmt: skip
        crc.accumulate_str(f"{typ} {name} ")
        if n:
            crc.accumulate([n])
    assert (crc.crc & 0xFF) ^ (crc.crc >> 8) == PROTOCOL_VERSION_CRC_EXTRA
    msg_id, _, payload = protocol_version(None)  # type: ignore[arg-type]
    assert msg_id == 300 and payload == bytes([200, 0, 100, 0, 200])  # MAVLink 2 cuts the zero hashes


def test_ftp_requests_get_one_clean_answer_each() -> None:
    """Each FTP request: seq + 1, the session and the request's opcode echoed; a NAK carries its error code."""
    from autopilot import ftp

    def req(opcode: int, seq: int = 41, session: int = 3, data: bytes = b"") -> bytes:
        return ftp.HEADER.pack(seq, session, opcode, len(data), 0, 0, 0, 0) + data

    cases = {ftp.OP_OPEN_FILE_RO: ftp.ERR_FILE_NOT_FOUND, ftp.OP_LIST_DIRECTORY: ftp.ERR_FILE_NOT_FOUND,
             ftp.OP_BURST_READ_FILE: ftp.ERR_INVALID_SESSION, ftp.OP_CREATE_FILE: ftp.ERR_FILE_PROTECTED,
             99: ftp.ERR_UNKNOWN_COMMAND}  # fmt: skip
    for opcode, err in cases.items():
        out = ftp.reply_payload(req(opcode, data=b"@PARAM/param.pck"))
        assert out is not None and len(out) == ftp.PAYLOAD_BYTES
        seq, session, op, size, req_op, *_ = ftp.HEADER.unpack_from(out)
        assert (seq, session, op, size, req_op, out[ftp.HEADER.size]) == (42, 3, ftp.OP_NAK, 1, opcode, err)
    ack = ftp.reply_payload(req(ftp.OP_TERMINATE_SESSION, seq=0xFFFF))
    assert ack is not None and ftp.HEADER.unpack_from(ack)[:5] == (0, 3, ftp.OP_ACK, 0, ftp.OP_TERMINATE_SESSION)
    assert ftp.reply_payload(b"\x01\x02") is None  # too short to be a request
    assert ftp.reply_payload(req(ftp.OP_NAK)) is None  # a reply is never answered


def test_ftp_server_answers_the_sender_only_for_component_1() -> None:
    from autopilot.ftp import HEADER, OP_OPEN_FILE_RO, FtpServer

    sent: list[M.MAVLink_file_transfer_protocol_message] = []
    payload = list((HEADER.pack(7, 0, OP_OPEN_FILE_RO, 0, 0, 0, 0, 0)).ljust(251, b"\0"))
    for target_component, answered in ((1, True), (0, True), (100, False)):
        msg = M.MAVLink_file_transfer_protocol_message(0, 1, target_component, payload)
        msg._header = M.MAVLink_header(msg.id, srcSystem=255, srcComponent=190)
        sent.clear()
        assert FtpServer().handle(msg, sent.append)
        assert bool(sent) == answered
        if answered:
            assert (sent[0].target_system, sent[0].target_component) == (255, 190)
    assert not FtpServer().handle(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), sent.append)


# --- takeoff, landing and auto-disarm on a Vehicle (PX4 v1.15's navigator and commander) -----------

G = 9.80665
HOME_AMSL_M = 488.0


def _vehicle(index: int = 0) -> Vehicle:
    origin = GeodeticOrigin(lat_deg=47.397742, lon_deg=8.545594, alt_m=HOME_AMSL_M - 0.5)
    v = Vehicle(index, origin, np.array([0.0, 0.0, -0.5]), 0.0, 0.0)
    v.events.texts.clear()
    return v


def _run_to(v: Vehicle, t_s: float, dt_s: float = 0.025) -> None:
    """Control steps of a vehicle resting on the ground until simulated time t_s."""
    while v.time_s < t_s - 1e-9:
        s = SensorSample(round(v.time_s + dt_s, 6), np.zeros(3), np.array([0.0, 0.0, -G]), 0.5, 0.0)
        v.update(s, None, dt_s)


def _texts(v: Vehicle) -> list[str]:
    return [t for _, t in v.events.texts]


def _takeoff_cmd(v: Vehicle, z: float, frame: int | None = None) -> int:
    """NAV_TAKEOFF as COMMAND_LONG (frame None: param7 AMSL) or COMMAND_INT in ``frame``."""
    from autopilot.commands import Command, CommandHandler
    from autopilot.telemetry import Streams

    nan = math.nan
    f = int(M.MAV_FRAME_GLOBAL) if frame is None else frame
    cmd = Command(int(M.MAV_CMD_NAV_TAKEOFF), (0.0, 0.0, 0.0, nan, nan, nan, z), f, (245, 190))
    return CommandHandler(v).handle(cmd, Streams({}), lambda _m: None)


def test_takeoff_param7_is_amsl_as_px4_reads_it() -> None:
    """MAVProxy's `takeoff 40` is COMMAND_LONG param7 = 40: 40 m AMSL, below the pad at 488 m. PX4 v1.15
    raises a target under home + MIS_TAKEOFF_ALT to that minimum ("Using minimum takeoff altitude")."""
    v = _vehicle()
    assert v.arm() == M.MAV_RESULT_ACCEPTED
    assert _takeoff_cmd(v, 40.0) == M.MAV_RESULT_ACCEPTED
    assert v.mode == FlightMode.TAKEOFF and v.takeoff_alt_m == pytest.approx(v.params["MIS_TAKEOFF_ALT"])
    assert f"Using minimum takeoff altitude: {v.params['MIS_TAKEOFF_ALT']:.2f} m" in _texts(v)
    # AMSL above home: taken as it is
    assert _takeoff_cmd(v, HOME_AMSL_M + 80.0) == M.MAV_RESULT_ACCEPTED and v.takeoff_alt_m == pytest.approx(80.0)
    # above MIS_TAKEOFF_ALT's max above home: DENIED
    assert _takeoff_cmd(v, HOME_AMSL_M + 900.0) == M.MAV_RESULT_DENIED and v.takeoff_alt_m == pytest.approx(80.0)


def test_takeoff_nan_is_mis_takeoff_alt_and_relative_frames_are_above_home() -> None:
    v = _vehicle()
    v.arm()
    v.params.set("MIS_TAKEOFF_ALT", 35.0)
    assert _takeoff_cmd(v, math.nan) == M.MAV_RESULT_ACCEPTED and v.takeoff_alt_m == pytest.approx(35.0)
    assert "Using minimum takeoff altitude: 35.00 m" in _texts(v)
    for frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        assert _takeoff_cmd(v, 40.0, int(frame)) == M.MAV_RESULT_ACCEPTED and v.takeoff_alt_m == pytest.approx(40.0)
    assert _takeoff_cmd(v, HOME_AMSL_M + 60.0, int(M.MAV_FRAME_GLOBAL_INT)) == M.MAV_RESULT_ACCEPTED
    assert v.takeoff_alt_m == pytest.approx(60.0)
    disarmed = _vehicle()
    assert _takeoff_cmd(disarmed, math.nan) == M.MAV_RESULT_DENIED and disarmed.mode == FlightMode.LOITER


def test_armed_on_the_ground_without_takeoff_disarms_after_com_disarm_prflt() -> None:
    v = _vehicle()
    v.arm()
    _run_to(v, 9.9)
    assert v.armed
    _run_to(v, 10.05)
    assert not v.armed and "Disarmed by auto preflight disarming" in _texts(v)
    # re-armed later: the timeout counts from the new arming; <= 0 never disarms
    v.params.set("COM_DISARM_PRFLT", 4.0)
    v.arm()
    _run_to(v, 13.9)
    assert v.armed
    _run_to(v, 14.1)
    assert not v.armed
    v.params.set("COM_DISARM_PRFLT", -1.0)
    v.arm()
    _run_to(v, 60.0)
    assert v.armed


def test_a_landed_vehicle_disarms_com_disarm_land_after_touchdown() -> None:
    v = _vehicle()
    v.arm()
    v.on_launched(np.array([0.0, 0.0, -12.5]), 0.0, 23.0)
    v.time_s = 30.0  # a flight, then touchdown: the sim parks the airframe
    v.on_parked()
    assert v.armed and v.landed
    _run_to(v, 31.9)
    assert v.armed  # COM_DISARM_LAND = 2 s; the preflight timeout no longer applies after a takeoff
    _run_to(v, 32.05)
    assert not v.armed and _texts(v)[-1] == "Disarmed by landing"
    w = _vehicle()
    w.params.set("COM_DISARM_LAND", -1.0)
    w.arm()
    w.on_launched(np.array([0.0, 0.0, -12.5]), 0.0, 23.0)
    w.on_parked()
    _run_to(w, 40.0)
    assert w.armed  # disabled: stays armed on the ground, as PX4


def test_nav_land_on_the_ground_is_accepted_as_px4() -> None:
    v = _vehicle()
    assert v.land() == M.MAV_RESULT_ACCEPTED
    assert v.mode == FlightMode.LAND and v.landed and not v.landing
    assert "Landing at current position" in _texts(v)


def test_each_vehicle_reports_its_own_mav_sys_id_and_the_client_parameters_exist() -> None:
    assert _vehicle(2).params["MAV_SYS_ID"] == 3
    defs = load_param_defs()
    for name in ("SYS_AUTOSTART", "MAV_SYS_ID", "NAV_RCL_ACT", "GF_ACTION", "COM_DISARM_PRFLT", "COM_DISARM_LAND",
                 "NAV_ACC_RAD", "NAV_LOITER_RAD", "NAV_FW_ALT_RAD", "MIS_TAKEOFF_ALT", "COM_RC_IN_MODE"):  # fmt: skip
        d = defs[name]
        assert d.px4 and d.description, name
    assert defs["SYS_AUTOSTART"].default == 1030 and defs["COM_DISARM_PRFLT"].default == 10.0


# --- tlogs on simulated time ----------------------------------------------------------------------


def test_tlog_stamps_are_simulated_time_and_wall_time_is_a_system_time_record(tmp_path: Path) -> None:
    import time

    from pymavlink import mavutil

    from ground_station.tlog import TlogWriter

    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    before_us = int(time.time() * 1e6)
    with TlogWriter(tmp_path / "f.tlog") as t:
        for sim_s in (0.0, 0.5, 1.0, 1.5, 2.25):  # written at once (wall time ~0), dated 0 .. 2.25 s simulated
            t.write_sim(M.MAVLink_attitude_message(int(sim_s * 1000), 0, 0, 0, 0, 0, 0).pack(mav), sim_s)
        base = t.base_unix_us
    assert before_us <= base <= int(time.time() * 1e6)
    log = mavutil.mavlink_connection(str(tmp_path / "f.tlog"))
    seen = []
    while (m := log.recv_match()) is not None:
        seen.append((m.get_type(), round(m._timestamp - base * 1e-6, 6), m))
    att = [(t, m.time_boot_ms) for kind, t, m in seen if kind == "ATTITUDE"]
    assert att == [(0.0, 0), (0.5, 500), (1.0, 1000), (1.5, 1500), (2.25, 2250)]
    rec = [(t, m) for kind, t, m in seen if kind == "SYSTEM_TIME"]
    assert [t for t, _ in rec] == [0.0, 1.0, 2.25]  # at the start, then once per simulated second
    assert all(m.get_srcSystem() == 255 and m.time_boot_ms == round(t * 1000) for t, m in rec)
    assert all(abs(m.time_unix_usec - base) < 5e6 for _, m in rec)  # the wall clock: all within moments


# --- plans (fence, rally, DO_JUMP checks) and the commands PX4 v1.15's Commander answers ----------


def _cmd(v: Vehicle, command: int, *params: float, frame: int | None = None) -> int:
    from autopilot.commands import Command, CommandHandler
    from autopilot.telemetry import Streams

    p = (list(params) + [math.nan] * 7)[:7]
    f = int(M.MAV_FRAME_GLOBAL) if frame is None else frame
    return CommandHandler(v).handle(Command(command, tuple(p), f, (245, 190)), Streams({}), lambda _m: None)  # type: ignore[arg-type]


def _protocol(v: Vehicle) -> tuple[object, list[object]]:
    from autopilot.mission import MissionProtocol
    from autopilot.node import vehicle_plans

    return MissionProtocol(vehicle_plans(v), v.set_mission_current, lambda _t, _s: None), []


def _from(msg: object) -> object:
    msg._header = M.MAVLink_header(msg.id, srcSystem=245, srcComponent=190)  # type: ignore[attr-defined]
    return msg


def _upload(proto: object, items: list[tuple[int, float, float, float]], mtype: int) -> list[object]:
    """Upload (command, param1, lat, lon) items of one plan type; returns what the vehicle sent."""
    sent: list[object] = []
    proto.handle(_from(M.MAVLink_mission_count_message(1, 1, len(items), mtype)), sent.append)  # type: ignore[attr-defined]
    for seq, (command, p1, lat, lon) in enumerate(items):
        msg = M.MAVLink_mission_item_int_message(1, 1, seq, M.MAV_FRAME_GLOBAL_INT, command, 0, 1, p1, 0, 0, 0,
                                                 round(lat * 1e7), round(lon * 1e7), 500.0, mtype)  # fmt: skip
        proto.handle(_from(msg), sent.append)  # type: ignore[attr-defined]
    return sent


def test_fence_and_rally_upload_download_and_clear() -> None:
    v = _vehicle()
    proto, _ = _protocol(v)
    lat0, lon0 = 47.397742, 8.545594
    d = 0.004
    poly = [(M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 4.0, lat0 + a, lon0 + b)
            for a, b in ((-d, -d), (-d, d), (d, d), (d, -d))]  # fmt: skip
    circle = [(M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, 50.0, lat0 + 0.001, lon0)]
    sent = _upload(proto, poly + circle, M.MAV_MISSION_TYPE_FENCE)
    types = [m.get_type() for m in sent]
    assert types == ["MISSION_REQUEST_INT"] * 5 + ["MISSION_ACK"]
    assert sent[-1].type == M.MAV_MISSION_ACCEPTED and sent[-1].mission_type == M.MAV_MISSION_TYPE_FENCE
    assert all(m.mission_type == M.MAV_MISSION_TYPE_FENCE for m in sent[:-1])
    g = v.geofence
    assert len(g.inclusion_polygons) == 1 and len(g.exclusion_circles) == 1
    assert g.violation(np.zeros(2)) is None  # home: inside the square, outside the circle
    assert g.violation(np.array([111.0, 0.0])) == "inside an exclusion circle"
    assert g.violation(np.array([0.0, 500.0])) == "outside the inclusion areas"
    # download
    out: list[object] = []
    proto.handle(_from(M.MAVLink_mission_request_list_message(1, 1, M.MAV_MISSION_TYPE_FENCE)), out.append)  # type: ignore[attr-defined]
    assert out[-1].get_type() == "MISSION_COUNT" and out[-1].count == 5
    proto.handle(_from(M.MAVLink_mission_request_int_message(1, 1, 4, M.MAV_MISSION_TYPE_FENCE)), out.append)  # type: ignore[attr-defined]
    assert out[-1].command == M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION and out[-1].mission_type == 1
    # a polygon short of its vertex count, and a mission item in a fence: refused, the fence kept
    bad = _upload(proto, poly[:3] + circle, M.MAV_MISSION_TYPE_FENCE)
    assert bad[-1].type == M.MAV_MISSION_INVALID_PARAM1 and len(v.fence_items) == 5
    bad = _upload(proto, [(M.MAV_CMD_NAV_WAYPOINT, 0.0, lat0, lon0)], M.MAV_MISSION_TYPE_FENCE)
    assert bad[-1].type == M.MAV_MISSION_UNSUPPORTED
    # rally
    sent = _upload(proto, [(M.MAV_CMD_NAV_RALLY_POINT, 0.0, lat0 + d, lon0)], M.MAV_MISSION_TYPE_RALLY)
    assert sent[-1].type == M.MAV_MISSION_ACCEPTED and len(v.rally_items) == 1
    # CLEAR_ALL of type ALL clears every plan, one ACK
    out.clear()
    proto.handle(_from(M.MAVLink_mission_clear_all_message(1, 1, M.MAV_MISSION_TYPE_ALL)), out.append)  # type: ignore[attr-defined]
    assert len(out) == 1 and out[0].type == M.MAV_MISSION_ACCEPTED
    assert not v.fence_items and not v.rally_items and v.geofence.empty


def test_do_jump_is_checked_against_the_mission() -> None:
    v = _vehicle()
    proto, _ = _protocol(v)
    lat0, lon0 = 47.397742, 8.545594
    wp = (M.MAV_CMD_NAV_WAYPOINT, 0.0, lat0 + 0.003, lon0)
    assert _upload(proto, [wp, (M.MAV_CMD_DO_JUMP, 0.0, 0.0, 0.0)], 0)[-1].type == M.MAV_MISSION_ACCEPTED
    assert _upload(proto, [wp, (M.MAV_CMD_DO_JUMP, 5.0, 0.0, 0.0)], 0)[-1].type == M.MAV_MISSION_INVALID_PARAM1
    assert _upload(proto, [wp, (M.MAV_CMD_DO_JUMP, 1.0, 0.0, 0.0)], 0)[-1].type == M.MAV_MISSION_INVALID_PARAM1
    assert len(v.mission) == 2


def test_commands_answered_as_px4_v115() -> None:
    v = _vehicle()
    # DO_PAUSE_CONTINUE: Commander has no case for it
    assert _cmd(v, M.MAV_CMD_DO_PAUSE_CONTINUE, 0.0) == M.MAV_RESULT_UNSUPPORTED
    # DO_REPOSITION without the CHANGE_MODE flag, or with another flag: UNSUPPORTED
    assert _cmd(v, M.MAV_CMD_DO_REPOSITION, -1.0, 0.0) == M.MAV_RESULT_UNSUPPORTED
    assert _cmd(v, M.MAV_CMD_DO_REPOSITION, -1.0, 3.0) == M.MAV_RESULT_UNSUPPORTED
    # DO_SET_HOME: the given point (AMSL), or here; a NaN altitude: DENIED
    assert _cmd(v, M.MAV_CMD_DO_SET_HOME, 0.0, math.nan, math.nan, math.nan, 47.4, 8.55, 500.0) == 0
    lat, lon, alt = v.ned_to_lla(v.home_ned_m)
    assert (round(lat, 6), round(lon, 6), round(alt, 2)) == (47.4, 8.55, 500.0)
    assert _cmd(v, M.MAV_CMD_DO_SET_HOME, 0.0, math.nan, math.nan, math.nan, 47.4, 8.55) == M.MAV_RESULT_DENIED
    assert _cmd(v, M.MAV_CMD_DO_SET_HOME, 1.0) == M.MAV_RESULT_ACCEPTED
    assert np.allclose(v.home_ned_m, v.estimate.pos_ned_m)
    # PREFLIGHT_REBOOT_SHUTDOWN: 0 nothing, 1/3 reboot when disarmed, 2 shutdown (no power control) DENIED
    assert _cmd(v, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0.0) == M.MAV_RESULT_ACCEPTED
    assert _cmd(v, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 2.0) == M.MAV_RESULT_DENIED
    v.set_mode(FlightMode.MANUAL)
    assert _cmd(v, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1.0) == M.MAV_RESULT_ACCEPTED
    assert v.mode == FlightMode.LOITER
    v.arm()
    assert _cmd(v, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1.0) == M.MAV_RESULT_DENIED
    # DO_ORBIT on the ground and DO_LAND_START without a landing sequence
    assert _cmd(v, M.MAV_CMD_DO_ORBIT, 100.0) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert _cmd(v, M.MAV_CMD_DO_LAND_START) == M.MAV_RESULT_FAILED


def test_position_targets_decode_type_masks_and_frames() -> None:
    from autopilot.offboard import global_int_target, local_ned_target

    v = _vehicle()
    ign_vel_acc = 0b0000_1111_1111_1000  # position only (+ yaw, yaw rate ignored)
    m = M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, ign_vel_acc,
                                                        100.0, 50.0, -60.0, 0, 0, 0, 0, 0, 0, 0, 0)  # fmt: skip
    assert local_ned_target(v, m)
    t = v.position_target
    assert t is not None and np.allclose(t.pos_ned_m, [100.0, 50.0, -60.0]) and t.vel_ned_m_s is None
    # z ignored: hold the height (NaN); velocity only; accelerations only: dropped
    m.type_mask = ign_vel_acc | M.POSITION_TARGET_TYPEMASK_Z_IGNORE
    assert local_ned_target(v, m) and math.isnan(v.position_target.pos_ned_m[2])  # type: ignore[union-attr]
    vel_only = M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_BODY_NED, 0b0000_1111_1100_0111,
                                                               0, 0, 0, 10.0, 0.0, -1.0, 0, 0, 0, 0, 0)  # fmt: skip
    assert local_ned_target(v, vel_only)
    t = v.position_target
    assert t is not None and t.pos_ned_m is None and np.allclose(t.vel_ned_m_s, [10.0, 0.0, -1.0], atol=1e-9)
    acc_only = M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b0000_1100_0011_1111,
                                                               0, 0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0)  # fmt: skip
    assert not local_ned_target(v, acc_only)
    # GLOBAL_INT above home
    g = M.MAVLink_set_position_target_global_int_message(0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, ign_vel_acc,
                                                         473977420, 85455940, 50.0, 0, 0, 0, 0, 0, 0, 0, 0)  # fmt: skip
    assert global_int_target(v, g)
    t = v.position_target
    assert t is not None and np.allclose(t.pos_ned_m, [0.0, 0.0, -(v.home_alt_m + 50.0)], atol=0.05)
    # OFFBOARD needs fresh setpoints of either kind
    assert v.set_mode(FlightMode.OFFBOARD) == M.MAV_RESULT_ACCEPTED
