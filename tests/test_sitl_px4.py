"""PX4 SITL parity with a real pymavlink client against `swarm sitl` with no scenario (PX4's empty world
at its default home): identity and home, takeoff altitudes as PX4 v1.15 reads NAV_TAKEOFF, auto-disarm
(COM_DISARM_PRFLT, COM_DISARM_LAND), NAV_LAND on the ground, long STATUSTEXTs in chunks,
PROTOCOL_VERSION, the MAVLink FTP NAK and the parameter names clients touch.

Deadlines that depend on the simulation are counted in simulated time (time_boot_ms), with a wall
clock cap far above what a loaded machine needs."""

from __future__ import annotations

import contextlib
import os
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from autopilot.params import load_param_defs  # noqa: E402
from autopilot.testing import start_sitl, stop_sitl  # noqa: E402

pytestmark = pytest.mark.slow
OFFSET = 8400  # distinct per test file: API 22940+i, GCS 22950, lockstep 12960
M = mavutil.mavlink
SPEEDUP = 4.0
PX4_HOME = (47.397742, 8.545594, 488.0)
"""PX4 SITL's default home: lat, lon (deg), altitude AMSL (m)."""


class Client:
    """A pymavlink client on one vehicle's API link, with the simulated clock it has heard."""

    def __init__(self, sysid: int) -> None:
        self.sysid = sysid
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14540 + OFFSET + sysid - 1}", source_system=245)
        self.sim_s = 0.0
        self.texts: list[str] = []

    def recv(self, kind: str | list[str], sim_s: float = 5.0, cond: Any = None, wall_s: float | None = None) -> Any:
        """The next message of a kind (and cond) within sim_s of simulated time (wall cap: 10 x + 30 s)."""
        start = self.sim_s if self.sim_s > 0.0 else None  # None: no clock heard yet, it starts at the first
        end = time.monotonic() + (wall_s if wall_s is not None else 10.0 * sim_s / SPEEDUP + 30.0)
        while time.monotonic() < end and (start is None or self.sim_s - start <= sim_s):
            m = self.conn.recv_match(blocking=True, timeout=0.2)
            if m is None or m.get_srcSystem() != self.sysid:
                continue
            t = getattr(m, "time_boot_ms", None)
            if t is not None:
                self.sim_s = max(self.sim_s, t / 1000.0)
                start = self.sim_s if start is None else start
            if m.get_type() == "STATUSTEXT":
                self.texts.append(str(m.text))
            kinds = [kind] if isinstance(kind, str) else kind
            if m.get_type() in kinds and (cond is None or cond(m)):
                return m
        return None

    def command(self, cmd: int, *params: float) -> int:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        for _ in range(3):
            self.conn.mav.command_long_send(self.sysid, 1, cmd, 0, *p)
            ack = self.recv("COMMAND_ACK", 3.0, cond=lambda m: m.command == cmd)
            if ack is not None:
                return int(ack.result)
        raise AssertionError(f"no COMMAND_ACK for {cmd}")

    def heartbeat(self) -> Any:
        return self.recv("HEARTBEAT", 3.0)

    def close(self) -> None:
        self.conn.close()


@pytest.fixture(scope="module")
def sitl() -> Iterator[Any]:
    proc = start_sitl(None, 2, OFFSET, "--speedup", f"{SPEEDUP:g}")  # no scenario: the empty world
    try:
        yield proc
    finally:
        out = stop_sitl(proc)
        if proc.returncode not in (0, None):
            print(out)


@pytest.fixture()
def v1(sitl: Any) -> Iterator[Client]:
    c = Client(1)
    try:
        assert c.heartbeat() is not None, "no heartbeat from vehicle 1"
        yield c
    finally:
        c.close()


@pytest.fixture()
def v2(sitl: Any) -> Iterator[Client]:
    c = Client(2)
    try:
        assert c.heartbeat() is not None, "no heartbeat from vehicle 2"
        yield c
    finally:
        c.close()


def test_no_scenario_is_px4s_empty_world_at_its_default_home(v1: Client) -> None:
    home = v1.recv("HOME_POSITION", 5.0)
    assert home is not None
    assert home.latitude == round(PX4_HOME[0] * 1e7) and home.longitude == round(PX4_HOME[1] * 1e7)
    assert home.altitude / 1000.0 == pytest.approx(PX4_HOME[2], abs=0.01)
    pos = v1.recv("GLOBAL_POSITION_INT", 5.0)
    assert abs(pos.lat - home.latitude) < 50 and abs(pos.lon - home.longitude) < 50  # the EKF on the pad: < 0.5 m
    st = v1.recv("EXTENDED_SYS_STATE")
    assert st.landed_state == M.MAV_LANDED_STATE_ON_GROUND


def test_the_empty_world_has_nothing_to_hit() -> None:
    from flightsim.scenario import load_scenario, resolve_obstacles, start_poses
    from swarmcli.sitl_cmd import EMPTY_WORLD

    scn = load_scenario(EMPTY_WORLD)
    assert scn.obstacles == [] and resolve_obstacles(scn) == [] and scn.world.ceiling_m is None
    assert (scn.origin.lat_deg, scn.origin.lon_deg) == PX4_HOME[:2]
    assert scn.origin.alt_m + scn.ground.alt_m + 0.5 == PX4_HOME[2]  # the pad is 0.5 m above the ground
    assert start_poses(scn)[0].pos_ned_m[:2] == [0.0, 0.0]  # UAV 0 exactly at home
    assert scn.wind.turbulence_severity == 0 and scn.wind.mean_ned_m_s == [0.0, 0.0, 0.0]


def test_a_long_statustext_arrives_whole_in_chunks(v2: Client) -> None:
    """The rejection of an out-of-range PARAM_SET is 58 characters: two chunks, one id, nothing cut."""
    v2.conn.mav.param_set_send(2, 1, b"FW_AIRSPD_TRIM", 1e9, M.MAV_PARAM_TYPE_REAL32)
    first = v2.recv("STATUSTEXT", 5.0, cond=lambda m: m.text.startswith("param set rejected"))
    assert first is not None and first.id != 0 and first.chunk_seq == 0 and len(first.text) == 50
    second = v2.recv("STATUSTEXT", 5.0, cond=lambda m: m.id == first.id and m.chunk_seq == 1)
    assert second is not None
    assert first.text + second.text == "param set rejected: FW_AIRSPD_TRIM: 1e+09 outside [14, 30]"


def _v2_frames(data: bytes) -> list[tuple[int, bytes, bytes]]:
    """(msgid, payload, whole frame) of each unsigned MAVLink 2 frame in a datagram."""
    out, k = [], 0
    while k + 12 <= len(data) and data[k] == 0xFD:
        n = data[k + 1]
        f = data[k : k + 12 + n]
        out.append((f[7] | f[8] << 8 | f[9] << 16, f[10 : 10 + n], f))
        k += 12 + n + (13 if data[k + 2] & 1 else 0)
    return out


def test_protocol_version_on_request(sitl: Any) -> None:
    """MAV_CMD_REQUEST_PROTOCOL_VERSION and REQUEST_MESSAGE 300 both: ACCEPTED and a PROTOCOL_VERSION
    (2.0, accepting 1.0..2.0). pymavlink 2.4.50 no longer knows message 300, so the frames are read raw:
    id 300 with a valid CRC (extra 217)."""
    from autopilot.telemetry import PROTOCOL_VERSION_CRC_EXTRA
    from autopilot.wire import frame

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 14540 + OFFSET))  # vehicle 1's API remote
    sock.settimeout(0.5)
    mav = M.MAVLink(None, srcSystem=245, srcComponent=190)
    try:
        peer = None
        end = time.monotonic() + 60
        while peer is None and time.monotonic() < end:
            with contextlib.suppress(TimeoutError):
                _, peer = sock.recvfrom(65536)
        assert peer is not None, "nothing from vehicle 1"
        for cmd, p1 in ((M.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1.0),
                        (M.MAV_CMD_REQUEST_MESSAGE, 300.0)):  # fmt: skip
            sock.sendto(M.MAVLink_command_long_message(1, 1, cmd, 0, p1, 0, 0, 0, 0, 0, 0).pack(mav), peer)
            pv = acked = None
            end = time.monotonic() + 30
            while (pv is None or acked is None) and time.monotonic() < end:
                with contextlib.suppress(TimeoutError):
                    data, _ = sock.recvfrom(65536)
                    for msgid, payload, f in _v2_frames(data):
                        if msgid == 300:
                            seq, sysid, compid = f[4], f[5], f[6]
                            assert frame((300, PROTOCOL_VERSION_CRC_EXTRA, payload), seq, sysid, compid) == f
                            pv = struct.unpack("<HHH", payload.ljust(22, b"\0")[:6])
                        elif msgid == M.MAVLINK_MSG_ID_COMMAND_ACK:
                            ack = M.MAVLink(None).parse_char(f)
                            if ack.command == cmd:
                                acked = ack.result
            assert acked == M.MAV_RESULT_ACCEPTED and pv == (200, 100, 200), (cmd, acked, pv)
    finally:
        sock.close()


def test_mavproxy_parameter_download_falls_back_from_ftp_at_once(sitl: Any, tmp_path: Path) -> None:
    """MAVProxy tries MAVLink FTP (@PARAM/param.pck) first: one NAK ("ftp open failed", no FTP retry),
    then PARAM_REQUEST_LIST, and the whole list arrives (before: ~10 s of FTP retries, then the list)."""
    mavproxy = Path(sys.executable).with_name("mavproxy.py")
    if not mavproxy.exists():
        pytest.skip("MAVProxy is not installed")
    n = len(load_param_defs())
    mp = subprocess.Popen(
        [sys.executable, str(mavproxy), f"--master=udpin:127.0.0.1:{14550 + OFFSET}", "--target-system=1",
         "--non-interactive", "--no-state", "--default-modules=ftp,param", "--cmd=ftp set debug 1"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    lines: list[str] = []
    try:
        assert mp.stdout is not None
        end = time.monotonic() + 90
        while time.monotonic() < end:
            line = mp.stdout.readline()
            if not line:
                break
            lines.append(line.rstrip())
            if "Received" in line and "parameters" in line:
                break
    finally:
        mp.kill()
        mp.wait()
    out = "\n".join(lines)
    assert f"Received {n} parameters" in out, out
    assert "ftp open failed" in out and "FTP: retry request" not in out and "timed out" not in out, out
    assert out.index("ftp open failed") < out.index(f"Received {n} parameters")


def _mode(m: Any) -> str:
    return str(mavutil.mode_string_v10(m))


def test_mavproxy_takeoff_40_is_40_m_amsl_as_on_px4(v1: Client) -> None:
    """MAVProxy's `takeoff 40` sends COMMAND_LONG NAV_TAKEOFF with params 1-6 = 0 and param7 = 40
    (MAVProxy/modules/mavproxy_cmdlong.py): PX4 reads 40 m AMSL, below home (488 m), and raises it to
    its minimum, MIS_TAKEOFF_ALT above home ("Using minimum takeoff altitude"): the vehicle climbs out
    to that height and loiters there, in the empty world, without touching anything."""
    # MAVProxy (an earlier test) sent GCS heartbeats and went silent: no GCS-loss RTL in this flight
    v1.conn.mav.param_set_send(1, 1, b"NAV_DLL_ACT", struct.unpack("<f", struct.pack("<i", 0))[0],
                               M.MAV_PARAM_TYPE_INT32)  # fmt: skip
    assert v1.recv("PARAM_VALUE", 5.0, cond=lambda m: m.param_id == "NAV_DLL_ACT") is not None
    v1.conn.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
    mis_takeoff_alt_m = v1.recv("PARAM_VALUE", 5.0, cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT").param_value
    assert v1.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert v1.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 40.0) == M.MAV_RESULT_ACCEPTED
    want = f"Using minimum takeoff altitude: {mis_takeoff_alt_m:.2f} m"
    assert v1.recv("STATUSTEXT", 5.0, cond=lambda m: m.text == want) is not None
    hb = v1.recv("HEARTBEAT", 90.0, cond=lambda m: _mode(m) == "LOITER" and "Takeoff finished" in v1.texts)
    assert hb is not None and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, v1.texts
    heights = []
    t_end = v1.sim_s + 20.0
    while v1.sim_s < t_end:
        pos = v1.recv("GLOBAL_POSITION_INT", 5.0)
        assert pos is not None
        heights.append(pos.relative_alt / 1000.0)
    # loitering at MIS_TAKEOFF_ALT (the takeoff ends within 3 m of it; TECS holds it within a few m)
    assert min(heights) > mis_takeoff_alt_m - 10.0 and max(heights) < mis_takeoff_alt_m + 10.0, heights
    assert not [t for t in v1.texts if "Collision" in t], v1.texts
    st = v1.recv("EXTENDED_SYS_STATE", 5.0)
    assert st.landed_state == M.MAV_LANDED_STATE_IN_AIR


def test_auto_disarm_after_com_disarm_prflt_in_simulated_time(v2: Client) -> None:
    """Armed on the pad without a takeoff: disarmed COM_DISARM_PRFLT (set to 3 s) of simulated time after
    arming, with PX4's text; the vehicle stays where it is."""
    v2.conn.mav.param_set_send(2, 1, b"COM_DISARM_PRFLT", 3.0, M.MAV_PARAM_TYPE_REAL32)
    pv = v2.recv("PARAM_VALUE", 5.0, cond=lambda m: m.param_id == "COM_DISARM_PRFLT")
    assert pv is not None and pv.param_value == pytest.approx(3.0)
    assert v2.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    armed_s = v2.sim_s
    hb = v2.recv("HEARTBEAT", 10.0, cond=lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None
    assert 2.5 <= v2.sim_s - armed_s <= 4.5  # the heartbeat at once on the change, timed by the streams around it
    assert v2.recv("STATUSTEXT", 3.0, cond=lambda m: m.text == "Disarmed by auto preflight disarming") or (
        "Disarmed by auto preflight disarming" in v2.texts
    )
    # NAV_LAND on the ground: accepted as PX4 does (AUTO.LAND, nothing moves)
    assert v2.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    assert v2.recv("HEARTBEAT", 3.0, cond=lambda m: _mode(m) == "LAND") is not None
    assert v2.recv("EXTENDED_SYS_STATE", 3.0).landed_state == M.MAV_LANDED_STATE_ON_GROUND


TLOG_OFFSET = 8420


def test_tlog_durations_are_simulated_time_at_speedup_2(tmp_path: Path) -> None:
    """The ground station's tlog of a `swarm sitl --speedup 2` run (vehicle in LOITER, 20 s simulated in
    MANUAL, then LOITER again): pymavlink's mavflightmodes.py and mavlogdump.py see 20 s of MANUAL and
    the simulated span, not the ~10 s of wall time. The switches are timed on the vehicle's clock."""
    from ground_station.link import GcsLink
    from ground_station.tlog import TlogWriter

    path = tmp_path / "flight.tlog"
    proc = start_sitl(None, 1, TLOG_OFFSET, "--speedup", "2")
    tlog = TlogWriter(path)
    link = GcsLink(TLOG_OFFSET, tlog=tlog)
    switches: list[float] = []
    try:
        plan = [(2.0, 1), (22.0, 4), (25.0, None)]  # (simulated s, PX4 main mode: 1 MANUAL, 4 AUTO(.LOITER))
        end = time.monotonic() + 120
        while plan and time.monotonic() < end:
            link.receive()
            if 1 not in link.addr_of:
                time.sleep(0.01)
                continue
            at, main = plan[0]
            if link.sim_time_s >= at:
                plan.pop(0)
                if main is not None:
                    link.set_mode(1, main, 3 if main == 4 else 0)
                    switches.append(link.sim_time_s)
            link.heartbeat()
            time.sleep(0.02)
        assert not plan, f"the SITL did not reach the plan: {link.sim_time_s:.1f} s simulated"
        wall_s = time.monotonic() - (end - 120)
    finally:
        link.close()
        tlog.close()
        stop_sitl(proc)
    tools = Path(sys.executable).parent
    modes = subprocess.run([sys.executable, str(tools / "mavflightmodes.py"), str(path)],
                           capture_output=True, text=True, timeout=120).stdout  # fmt: skip
    changes = []  # (mode, whole-second stamp) as mavflightmodes prints them
    for line in modes.splitlines():
        if "MAV.flightmode=" in line:
            name = line.split("MAV.flightmode=")[1].split()[0]
            changes.append((name, int(line.split("MAV.timestamp=")[1].split()[0])))
    manual_at = next(t for name, t in changes if name == "MANUAL")
    loiter_at = next(t for name, t in changes if name == "LOITER" and t > manual_at)
    assert abs((loiter_at - manual_at) - (switches[1] - switches[0])) <= 1.0, (switches, modes)
    per_mode = modes.split("Time per mode:")[1]
    manual_line = next(line for line in per_mode.splitlines() if line.startswith("MANUAL"))
    assert manual_line.split()[1] in ("0:00:19", "0:00:20", "0:00:21"), (manual_line, wall_s)
    dump = subprocess.run([sys.executable, str(tools / "mavlogdump.py"), "--types", "HEARTBEAT", "--source-system",
                           "1", str(path)], capture_output=True, text=True, timeout=120).stdout  # fmt: skip
    stamps = [line.split(": HEARTBEAT")[0] for line in dump.splitlines() if ": HEARTBEAT" in line]
    span = _dump_time(stamps[-1]) - _dump_time(stamps[0])
    assert 22.0 <= span <= 27.0, (span, wall_s)  # simulated; ~half of it passed on the wall clock at 2x


def _dump_time(stamp: str) -> float:
    """mavlogdump's 'YYYY-mm-dd HH:MM:SS.ss' as seconds."""
    import datetime

    return datetime.datetime.strptime(stamp.strip(), "%Y-%m-%d %H:%M:%S.%f").timestamp()
