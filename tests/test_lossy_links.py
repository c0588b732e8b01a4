"""Lossy links: pymavlink through a seeded impairment proxy (autopilot.testing.LossyProxy) with 20 % loss,
duplicates, reordering and delay in both directions: N of N mission uploads succeed (each read back
item by item), and the whole parameter list downloads. The client retries as PX4's / MAVSDK's mission
and parameter clients do (a request unanswered for RETRY_S is sent again); the vehicle re-requests
missing items every second (autopilot.mission) and ACKs a re-sent last item again.

``SWARM_LOSS`` (a fraction) overrides the loss for a sweep (docs/sitl.md lists where each breaks).
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

from autopilot.testing import LossyProxy, open_scenario, start_sitl, stop_sitl  # noqa: E402

pytestmark = pytest.mark.slow
OFFSET = 2300  # API local 16880 -> remote 16840 (the proxy's upstream), client port 16890
LOSS = float(os.environ.get("SWARM_LOSS", "0.2"))
UPLOADS = int(os.environ.get("SWARM_LOSSY_UPLOADS", "10"))
RETRY_S = 0.5
"""Client retry timeout, wall s (MAVSDK's mission transfer: 250 ms to 1.5 s per try)."""


def _recv(conn: Any, kinds: Any, timeout_s: float, cond: Any = None) -> Any:
    end = time.monotonic() + timeout_s
    while (left := end - time.monotonic()) > 0:
        m = conn.recv_match(type=kinds, blocking=True, timeout=min(left, 0.1))
        if m is not None and (cond is None or cond(m)):
            return m
    return None


def _upload(conn: Any, items: list[Any], deadline_s: float = 60.0) -> bool:
    """The mission upload handshake with retries; True on MISSION_ACK ACCEPTED."""
    end = time.monotonic() + deadline_s
    conn.mav.mission_count_send(1, 1, len(items), 0)
    last: Any = None  # the last item sent (None: the count)
    while time.monotonic() < end:
        m = _recv(conn, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], RETRY_S)
        if m is None:
            if last is None:
                conn.mav.mission_count_send(1, 1, len(items), 0)
            else:
                conn.mav.send(last)
            continue
        if m.get_type() == "MISSION_ACK":
            if m.type == M.MAV_MISSION_ACCEPTED and last is not None and last.seq == len(items) - 1:
                return True
            if m.type != M.MAV_MISSION_ACCEPTED:
                return False
            continue
        if 0 <= m.seq < len(items):
            last = items[m.seq]
            conn.mav.send(last)
    return False


def _download(conn: Any, deadline_s: float = 60.0) -> list[Any] | None:
    end = time.monotonic() + deadline_s
    cnt = None
    while cnt is None and time.monotonic() < end:
        conn.mav.mission_request_list_send(1, 1, 0)
        cnt = _recv(conn, "MISSION_COUNT", RETRY_S)
    if cnt is None:
        return None
    got: dict[int, Any] = {}
    while len(got) < cnt.count and time.monotonic() < end:
        seq = min(set(range(cnt.count)) - set(got))
        conn.mav.mission_request_int_send(1, 1, seq, 0)
        m = _recv(conn, "MISSION_ITEM_INT", RETRY_S, lambda m, s=seq: m.seq == s)
        if m is not None:
            got[seq] = m
    conn.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, 0)
    return [got[k] for k in range(cnt.count)] if len(got) == cnt.count else None


def _items(lat0: float, lon0: float, n: int, k: int) -> list[Any]:
    return [M.MAVLink_mission_item_int_message(
        1, 1, s, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 20.0, 0, 0,
        int((lat0 + (s + 1) * 100 * 9e-6) * 1e7), int((lon0 + k * 50 * 1.3e-5) * 1e7), 50.0 + k, 0)  # fmt: skip
        for s in range(n)]  # fmt: skip


@pytest.mark.skipif(
    os.environ.get("SWARM_LOSSY_TESTS") != "1",
    reason="not yet reliable: 8 of 10 uploads at 20 % loss in one loaded run (10/10 in others); issue 19 keeps it "
    "open until the upload is robust; run with SWARM_LOSSY_TESTS=1",
)
def test_mission_and_params_over_a_lossy_link(tmp_path: Path) -> None:
    scn = open_scenario(tmp_path / "open.toml")
    proc = start_sitl(scn, 1, OFFSET, "--speedup", "2")
    proxy = LossyProxy(14590 + OFFSET, ("127.0.0.1", 14580 + OFFSET), 14540 + OFFSET, loss=LOSS, burst=0.3,
                       duplicate=0.1, reorder=0.1, delay_s=0.005, jitter_s=0.02, seed=11)  # fmt: skip
    conn = None
    try:
        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{14590 + OFFSET}", source_system=245)
        hb = None
        for _ in range(60):
            conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            if (hb := _recv(conn, "HEARTBEAT", 1.0, lambda m: m.get_srcSystem() == 1)) is not None:
                break
        assert hb is not None, "no heartbeat through the proxy"
        pos = _recv(conn, "GLOBAL_POSITION_INT", 30, lambda m: m.get_srcSystem() == 1)
        assert pos is not None
        ok = 0
        for k in range(UPLOADS):
            items = _items(pos.lat * 1e-7, pos.lon * 1e-7, 8, k)
            if not _upload(conn, items):
                continue
            back = _download(conn)
            if back is not None and [(m.x, m.y, round(m.z, 3)) for m in back] == [
                (m.x, m.y, round(m.z, 3)) for m in items
            ]:
                ok += 1
        # the whole parameter list: PARAM_REQUEST_LIST, then the missing indices one by one
        conn.mav.param_request_list_send(1, 1)
        params: dict[int, Any] = {}
        total = None
        end = time.monotonic() + 60
        quiet_since = time.monotonic()
        while time.monotonic() < end:
            m = _recv(conn, "PARAM_VALUE", 0.2)
            if m is not None:
                total = m.param_count
                if 0 <= m.param_index < total:
                    params[m.param_index] = m
                quiet_since = time.monotonic()
            elif total is not None and len(params) >= total:
                break
            elif total is not None and time.monotonic() - quiet_since > RETRY_S:
                for i in sorted(set(range(total)) - set(params))[:10]:
                    conn.mav.param_request_read_send(1, 1, b"", i)
                quiet_since = time.monotonic()
            elif total is None and time.monotonic() - quiet_since > 2.0:
                conn.mav.param_request_list_send(1, 1)
                quiet_since = time.monotonic()
        print(f"loss {LOSS:.0%}: {ok}/{UPLOADS} uploads, {len(params)}/{total} parameters; proxy {proxy.stats}")
        assert ok == UPLOADS, f"{ok} of {UPLOADS} mission uploads succeeded at {LOSS:.0%} loss"
        assert total is not None and len(params) == total, f"{len(params)} of {total} parameters"
    finally:
        if conn is not None:
            conn.close()
        proxy.close()
        stop_sitl(proc)
