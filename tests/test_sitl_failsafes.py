"""Offboard (SET_ATTITUDE_TARGET: quaternion + thrust, body rates), the offboard setpoint-loss failsafe,
the GCS link-loss failsafe (configurable action) and AUTO.LAND to touchdown, with pymavlink clients."""

from __future__ import annotations

import math
import os
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from autopilot.ekf import quat_from_euler  # noqa: E402
from autopilot.testing import open_scenario, start_sitl, stop_sitl  # noqa: E402

pytestmark = pytest.mark.slow
OFFSET = 6300  # API 20840.., GCS local 24870.., GCS remote 20850
M = mavutil.mavlink
SPEEDUP = 2.0
"""Low enough that a stall of the test process (a loaded machine) does not trip the 0.5 s offboard failsafe."""
SETPOINT_PERIOD_S = 0.02
"""Wall seconds between setpoints: 0.04 s simulated at SPEEDUP, far inside COM_OF_LOSS_T (0.5 s)."""


@dataclass
class Vehicle:
    """A pymavlink connection to one vehicle's API link."""

    sysid: int
    conn: Any
    texts: list[str] = field(default_factory=list)
    attitude: list[tuple[float, float]] = field(default_factory=list)
    """(time_s, roll_rad) of every ATTITUDE seen."""
    acks: dict[int, int] = field(default_factory=dict)
    """The latest COMMAND_ACK result per command."""
    last_mode: str = ""
    """The mode of the latest HEARTBEAT."""
    throttle_pct: int = -1
    """The latest VFR_HUD throttle."""

    def recv(self, kind: str | list[str], timeout: float = 5.0, cond: Callable[[Any], bool] | None = None) -> Any:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.conn.recv_match(blocking=True, timeout=0.1)
            if m is None or m.get_srcSystem() != self.sysid:
                continue
            self._note(m)
            if m.get_type() in ([kind] if isinstance(kind, str) else kind) and (cond is None or cond(m)):
                return m
        return None

    def _note(self, m: Any) -> None:
        t = m.get_type()
        if t == "STATUSTEXT":
            self.texts.append(str(m.text))
        elif t == "ATTITUDE":
            self.attitude.append((m.time_boot_ms * 1e-3, float(m.roll)))
        elif t == "COMMAND_ACK":
            self.acks[int(m.command)] = int(m.result)
        elif t == "HEARTBEAT":
            self.last_mode = str(mavutil.mode_string_v10(m))
        elif t == "VFR_HUD":
            self.throttle_pct = int(m.throttle)

    def drain(self) -> None:
        while (m := self.conn.recv_match(blocking=False)) is not None:
            if m.get_srcSystem() == self.sysid:
                self._note(m)

    def command(self, cmd: int, *params: float, timeout: float = 10.0) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        end = time.monotonic() + timeout
        while time.monotonic() < end:  # retry like a real client: a datagram may be lost
            self.conn.mav.command_long_send(self.sysid, 1, cmd, 0, *p)
            ack = self.recv("COMMAND_ACK", 2.0, cond=lambda m: m.command == cmd)
            if ack is not None:
                return int(ack.result)
        raise AssertionError(f"no COMMAND_ACK for {cmd}")

    def mode(self, timeout: float = 5.0) -> str:
        hb = self.recv("HEARTBEAT", timeout)
        assert hb is not None, "no heartbeat"
        return str(mavutil.mode_string_v10(hb))

    def wait_mode(self, name: str, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            hb = self.recv("HEARTBEAT", 2.0)
            if hb is not None and mavutil.mode_string_v10(hb) == name:
                return True
        return False

    def set_param(self, name: str, value: float, int32: bool = False) -> None:
        wire = struct.unpack("<f", struct.pack("<i", int(value)))[0] if int32 else value
        ptype = M.MAV_PARAM_TYPE_INT32 if int32 else M.MAV_PARAM_TYPE_REAL32
        for _ in range(5):
            self.conn.mav.param_set_send(self.sysid, 1, name.encode(), wire, ptype)
            pv = self.recv("PARAM_VALUE", 2.0, cond=lambda m: m.param_id == name)
            if pv is not None:
                assert pv.param_value == pytest.approx(wire), f"{name} not set"
                return
        raise AssertionError(f"no PARAM_VALUE for {name}")

    def take_off(self) -> None:
        assert self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        nan = math.nan
        assert self.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, nan) == M.MAV_RESULT_ACCEPTED
        assert self.wait_mode("LOITER", 90), "takeoff did not end in AUTO.LOITER"


@pytest.fixture(scope="module")
def vehicles(tmp_path_factory: pytest.TempPathFactory) -> Iterator[list[Vehicle]]:
    scn = open_scenario(tmp_path_factory.mktemp("sitl") / "open.toml")
    proc = start_sitl(scn, 2, OFFSET, "--speedup", f"{SPEEDUP:g}")
    conns: list[Any] = []
    try:
        out = []
        for i in range(2):
            c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14540 + OFFSET + i}", source_system=245)
            conns.append(c)
            assert c.wait_heartbeat(timeout=30) is not None, "no heartbeat from the SITL"
            out.append(Vehicle(i + 1, c))
        yield out
    finally:
        for c in conns:
            c.close()
        stop_sitl(proc)


def _attitude_target(v: Vehicle, roll_deg: float | None, rates_rad_s: tuple[float, float, float] | None,
                     thrust: float) -> None:  # fmt: skip
    if roll_deg is not None:
        q = [float(x) for x in quat_from_euler(math.radians(roll_deg), math.radians(3.0), 0.0)]
        mask = (M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                | M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)  # fmt: skip
        rates = (0.0, 0.0, 0.0)
    else:
        assert rates_rad_s is not None
        q, mask, rates = [1.0, 0.0, 0.0, 0.0], M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE, rates_rad_s
    v.conn.mav.set_attitude_target_send(0, v.sysid, 1, mask, q, *rates, thrust)


def _stream(v: Vehicle, sim_s: float, send: Callable[[], None], on_start: Callable[[], None] | None = None) -> float:
    """Send setpoints every SETPOINT_PERIOD_S until sim_s of simulation time passed; returns the sim time."""
    v.drain()
    send()
    v.recv("ATTITUDE", 2.0)
    t0 = v.attitude[-1][0]
    if on_start is not None:
        on_start()
    end_wall = time.monotonic() + 10 * sim_s / SPEEDUP + 10
    while v.attitude[-1][0] - t0 < sim_s:
        assert time.monotonic() < end_wall, "the simulation does not advance"
        send()
        time.sleep(SETPOINT_PERIOD_S)
        v.drain()
    return v.attitude[-1][0]


def test_offboard_attitude_and_rates_then_setpoint_loss(vehicles: list[Vehicle]) -> None:
    v = vehicles[0]
    v.take_off()
    # OFFBOARD without setpoints is refused
    assert v.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_TEMPORARILY_REJECTED
    # quaternion + thrust: a 20 deg left bank at 55 % throttle (every check below reads what the
    # stream loop collected: blocking on a reply would stop the setpoints and trip the failsafe)
    v.acks.pop(M.MAV_CMD_DO_SET_MODE, None)

    def engage() -> None:
        v.conn.mav.command_long_send(v.sysid, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)

    t_end = _stream(v, 5.0, lambda: _attitude_target(v, -20.0, None, 0.55), on_start=engage)
    assert v.acks.get(M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED
    assert v.last_mode == "OFFBOARD"
    late = [math.degrees(r) for t, r in v.attitude if t > t_end - 1.5]
    assert sum(late) / len(late) == pytest.approx(-20.0, abs=4.0)
    assert v.throttle_pct == 55
    # body rates: roll right at 0.25 rad/s (14 deg/s) for 1.5 s from the left bank
    roll0 = v.attitude[-1][1]
    t_end = _stream(v, 1.5, lambda: _attitude_target(v, None, (0.25, 0.0, 0.0), 0.55))
    gained = math.degrees(v.attitude[-1][1] - roll0)
    assert 12.0 < gained < 32.0, f"rolled {gained:.1f} deg under a 21 deg roll-rate command"
    assert v.last_mode == "OFFBOARD"
    # setpoints stop: after COM_OF_LOSS_T (0.5 s simulated) the vehicle holds (AUTO.LOITER), with a STATUSTEXT
    t_last = v.attitude[-1][0]
    msg = v.recv("STATUSTEXT", 10.0, cond=lambda m: "offboard lost" in m.text)
    assert msg is not None, v.texts
    assert "AUTO.LOITER" in msg.text
    # the text leaves right after the switch: the newest telemetry time then brackets the switch time
    # (telemetry at 10 Hz and the wall-clock latency of the loop add up to a few tenths of a second)
    dt = v.attitude[-1][0] - t_last
    # 1e-6: the times are whole ms / 1000, so a 0.4 s difference can come out as 0.39999999999999
    assert 0.4 - 1e-6 <= dt <= 1.5, f"failsafe {dt:.2f} s after the last setpoint"
    assert v.wait_mode("LOITER", 10)


def test_gcs_link_loss_action_land_to_touchdown(vehicles: list[Vehicle]) -> None:
    v = vehicles[1]
    # configurable action: NAV_DLL_ACT 3 = land, after COM_DL_LOSS_T = 2 s without a GCS heartbeat
    v.set_param("NAV_DLL_ACT", 3, int32=True)
    v.set_param("COM_DL_LOSS_T", 2.0)
    v.set_param("FW_LND_ANG", 8.0)  # a steeper glide: a shorter test
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs_port = 18570 + OFFSET + 1  # vehicle 2's GCS link

    class _Sink:
        def write(self, b: bytes) -> None:
            gcs.sendto(bytes(b), ("127.0.0.1", gcs_port))

    gmav = M.MAVLink(_Sink(), srcSystem=255, srcComponent=190)

    stop = threading.Event()

    def gcs_heartbeats() -> None:  # 10 Hz wall: 0.2 s simulated apart, well inside COM_DL_LOSS_T
        while not stop.wait(0.1):
            gmav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)

    beat = threading.Thread(target=gcs_heartbeats, daemon=True)
    beat.start()
    try:
        v.take_off()
        # a live GCS: no failsafe while heartbeats flow, for 4 s simulated (twice COM_DL_LOSS_T) in the air
        _stream(v, 4.0, lambda: None)
        assert not [t for t in v.texts if "GCS link lost" in t]
        assert v.mode() == "LOITER"
        # the GCS goes silent
        stop.set()
        beat.join()
        msg = v.recv("STATUSTEXT", 15.0, cond=lambda m: "GCS link lost" in m.text)
        assert msg is not None, v.texts
        assert "AUTO.LAND" in msg.text
        assert v.wait_mode("LAND", 10)
        st = v.recv("EXTENDED_SYS_STATE", 5.0)
        assert st is not None and st.landed_state == M.MAV_LANDED_STATE_LANDING
        # AUTO.LAND glides down to touchdown, then the vehicle disarms on the ground (COM_DISARM_LAND, 2 s later)
        st = v.recv("EXTENDED_SYS_STATE", 90.0, cond=lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND)
        assert st is not None, v.texts
        hb = v.recv("HEARTBEAT", 15.0, cond=lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb is not None, v.texts
        assert any("Landing detected" in t for t in v.texts)
        landed_text = "Disarmed by landing"  # in the datagram of the heartbeat, after it
        assert landed_text in v.texts or v.recv("STATUSTEXT", 5.0, cond=lambda m: m.text == landed_text), v.texts
        pos = v.recv("GLOBAL_POSITION_INT", 5.0)
        assert abs(pos.relative_alt) < 5000  # on the ground near home height, mm
    finally:
        stop.set()
        beat.join()
        gcs.close()
