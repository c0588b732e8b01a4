"""A 20,000-frame burst into one vehicle's API port: answers stay prompt and the loop keeps its rate.

The receive path parses a bounded number of datagrams per control tick and drops the oldest of the
rest (autopilot.transport), so a burst neither builds a backlog nor stalls the control loop. Times
are simulated (time_boot_ms of the vehicle's ATTITUDE stream, 10 Hz on the API link); the SITL runs at
real time, so the 1 s bound is also about 1 s of wall time.
"""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from autopilot.testing import open_scenario, start_sitl, stop_sitl  # noqa: E402
from tests.mavfuzz import fuzz_frames  # noqa: E402

pytestmark = pytest.mark.slow
OFFSET = 2100  # distinct per test file
BURST = 20_000
ANSWER_WITHIN_S = 1.0
ATTITUDE_HZ = 10.0


def _drain(conn: mavutil.mavfile, attitude_ms: list[tuple[int, float, int]]) -> list[object]:
    """Every message waiting on conn; ATTITUDE stamps (time_boot_ms, wall) appended to attitude_ms."""
    out = []
    while (m := conn.recv_match(blocking=False)) is not None:
        if m.get_type() == "ATTITUDE" and m.get_srcSystem() == 1:
            attitude_ms.append((int(m.time_boot_ms), time.monotonic(), m.get_seq()))
        out.append(m)
    return out


def test_burst_delays_no_answer(tmp_path: Path) -> None:
    scn = open_scenario(tmp_path / "open.toml")
    proc = start_sitl(scn, 1, OFFSET)  # real time
    conn = None
    try:
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14540 + OFFSET}", source_system=245)
        assert conn.wait_heartbeat(timeout=30) is not None
        att: list[tuple[int, float, int]] = []
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            _drain(conn, att)
            time.sleep(0.02)
        assert att, "no ATTITUDE before the burst"
        t0_ms, wall0, _ = att[-1]
        # malformed frames only (noise, bit flips, truncated, unknown ids): none of them is a message
        frames = fuzz_frames(BURST, seed=7, kinds=(0, 1, 2, 3))
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        target = ("127.0.0.1", 14580 + OFFSET)
        for f in frames:
            sock.sendto(f, target)
        sock.close()
        burst_wall_s = time.monotonic() - wall0
        # the simulated time at the burst's end, at the latest: the newest ATTITUDE waiting now
        _drain(conn, att)
        t_end_ms = att[-1][0]
        # ask, and again every 0.1 s (wall) as a client would, until the answer comes
        answer_ms = None
        deadline = time.monotonic() + 30.0
        next_ask = 0.0
        asks = 0
        while answer_ms is None and time.monotonic() < deadline:
            if time.monotonic() >= next_ask:
                conn.mav.param_request_read_send(1, 1, b"FW_AIRSPD_TRIM", -1)
                asks += 1
                next_ask = time.monotonic() + 0.1
            for m in _drain(conn, att):
                if m.get_type() == "PARAM_VALUE" and m.param_id == "FW_AIRSPD_TRIM" and answer_ms is None:
                    answer_ms = -1  # dated by the first ATTITUDE after it
                    n_before = len(att)
                    assert m.param_value == pytest.approx(23.0)
            time.sleep(0.005)
        assert answer_ms is not None, "no PARAM_VALUE within 30 s of wall time after the burst"
        # one more simulated second of ATTITUDE
        end = time.monotonic() + 30.0
        while time.monotonic() < end and (len(att) <= n_before or att[-1][0] < att[n_before][0] + 1000):
            _drain(conn, att)
            time.sleep(0.02)
        assert len(att) > n_before, "no ATTITUDE after the answer"
        t1_ms = att[n_before][0]
        delay_s = (t1_ms - t_end_ms) / 1000.0
        print(
            f"burst of {BURST} sent in {burst_wall_s:.2f} s wall ({(t_end_ms - t0_ms) / 1000:.2f} s simulated); "
            f"answered {delay_s:.2f} s simulated after it ({asks} requests, one per 0.1 s wall)"
        )
        assert delay_s <= ANSWER_WITHIN_S, f"PARAM_VALUE {delay_s:.2f} s (simulated) after the burst"
        # the attitude loop kept its rate: no gap in the 10 Hz stream, and simulated time kept up
        # with the wall clock (a stalled loop would have stopped both)
        stamps = [ms for ms, _, _ in att if ms >= t0_ms]
        gaps = [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
        assert max(gaps) <= 2.5 * 1000 / ATTITUDE_HZ, f"ATTITUDE gap of {max(gaps)} ms simulated: {att[-60:]}"
        sim_s = (att[-1][0] - t0_ms) / 1000.0
        wall_s = att[-1][1] - wall0
        assert sim_s >= 0.5 * wall_s, f"the loop fell behind: {sim_s:.2f} s simulated in {wall_s:.2f} s of wall time"
        span_s = (stamps[-1] - stamps[0]) / 1000.0
        assert len(stamps) >= 0.8 * span_s * ATTITUDE_HZ, f"{len(stamps)} ATTITUDE in {span_s:.1f} s simulated"
    finally:
        if conn is not None:
            conn.close()
        out = stop_sitl(proc)
    assert "receive budget" in out, "the drops were not reported"
    assert "Traceback" not in out
