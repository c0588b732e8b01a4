"""Lockstep with several clients: the sim never runs past the smallest grant; MAVLink is served meanwhile."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from autopilot.testing import open_scenario, start_sitl, stop_sitl  # noqa: E402

pytestmark = pytest.mark.slow
OFFSET = 6500
LOCK_PORT = 4560 + OFFSET
M = mavutil.mavlink


class Client:
    """A lockstep client: ASCII datagrams to the SITL's lockstep port."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))

    def send(self, text: str) -> None:
        self.sock.sendto(text.encode(), ("127.0.0.1", LOCK_PORT))

    def reply(self, timeout: float) -> list[str] | None:
        self.sock.settimeout(timeout)
        try:
            data, _ = self.sock.recvfrom(256)
        except TimeoutError:
            return None
        return data.decode().split()

    def close(self) -> None:
        self.sock.close()


def test_two_lockstep_clients_and_a_mavlink_client(tmp_path: Path) -> None:
    proc = start_sitl(open_scenario(tmp_path / "open.toml"), 1, OFFSET, "--lockstep")
    a, b = Client(), Client()
    conn = None
    try:
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14540 + OFFSET}", source_system=245)
        assert conn.wait_heartbeat(timeout=30) is not None
        # A attaches: the sim stops at A's (empty) grant; B attaches at the same step
        a.send("ATTACH")
        ra = a.reply(10)
        assert ra is not None and ra[0] == "ATTACHED" and float(ra[3]) == 40.0
        b.send("ATTACH")
        rb = b.reply(10)
        assert rb is not None and rb[0] == "ATTACHED"
        step0 = int(rb[1])
        assert step0 == int(ra[1]), "the sim ran on with a client attached and nothing granted"
        # A grants 40 steps, B 20: the sim stops at +20 and only B hears DONE
        a.send("STEP 40")
        b.send("STEP 20")
        rb = b.reply(10)
        assert rb == ["DONE", str(step0 + 20), rb[2]]
        assert float(rb[2]) == pytest.approx(float(ra[2]) + 20 / 40.0, abs=1e-6)
        assert a.reply(0.5) is None, "A got DONE before B granted its steps"
        # paused, the vehicle still answers MAVLink (a command and its ACK)
        conn.mav.command_long_send(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=10, condition="COMMAND_ACK.command==31999")
        assert ack is not None and ack.result == M.MAV_RESULT_UNSUPPORTED
        # telemetry never carries a time past the grant
        t_max = 0.0
        while (m := conn.recv_match(type="ATTITUDE", blocking=False)) is not None:
            t_max = max(t_max, m.time_boot_ms * 1e-3)
        assert t_max <= float(rb[2]) + 1e-3
        # B grants 20 more: both grants end at +40, both hear DONE
        b.send("STEP 20")
        rb2 = b.reply(10)
        assert rb2 is not None and rb2[:2] == ["DONE", str(step0 + 40)]
        ra2 = a.reply(10)
        assert ra2 is not None and ra2[:2] == ["DONE", str(step0 + 40)]
        # B detaches: A alone paces the sim
        b.send("DETACH")
        assert b.reply(10) == ["DETACHED"]
        a.send("STEP 8")
        ra3 = a.reply(10)
        assert ra3 is not None and ra3[:2] == ["DONE", str(step0 + 48)]
    finally:
        for c in (a, b):
            c.close()
        if conn is not None:
            conn.close()
        out = stop_sitl(proc)
        assert proc.returncode == 0, out


WAIT_OFFSET = 6510


def test_wait_attach_holds_at_step_0_and_requested_streams_follow_the_grant(tmp_path: Path) -> None:
    """--wait-attach: no step before the first ATTACH (heartbeats only come from steps), a repeated
    ATTACH keeps the grant, and a 10 Hz stream asked with SET_MESSAGE_INTERVAL carries the time of
    every DONE when 0.1 s is granted at a time (what swarm fly's lockstep loop relies on)."""
    from autopilot.sitl import LockstepClient

    proc = start_sitl(open_scenario(tmp_path / "open.toml"), 1, WAIT_OFFSET, "--lockstep", "--wait-attach")
    client = LockstepClient(4560 + WAIT_OFFSET)
    conn = None
    try:
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14540 + WAIT_OFFSET}", source_system=245)
        assert conn.wait_heartbeat(timeout=3) is None, "the SITL stepped before any client attached"
        assert client.attach(30.0, lambda: proc.poll() is None)
        assert (client.step, client.time_s, client.control_hz) == (0, 0.0, 40.0)
        assert client.attach(5.0) and client.step == 0  # answered again, nothing granted meanwhile
        client.grant(4)
        assert client.wait_done(10.0) and client.step == 4 and client.time_s == pytest.approx(0.1)
        assert conn.wait_heartbeat(timeout=5) is not None  # the vehicle's link came up with the steps
        conn.mav.command_long_send(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_ATTITUDE,
                                   100_000, 0, 0, 0, 0, 0)  # fmt: skip
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        done_ms, att_ms = [], set()
        for _ in range(12):
            client.grant(4)
            assert client.wait_done(10.0)
            done_ms.append(round(client.time_s * 1000))
            while (m := conn.recv_match(type="ATTITUDE", blocking=False)) is not None:
                att_ms.add(m.time_boot_ms)
        # time_boot_ms truncates to whole ms: a reading at t is t or t - 1 ms
        missing = [t for t in done_ms if t not in att_ms and t - 1 not in att_ms]
        assert not missing, (missing, sorted(att_ms))
        assert client.detach()
    finally:
        client.close()
        if conn is not None:
            conn.close()
        out = stop_sitl(proc)
        assert proc.returncode == 0, out
