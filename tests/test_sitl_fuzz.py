"""A million fuzz frames into one vehicle's API endpoint: no crash, and every microservice still answers.

The frames (tests/mavfuzz.py): noise, bit-flipped, truncated, unknown-id and glued frames, and
MAVLink 1 and 2 frames with a correct CRC over random payloads of random messages (those reach the
handlers). They go in batches of ``BATCH`` datagrams, each followed by a TIMESYNC whose answer says the
vehicle has read the batch (pacing: nothing is lost to a full socket buffer), to a SITL whose receive
budget (``--rx-per-tick``) is raised to hold a batch: every frame is parsed and handled.

``SWARM_FUZZ_FRAMES`` sets the count: 200,000 by default (``make test``: about 40 s on two loaded
cores), 1,000,000 for the full run (``SWARM_FUZZ_FRAMES=1000000``: 3 to 4 minutes on two cores with other
work, 0 crashes when last run). The vehicle parses and handles about 5,000-20,000 frames per second
depending on the machine's load; the frames are made in chunks (about 5 s per million).
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

from autopilot.testing import open_scenario, start_sitl, stop_sitl  # noqa: E402
from tests.mavfuzz import fuzz_frames  # noqa: E402

pytestmark = pytest.mark.slow
OFFSET = 2000
FRAMES = int(os.environ.get("SWARM_FUZZ_FRAMES", "200000"))
"""Fuzz frames sent; 1,000,000 for the full run (module docstring)."""
BATCH = 1000
"""Datagrams between two TIMESYNC sentinels (the SITL's receive budget is raised to hold them)."""
CHUNK = 50_000
RETRY_S = 1.0
DEADLINE_S = 60.0


class _Sentinel:
    """TIMESYNC requests (tc1 = 0) from the fuzz socket; the vehicle answers the sender of its last valid
    message, this socket, with ts1 echoed."""

    def __init__(self, sock: socket.socket, target: tuple[str, int]) -> None:
        self.sock, self.target = sock, target
        self.mav = M.MAVLink(None, srcSystem=251, srcComponent=190)
        self.mav.robust_parsing = True
        self.n = 0

    def roundtrip(self, timeout_s: float = 5.0) -> bool:
        self.n += 1
        marker = 0x5EED0000 + self.n
        buf = M.MAVLink_timesync_message(0, marker).pack(self.mav)
        end = time.monotonic() + timeout_s
        resend = 0.0
        while time.monotonic() < end:
            if time.monotonic() >= resend:
                self.sock.sendto(buf, self.target)
                resend = time.monotonic() + 0.5
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                time.sleep(0.0005)
                continue
            except OSError:
                continue
            self.mav.buf, self.mav.buf_index = bytearray(), 0
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() == "TIMESYNC" and m.ts1 == marker and m.tc1 != 0:
                    return True
        return False


def _ask(conn: Any, request: Callable[[], None], kind: str, cond: Callable[[Any], bool], end: float) -> Any:
    """Send request (again every RETRY_S) until a `kind` message satisfying cond arrives or wall time `end`."""
    while time.monotonic() < end:
        request()
        retry = min(time.monotonic() + RETRY_S, end)
        while time.monotonic() < retry:
            m = conn.recv_match(type=kind, blocking=True, timeout=0.2)
            if m is not None and cond(m):
                return m
    return None


def test_fuzzed_endpoint_keeps_answering(tmp_path: Path) -> None:
    scn = open_scenario(tmp_path / "open.toml")
    proc = start_sitl(scn, 1, OFFSET, "--speedup", "2", "--rx-per-tick", str(BATCH + 8))
    conn = None
    t_start = time.monotonic()
    try:
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14540 + OFFSET}", source_system=245)
        assert conn.wait_heartbeat(timeout=30) is not None
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setblocking(False)
        target = ("127.0.0.1", 14580 + OFFSET)
        sentinel = _Sentinel(sock, target)
        assert sentinel.roundtrip(), "no TIMESYNC answer before fuzzing"
        sent = 0
        for c in range(0, FRAMES, CHUNK):
            frames = fuzz_frames(min(CHUNK, FRAMES - c), seed=1 + c // CHUNK)
            for b in range(0, len(frames), BATCH):
                for f in frames[b : b + BATCH]:
                    try:
                        sock.sendto(f, target)
                    except BlockingIOError:
                        time.sleep(0.001)
                        sock.sendto(f, target)
                sent += len(frames[b : b + BATCH])
                assert sentinel.roundtrip(), f"the vehicle stopped answering TIMESYNC after {sent} frames"
            assert proc.poll() is None, f"the SITL died under fuzzing after {sent} frames"
        sock.close()
        fuzz_wall_s = time.monotonic() - t_start
        # ask like a real MAVLink client, re-sending each request every RETRY_S until it is answered
        end = time.monotonic() + DEADLINE_S
        pv = _ask(conn, lambda: conn.mav.param_request_read_send(1, 1, b"FW_AIRSPD_TRIM", -1), "PARAM_VALUE",
                  lambda m: m.param_id == "FW_AIRSPD_TRIM", end)  # fmt: skip
        assert pv is not None, "no PARAM_VALUE after fuzzing"
        assert pv.param_value == pytest.approx(23.0)
        ack = _ask(conn, lambda: conn.mav.command_long_send(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0), "COMMAND_ACK",
                   lambda m: m.command == 31999, end)  # fmt: skip
        assert ack is not None, "no COMMAND_ACK after fuzzing"
        assert ack.result == M.MAV_RESULT_UNSUPPORTED
        cnt = _ask(conn, lambda: conn.mav.mission_request_list_send(1, 1, 0), "MISSION_COUNT", lambda m: True, end)
        assert cnt is not None, "no MISSION_COUNT after fuzzing"
        # telemetry and heartbeat keep flowing
        assert _ask(conn, lambda: None, "HEARTBEAT", lambda m: m.get_srcSystem() == 1, end) is not None
        assert _ask(conn, lambda: None, "GLOBAL_POSITION_INT", lambda m: m.get_srcSystem() == 1, end) is not None
        print(f"{sent} fuzz frames in {fuzz_wall_s:.0f} s wall")
    finally:
        if conn is not None:
            conn.close()
        out = stop_sitl(proc)
    assert "Traceback" not in out, out[-3000:]
    assert "error handling" not in out, out[-3000:]
