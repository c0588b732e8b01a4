"""MAVLink 2 signing on the GCS link: the spec's framing (interoperable with pymavlink), 10,000 unsigned,
wrongly signed and replayed commands refused, a signed pymavlink client flies a mission, key files."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

from autopilot.signing import LinkSigning, SigningKeyError, key_from_text, load_keys, timestamp_now  # noqa: E402
from autopilot.testing import open_scenario, start_sitl, stop_sitl  # noqa: E402
from autopilot.wire import encode, frame  # noqa: E402

OFFSET = 2200  # distinct per test file: GCS 16750, vehicle GCS link 20770
KEY = bytes(range(32))
WRONG = bytes(range(1, 33))
ATTACKS = 10_000
REPLIES = ("COMMAND_ACK", "PARAM_VALUE", "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK", "MISSION_COUNT")


def _pymavlink_signer(key: bytes, link_id: int = 0) -> Any:
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    mav.signing.secret_key, mav.signing.sign_outgoing = key, True
    mav.signing.link_id, mav.signing.timestamp = link_id, timestamp_now()
    return mav


def test_signatures_interoperate_and_replays_are_refused() -> None:
    ours = LinkSigning(KEY, link_id=1)
    msg = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    # ours -> pymavlink with the key: accepted; with the wrong key: refused
    buf = frame(encode(M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)), 7, 1, 1, ours.signature)
    rx = M.MAVLink(None)
    rx.signing.secret_key = KEY
    assert [m.get_type() for m in rx.parse_buffer(buf) or []] == ["COMMAND_LONG"]
    rx_bad = M.MAVLink(None)
    rx_bad.signing.secret_key = WRONG
    rx_bad.robust_parsing = True
    assert all(m.get_type() == "BAD_DATA" for m in rx_bad.parse_buffer(buf) or [])
    # pymavlink -> ours: accepted once, then the same frame again is a replay
    tx = _pymavlink_signer(KEY)
    signed = msg.pack(tx)
    check = LinkSigning(KEY)
    assert check.check(signed, msg.id) is None and check.last_signed
    assert check.check(signed, msg.id) == "replay"
    assert LinkSigning(WRONG).check(signed, msg.id) == "bad signature"
    assert LinkSigning(KEY).check(msg.pack(M.MAVLink(None, 255, 190)), msg.id) == "unsigned"
    hb = M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    assert LinkSigning(KEY).check(hb.pack(M.MAVLink(None, 255, 190)), hb.id) is None  # accepted unsigned
    # a new stream more than a minute behind our clock is refused (a recording replayed later)
    old = _pymavlink_signer(KEY)
    old.signing.timestamp = timestamp_now() - 120 * 100_000
    assert LinkSigning(KEY).check(msg.pack(old), msg.id) == "stale stream"
    # a forged frame with a far-future timestamp does not lock the stream out
    c = LinkSigning(KEY)
    forger = _pymavlink_signer(WRONG)
    forger.signing.timestamp = timestamp_now() + 10**9
    assert c.check(msg.pack(forger), msg.id) == "bad signature"
    assert c.check(msg.pack(_pymavlink_signer(KEY)), msg.id) is None


def test_key_files(tmp_path: Path) -> None:
    (tmp_path / "hex").write_text(KEY.hex() + "\n")
    assert load_keys(tmp_path / "hex") == [KEY]
    (tmp_path / "two").write_text("# one per vehicle\ncorrect horse battery\n" + WRONG.hex() + "\n")
    assert load_keys(tmp_path / "two") == [key_from_text("correct horse battery"), WRONG]
    (tmp_path / "raw").write_bytes(bytes([200] * 32))
    assert load_keys(tmp_path / "raw") == [bytes([200] * 32)]
    for name, text, needle in [("empty", "\n# nothing\n", "no key"), ("short", "abc\n", "at least 8")]:
        (tmp_path / name).write_text(text)
        with pytest.raises(SigningKeyError, match=needle) as e:
            load_keys(tmp_path / name)
        assert "\n" not in str(e.value)
    with pytest.raises(SigningKeyError, match="No such file"):
        load_keys(tmp_path / "missing")


def _attack_frames(replay_of: bytes) -> list[bytes]:
    """ATTACKS frames: unsigned, signed with a wrong key, and replays of a frame the vehicle accepted."""
    plain = M.MAVLink(None, srcSystem=255, srcComponent=190)
    wrong = _pymavlink_signer(WRONG)
    msgs = [
        M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
        M.MAVLink_command_long_message(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4 << 16 | 4 << 24),
        M.MAVLink_mission_count_message(1, 1, 3, 0),
        M.MAVLink_mission_clear_all_message(1, 1, 0),
        M.MAVLink_mission_request_list_message(1, 1, 0),
        M.MAVLink_param_set_message(1, 1, b"FW_AIRSPD_TRIM", 19.0, M.MAV_PARAM_TYPE_REAL32),
        M.MAVLink_param_request_read_message(1, 1, b"FW_AIRSPD_TRIM", -1),
        M.MAVLink_setup_signing_message(1, 1, list(WRONG), timestamp_now()),
    ]
    out = []
    for k in range(ATTACKS):
        kind, m = k % 3, msgs[k % len(msgs)]
        if kind == 0:
            out.append(bytes(m.pack(plain)))
        elif kind == 1:
            out.append(bytes(m.pack(wrong)))
        else:
            out.append(replay_of)
        plain.seq = wrong.seq = (plain.seq + 1) % 256
    return out


def _recv(conn: Any, kinds: Any, timeout_s: float, cond: Any = None) -> Any:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        m = conn.recv_match(type=kinds, blocking=True, timeout=0.2)
        if m is not None and (cond is None or cond(m)):
            return m
    return None


@pytest.mark.slow
def test_unsigned_wrong_and_replayed_refused_and_a_signed_client_flies(tmp_path: Path) -> None:
    keyfile = tmp_path / "key"
    keyfile.write_text(KEY.hex() + "\n")
    scn = open_scenario(tmp_path / "open.toml")
    proc = start_sitl(scn, 1, OFFSET, "--speedup", "4", "--signing-key", str(keyfile))
    conn = None
    try:
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14550 + OFFSET}", source_system=255, source_component=190)
        hb = conn.wait_heartbeat(timeout=30)
        assert hb is not None and hb.get_srcSystem() == 1
        assert conn.mav.signing.sig_count >= 1  # the vehicle signs its GCS link (pymavlink parses them keyless)
        # everything is sent from the client's own socket (the vehicle answers whoever sent its last valid
        # message: a refused one changes nothing); one signed request, accepted: its bytes are then replayed
        good = M.MAVLink_command_long_message(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0).pack(_pymavlink_signer(KEY, 3))
        conn.write(good)
        ack = _recv(conn, "COMMAND_ACK", 10, lambda m: m.command == 31999)
        assert ack is not None and ack.result == M.MAV_RESULT_UNSUPPORTED
        replies: list[str] = []
        frames = _attack_frames(bytes(good))
        for k in range(0, len(frames), 40):  # 40 per 20 ms: under the receive budget, none dropped unread
            for f in frames[k : k + 40]:
                conn.write(f)
            time.sleep(0.02)
            while (m := conn.recv_match(blocking=False)) is not None:
                if m.get_type() in REPLIES:
                    replies.append(m.get_type())
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            m = conn.recv_match(blocking=True, timeout=0.1)
            if m is not None and m.get_type() in REPLIES:
                replies.append(m.get_type())
        assert replies == [], f"{len(replies)} of {ATTACKS} attack frames answered: {replies[:5]}"
        hb = _recv(conn, "HEARTBEAT", 5, lambda m: m.get_srcSystem() == 1)
        assert hb is not None and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        # a signed pymavlink client: parameters, mission upload, arm, mission start, waypoint reached
        conn.setup_signing(KEY, sign_outgoing=True, link_id=5, initial_timestamp=timestamp_now())
        conn.mav.param_request_read_send(1, 1, b"FW_AIRSPD_TRIM", -1)
        pv = _recv(conn, "PARAM_VALUE", 10, lambda m: m.param_id == "FW_AIRSPD_TRIM")
        assert pv is not None and pv.param_value == pytest.approx(23.0)  # the unsigned PARAM_SET did nothing
        pos = _recv(conn, "GLOBAL_POSITION_INT", 10, lambda m: m.get_srcSystem() == 1)
        lat0, lon0 = pos.lat * 1e-7, pos.lon * 1e-7
        items = [
            M.MAVLink_mission_item_int_message(
                1,
                1,
                k,
                M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                M.MAV_CMD_NAV_WAYPOINT,
                0,
                1,
                0,
                25.0,
                0,
                0,
                int((lat0 + dn * 9e-6) * 1e7),
                int(lon0 * 1e7),
                60.0,
                0,
            )  # fmt: skip
            for k, dn in enumerate((250.0, 600.0))
        ]
        conn.mav.mission_count_send(1, 1, len(items), 0)
        while True:
            m = _recv(conn, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 10)
            assert m is not None, "signed mission upload stalled"
            if m.get_type() == "MISSION_ACK":
                assert m.type == M.MAV_MISSION_ACCEPTED
                break
            conn.mav.send(items[m.seq])
        conn.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = _recv(conn, "COMMAND_ACK", 10, lambda m: m.command == M.MAV_CMD_COMPONENT_ARM_DISARM)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        conn.mav.command_long_send(1, 1, M.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0)
        ack = _recv(conn, "COMMAND_ACK", 10, lambda m: m.command == M.MAV_CMD_MISSION_START)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert _recv(conn, "MISSION_ITEM_REACHED", 90, lambda m: m.seq == 0) is not None
        assert _recv(conn, "MISSION_ITEM_REACHED", 90, lambda m: m.seq == 1) is not None
        assert conn.mav.signing.goodsig_count > 100 and conn.mav.signing.badsig_count == 0  # the vehicle signs
    finally:
        if conn is not None:
            conn.close()
        out = stop_sitl(proc)
    assert "refused" in out and "Traceback" not in out, out[-2000:]
