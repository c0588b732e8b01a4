"""Real clients against the SITL: the MAVSDK 4.x examples (mission + RTL on 3 vehicles, Offboard attitude
turn) and MAVProxy (from PyPI) switching a vehicle's mode non-interactively."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from autopilot.testing import ROOT, open_scenario, start_sitl, stop_sitl  # noqa: E402

pytestmark = pytest.mark.slow
MISSION_OFFSET = 6000  # each test its own ports: API 14540+K+i, GCS 14550+K, lockstep 4560+K
OFFBOARD_OFFSET = 6100
MAVPROXY_OFFSET = 6200
GRPC_OFFSET = 6700
GRPC_SCENARIOS = ["takeoff_land", "mission", "offboard_position", "orbit", "geofence"]
EXAMPLES = ROOT / "examples"


def _run_example(script: str, args: list[str], timeout_s: float) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run(
        [sys.executable, str(EXAMPLES / script), *args], cwd=ROOT, env=env, capture_output=True, text=True,
        timeout=timeout_s,
    )  # fmt: skip


def _client_lines(r: subprocess.CompletedProcess[str]) -> str:
    # MAVSDK's own log goes to stdout too: keep the example's lines for the failure message
    return "\n".join(line for line in (r.stdout + r.stderr).splitlines() if "|Debug" not in line)


def test_mavsdk_mission_and_rtl_on_three_vehicles(tmp_path: Path) -> None:
    pytest.importorskip("mavsdk")
    speedup = "6"
    proc = start_sitl(open_scenario(tmp_path / "open.toml"), 3, MISSION_OFFSET, "--speedup", speedup)
    try:
        r = _run_example("mavsdk_mission.py", ["--count", "3", "--port-offset", str(MISSION_OFFSET),
                                               "--speedup", speedup], timeout_s=300)  # fmt: skip
    finally:
        sitl_out = stop_sitl(proc)
    out = _client_lines(r)
    assert r.returncode == 0, f"{out}\n--- sitl ---\n{sitl_out[-3000:]}"
    assert "all vehicles passed" in out
    for n in (1, 2, 3):
        assert f"uav{n}: loitered a full turn around home after RTL" in out
    # every vehicle sends MISSION_ITEM_REACHED 3 once; on a starved machine MAVSDK may miss one
    # datagram (then its mission progress still completes, from MISSION_CURRENT): most must be seen
    assert sum(f"uav{n}: MISSION_ITEM_REACHED 3" in out for n in (1, 2, 3)) >= 2, out


def test_mavsdk_offboard_attitude_coordinated_turn(tmp_path: Path) -> None:
    pytest.importorskip("mavsdk")
    # MAVSDK streams setpoints at 20 Hz wall: 0.1 s simulated apart at 2x, so the 0.5 s setpoint-loss
    # failsafe needs a 250 ms stall of MAVSDK's sender to trip (a loaded CI machine has them at 4x)
    speedup = "2"
    proc = start_sitl(open_scenario(tmp_path / "open.toml"), 1, OFFBOARD_OFFSET, "--speedup", speedup)
    try:
        r = _run_example("mavsdk_offboard.py", ["--port-offset", str(OFFBOARD_OFFSET), "--speedup", speedup],
                         timeout_s=200)  # fmt: skip
    finally:
        sitl_out = stop_sitl(proc)
    out = _client_lines(r)
    assert r.returncode == 0, f"{out}\n--- sitl ---\n{sitl_out[-3000:]}"
    assert "coordinated turn: OK" in out


def test_mavproxy_switches_mode_non_interactively(tmp_path: Path) -> None:
    mavproxy = Path(sys.executable).with_name("mavproxy.py")
    if not mavproxy.exists():
        pytest.skip("MAVProxy is not installed")
    proc = start_sitl(open_scenario(tmp_path / "open.toml"), 2, MAVPROXY_OFFSET, "--speedup", "4")
    conn = mp = None
    try:
        # the check: vehicle 2's HEARTBEAT on its API link (MAVProxy holds the GCS port)
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14541 + MAVPROXY_OFFSET}", source_system=245)
        assert conn.wait_heartbeat(timeout=30) is not None
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(EXAMPLES), str(ROOT)]))
        mp = subprocess.Popen(
            [sys.executable, str(mavproxy), f"--master=udpin:127.0.0.1:{14550 + MAVPROXY_OFFSET}",
             "--target-system=2", "--non-interactive", "--no-state", "--default-modules=",
             "--cmd=module load mavproxy_px4mode; px4mode STABILIZED"],
            cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        mode = None
        end = time.monotonic() + 60
        while time.monotonic() < end and mode != "STABILIZED":
            hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
            if hb is not None and hb.get_srcSystem() == 2:
                mode = mavutil.mode_string_v10(hb)
        time.sleep(2.0)  # MAVProxy confirms on the next heartbeat it hears
        mp.terminate()
        mp_out = mp.communicate(timeout=20)[0]
        assert mode == "STABILIZED", mp_out
        assert "px4mode: vehicle 2 in STABILIZED" in mp_out
        assert "DO_SET_MODE: ACCEPTED" in mp_out
    finally:
        if mp is not None and mp.poll() is None:
            mp.kill()
            mp.wait()
        if conn is not None:
            conn.close()
        stop_sitl(proc)


def test_mavsdk_grpc_scenarios_each_on_its_own_vehicle(tmp_path: Path) -> None:
    """MAVSDK-Python's gRPC API (mavsdk-grpc, its bundled mavsdk_server): examples/mavsdk_grpc_px4.py's
    five upstream-style scenarios at once, vehicle i for scenario i of one SITL: takeoff + land to the
    auto-disarm, a mission with MAVSDK's default acceptance radius flown to 4/4 and HOLD in the air,
    offboard position reached, orbit circled, geofence + rally uploaded/downloaded and a breach ->
    RETURN_TO_LAUNCH to the rally point. The scripts' deadlines are simulated seconds."""
    pytest.importorskip("mavsdk_grpc")
    speedup = "3"  # offboard: MAVSDK's 20 Hz stream is 0.15 s simulated apart (COM_OF_LOSS_T 0.5 s)
    proc = start_sitl(None, len(GRPC_SCENARIOS), GRPC_OFFSET, "--speedup", speedup)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    runs = []
    try:
        for i, name in enumerate(GRPC_SCENARIOS):
            runs.append(subprocess.Popen(
                [sys.executable, str(EXAMPLES / "mavsdk_grpc_px4.py"), "--scenario", name, "--vehicle", str(i),
                 "--port-offset", str(GRPC_OFFSET), "--speedup", speedup],
                cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            ))  # fmt: skip
        outs = [r.communicate(timeout=500)[0] for r in runs]
    finally:
        for r in runs:
            if r.poll() is None:
                r.kill()
                r.wait()
        sitl_out = stop_sitl(proc)
    for name, r, out in zip(GRPC_SCENARIOS, runs, outs, strict=True):
        lines = "\n".join(line for line in out.splitlines() if "|Debug" not in line and "|Info" not in line)
        assert r.returncode == 0 and f"{name}: OK" in out, f"{lines[-3000:]}\n--- sitl ---\n{sitl_out[-2000:]}"


WPL = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t47.397742\t8.545594\t528.0\t1
1\t0\t3\t16\t0\t0\t0\t0\t47.400442\t8.545594\t40.0\t1
2\t0\t3\t16\t0\t0\t0\t0\t47.400442\t8.549594\t40.0\t1
3\t0\t3\t20\t0\t0\t0\t0\t0\t0\t0\t1
"""


def test_mavproxy_param_download_wp_load_and_takeoff(tmp_path: Path) -> None:
    """MAVProxy driven on its command line (stdin), in the empty world: the parameter download
    completes, `wp load` of a QGC WPL 110 file uploads 4 items (MISSION_ACK ACCEPTED, `wp list` reads
    them back), `arm throttle` and `takeoff 528` (home 488 m + 40, MAVProxy's altitude is AMSL as on
    PX4) are ACCEPTED and the vehicle climbs out (its STATUSTEXT "Takeoff finished" reaches MAVProxy)."""
    import queue
    import threading

    from autopilot.params import load_param_defs

    mavproxy = Path(sys.executable).with_name("mavproxy.py")
    if not mavproxy.exists():
        pytest.skip("MAVProxy is not installed")
    (tmp_path / "square.txt").write_text(WPL)
    proc = start_sitl(None, 1, MAVPROXY_OFFSET + 50, "--speedup", "2")
    mp = subprocess.Popen(
        [sys.executable, str(mavproxy), f"--master=udpin:127.0.0.1:{14550 + MAVPROXY_OFFSET + 50}",
         "--target-system=1", "--no-state", "--default-modules=wp,param,cmdlong,arm"],
        cwd=tmp_path, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    lines: queue.Queue[str] = queue.Queue()
    seen: list[str] = []
    assert mp.stdout is not None and mp.stdin is not None
    threading.Thread(target=lambda: [lines.put(x.rstrip()) for x in mp.stdout], daemon=True).start()  # type: ignore[union-attr]

    def expect(text: str, wall_s: float = 60.0) -> None:
        end = time.monotonic() + wall_s
        while not any(text in x for x in seen):
            assert time.monotonic() < end, f"MAVProxy never printed {text!r}:\n" + "\n".join(seen[-40:])
            with contextlib.suppress(queue.Empty):
                seen.append(lines.get(timeout=1.0))

    def send(cmd: str) -> None:
        mp.stdin.write(cmd + "\n")  # type: ignore[union-attr]
        mp.stdin.flush()  # type: ignore[union-attr]

    try:
        expect(f"Received {len(load_param_defs())} parameters", 90.0)
        send(f"wp load {tmp_path / 'square.txt'}")
        expect("Sent all 4 waypoints")
        expect("TYPE_MISSION: ACCEPTED")
        send("wp list")
        expect("20 3 0.0000000000 0.0000000000")  # the RTL item read back
        send("arm throttle")
        expect("Armed")
        send("takeoff 528")
        expect("NAV_TAKEOFF: ACCEPTED")
        expect("Takeoff finished", 120.0)
    finally:
        mp.kill()
        mp.wait()
        stop_sitl(proc)
    assert not [x for x in seen if "Collision" in x], seen
