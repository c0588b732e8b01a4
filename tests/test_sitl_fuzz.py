"""100,000 random and mutated frames into one vehicle's API endpoint; every microservice still answers."""

from __future__ import annotations

import os
import random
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

pytestmark = pytest.mark.slow
OFFSET = 2000
RETRY_S = 1.0
DEADLINE_S = 60.0


class _Sink:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, b: bytes) -> None:
        self.frames.append(bytes(b))


def _valid_frames() -> list[bytes]:
    sink = _Sink()
    mav = M.MAVLink(sink, srcSystem=250, srcComponent=190)
    mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 4, 4, 0, 0, 0, 0)
    mav.param_set_send(1, 1, b"FW_AIRSPD_TRIM", 1e9, M.MAV_PARAM_TYPE_REAL32)
    mav.mission_count_send(1, 1, 3, 0)
    mav.mission_item_int_send(1, 1, 5, 6, 16, 0, 1, 0, 0, 0, 0, 999999999, 0, 1e9, 0)
    mav.set_attitude_target_send(0, 1, 1, 0, [float("nan")] * 4, 0, 0, 0, 2.0)
    mav.mission_request_int_send(1, 1, 1000, 0)
    mav.heartbeat_send(6, 8, 0, 0, 0)
    return sink.frames


def _mutations(n: int, seed: int = 1) -> list[bytes]:
    rng = random.Random(seed)
    base = _valid_frames()
    out = []
    for k in range(n):
        f = bytearray(rng.choice(base))
        kind = k % 5
        if kind == 0:  # pure noise, sometimes with a MAVLink 2 start byte
            f = bytearray(rng.randbytes(rng.randint(1, 300)))
            if rng.random() < 0.5:
                f[0] = 0xFD
        elif kind == 1:  # bit flips (wrong CRC)
            for _ in range(rng.randint(1, 4)):
                i = rng.randrange(len(f))
                f[i] ^= 1 << rng.randrange(8)
        elif kind == 2:  # truncated
            f = f[: rng.randrange(1, len(f))]
        elif kind == 3:  # unknown message id, header intact
            f[7:10] = rng.randbytes(3)
        else:  # several frames glued, one corrupted in the middle
            f = f + bytearray(rng.randbytes(rng.randint(1, 20))) + bytearray(rng.choice(base))
        out.append(bytes(f))
    return out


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
    proc = start_sitl(scn, 1, OFFSET, "--speedup", "2")
    conn = None
    try:
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14540 + OFFSET}", source_system=245)
        assert conn.wait_heartbeat(timeout=30) is not None
        frames = _mutations(100_000)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        target = ("127.0.0.1", 14580 + OFFSET)
        for k, f in enumerate(frames):
            sock.sendto(f, target)
            if k % 200 == 199:
                time.sleep(0.002)  # let the vehicle read: an overflowing socket buffer would only drop frames
        sock.close()
        assert proc.poll() is None, "the SITL died under fuzzing"
        # after the flood the vehicle may still be working through its receive buffer, and a busy
        # machine may drop a datagram: ask like a real MAVLink client, re-sending each request
        # every RETRY_S until it is answered, within one overall deadline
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
    finally:
        if conn is not None:
            conn.close()
        stop_sitl(proc)
