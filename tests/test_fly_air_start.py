"""The air start against a real SITL over UDP: `swarm sitl --air-start` at step 0 (state, pose, MISSION_CURRENT
and mode-change heartbeats answered between steps, POSCTL straight and level), `swarm fly --air-start` (every
episode at its start pose, at once, no takeoff), and the known-answer parity of `--compare-inprocess`."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from autopilot.geo import LocalGeodetic  # noqa: E402
from autopilot.sitl import LockstepClient  # noqa: E402
from autopilot.testing import ROOT, open_scenario, start_sitl, stop_sitl  # noqa: E402
from flightsim.geodesy import GeodeticOrigin  # noqa: E402
from flightsim.scenario import load_scenario, start_poses, to3  # noqa: E402
from tests.test_ground_station_units import write_tiny_policy  # noqa: E402

pytestmark = pytest.mark.slow
M = mavutil.mavlink
SITL_OFFSET = 3700  # distinct per test (API 14540+K+i, GCS 14550+K, lockstep 4560+K)
FLY_OFFSET = 3720
PARITY_OFFSET = 3740
TRAFFIC_OFFSET = 3820  # (3760: tests/test_sitl_units.py)
REACH_TOLERANCE_S = 0.5
"""SITL vs in-process checkpoint reach times on the open course (1 UAV, the linear guidance policy, 60 s:
4 checkpoints). Measured over seeds 7, 1, 3, 4, 5: at most 0.3 s apart (-0.2 .. +0.3 s: the EKF estimate
and the PX4-style attitude / TECS loops at 40 Hz against truth and the 120 Hz AttitudeSpeedHold); the
GS and the in-process env both sample at 0.1 s. 0.5 s = 5 decision periods. It fails for what broke
parity before: a ground start (tens of seconds), an OFFBOARD speed loop that fought commanded climbs
(checkpoint 1 at 29.8 s instead of 25.3 s)."""


def _fly(scn: Path, pol: Path, out: Path, offset: int, *extra: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "swarmcli", "fly", str(scn), "--policy", str(pol), "--speedup", "8",
           "--port-offset", str(offset), "--out", str(out), "--wall-limit", "120", "--quiet", *extra]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env, timeout=240)


def _recv(conn: Any, kind: str, timeout_s: float, cond: Callable[[Any], bool] | None = None) -> Any:
    end = time.monotonic() + timeout_s
    while (left := end - time.monotonic()) > 0:
        m = conn.recv_match(type=kind, blocking=True, timeout=left)
        if m is not None and (cond is None or cond(m)):
            return m
    return None


def _tlog(path: Path) -> list[Any]:
    conn = mavutil.mavlink_connection(str(path))
    out = []
    while (m := conn.recv_match()) is not None:
        out.append(m)
    return out


def test_sitl_air_start_at_step_0_answers_between_steps_and_holds_course(tmp_path: Path) -> None:
    """`swarm sitl --air-start --lockstep --wait-attach`: at the attach, before any step, both vehicles show
    themselves armed, in the air, in POSCTL at their start poses; a mission upload and MISSION_SET_CURRENT
    are answered with MISSION_CURRENT, and DO_SET_MODE with a heartbeat of the new mode, still at step 0;
    granted 10 s, POSCTL flies straight and level on the start heading."""
    scn_path = open_scenario(tmp_path / "open.toml")
    scn = load_scenario(scn_path)
    poses = start_poses(scn)[:2]
    proc = start_sitl(scn_path, 2, SITL_OFFSET, "--lockstep", "--wait-attach", "--air-start")
    api = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14540 + SITL_OFFSET}", source_system=245)
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14550 + SITL_OFFSET}", source_system=246)
    client = LockstepClient(4560 + SITL_OFFSET)
    try:
        assert client.attach(30.0, lambda: proc.poll() is None) and client.step == 0
        # the announce on the GCS link: every vehicle's state and pose at time 0
        seen: dict[tuple[int, str], Any] = {}
        end = time.monotonic() + 10
        want = {(s, k) for s in (1, 2) for k in ("HEARTBEAT", "EXTENDED_SYS_STATE", "LOCAL_POSITION_NED", "VFR_HUD")}
        while not want <= set(seen) and time.monotonic() < end:
            m = gcs.recv_match(blocking=True, timeout=0.5)
            if m is not None:
                seen.setdefault((m.get_srcSystem(), m.get_type()), m)
        assert want <= set(seen), sorted(want - set(seen))
        for i, pose in enumerate(poses):
            hb = seen[(i + 1, "HEARTBEAT")]
            assert mavutil.mode_string_v10(hb) == "POSCTL" and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
            assert seen[(i + 1, "EXTENDED_SYS_STATE")].landed_state == M.MAV_LANDED_STATE_IN_AIR
            lp = seen[(i + 1, "LOCAL_POSITION_NED")]
            assert lp.time_boot_ms == 0
            assert np.allclose([lp.x, lp.y, lp.z], to3(pose.pos_ned_m), atol=0.01)
            hdg = math.radians(pose.heading_deg)
            assert np.allclose([lp.vx, lp.vy], scn.fleet.airspeed_m_s * np.array([math.cos(hdg), math.sin(hdg)]),
                               atol=0.05)  # fmt: skip
            assert seen[(i + 1, "VFR_HUD")].airspeed == pytest.approx(scn.fleet.airspeed_m_s, abs=0.05)
        # a mission upload to vehicle 1 (its API link), then MISSION_SET_CURRENT 2: answered before any step
        assert _recv(api, "HEARTBEAT", 10) is not None  # the API link's announce: the SITL's address
        o = scn.origin
        geo = LocalGeodetic(GeodeticOrigin(o.lat_deg, o.lon_deg, o.alt_m))
        api.mav.mission_count_send(1, 1, 3, M.MAV_MISSION_TYPE_MISSION)
        for seq in range(3):
            req = _recv(api, "MISSION_REQUEST_INT", 5, lambda m, s=seq: m.seq == s)
            assert req is not None, f"no MISSION_REQUEST_INT {seq}"
            lat, lon, alt = geo.ned_to_lla(np.array([300.0 * (seq + 1), -75.0, -100.0]))
            api.mav.mission_item_int_send(1, 1, seq, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 40,
                                          0, math.nan, int(lat * 1e7), int(lon * 1e7), alt,
                                          M.MAV_MISSION_TYPE_MISSION)  # fmt: skip
        ack = _recv(api, "MISSION_ACK", 5)
        assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
        api.mav.mission_set_current_send(1, 1, 2)
        cur = _recv(api, "MISSION_CURRENT", 5, lambda m: m.seq == 2)
        assert cur is not None and cur.total == 3, "no MISSION_CURRENT 2 at once on the API link"
        assert _recv(gcs, "MISSION_CURRENT", 5, lambda m: m.get_srcSystem() == 1 and m.seq == 2) is not None
        # a mode change: its heartbeat at once (vehicle 1 to AUTO.LOITER)
        api.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3,
                                  0, 0, 0, 0)  # fmt: skip
        hb = _recv(api, "HEARTBEAT", 5, lambda m: mavutil.mode_string_v10(m) == "LOITER")
        assert hb is not None, "no heartbeat of the new mode before the first step"
        assert not client.poll_done() and client.step == 0  # all of it at step 0: nothing was granted
        # 10 s granted: vehicle 2 in POSCTL holds its start course and height
        client.grant(400)
        assert client.wait_done(60.0) and client.time_s == pytest.approx(10.0)
        last = None
        while (m := gcs.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=1.0)) is not None:
            if m.get_srcSystem() == 2:
                last = m
        assert last is not None and last.time_boot_ms >= 9000  # the GCS link's 1 Hz stream, phase by vehicle
        p0 = to3(poses[1].pos_ned_m)
        t_s = last.time_boot_ms / 1000.0
        assert last.x - p0[0] == pytest.approx(t_s * scn.fleet.airspeed_m_s, abs=15.0)  # heading north
        assert abs(last.y - p0[1]) < 3.0 and abs(last.z - p0[2]) < 3.0, (last, p0)
        assert client.detach()
    finally:
        client.close()
        api.close()
        gcs.close()
        out = stop_sitl(proc)
        assert proc.returncode == 0, out


def test_fly_air_start_begins_every_episode_at_its_start_pose_at_once(tmp_path: Path) -> None:
    """`swarm fly --air-start`, 2 UAVs: the first trajectory sample of each is its scenario start pose (within
    a metre), every episode starts at the same time (0), and the ground station sends no arm or takeoff."""
    scn_path = open_scenario(tmp_path / "open.toml")
    pol = write_tiny_policy(tmp_path / "guidance.onnx")
    out = tmp_path / "air"
    r = _fly(scn_path, pol, out, FLY_OFFSET, "--count", "2", "--max-time", "20", "--air-start")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    doc = json.loads((out / "metrics.json").read_text())
    run = doc["mavlink"]["run"]
    assert run["start"] == "air" and run["lockstep"]["preflight"] == "all", run
    starts = [float(e.split("t=")[1].split(" s")[0]) for e in doc["mavlink"]["events"] if "OFFBOARD at" in e]
    assert starts == [0.0, 0.0], doc["mavlink"]["events"]
    arrays = np.load(out / "trajectories.npz")
    assert float(arrays["ep0_time_s"][0]) == 0.0
    first = np.asarray(arrays["ep0_pos_m"][0], dtype=float)  # (N, 3): every UAV's first sample
    poses = np.array([to3(p.pos_ned_m) for p in start_poses(load_scenario(scn_path))[:2]])
    assert np.linalg.norm(first - poses, axis=1).max() < 1.0, (first, poses)
    uavs = doc["mavlink"]["episodes"][0]["metrics"]["uavs"]
    assert [u["outcome"] for u in uavs] == ["timeout", "timeout"]
    assert all(u["duration_s"] == pytest.approx(20.0, abs=0.05) for u in uavs)
    tlog = _tlog(out / "flight.tlog")
    sent = [m.command for m in tlog if m.get_type() == "COMMAND_LONG" and m.get_srcSystem() == 255]
    assert M.MAV_CMD_NAV_TAKEOFF not in sent and M.MAV_CMD_COMPONENT_ARM_DISARM not in sent, sent
    assert "Air start" in (out / "report.md").read_text()


def test_compare_inprocess_air_start_checkpoint_times_match_inprocess(tmp_path: Path) -> None:
    """Known answer: `--compare-inprocess` (an air start by default) on the open course with the linear
    guidance policy; the SITL reaches the same checkpoints within REACH_TOLERANCE_S of the in-process
    evaluation, and every MISSION_SET_CURRENT is answered (MISSION_CURRENT) in the step of the reach."""
    scn_path = open_scenario(tmp_path / "open.toml")
    pol = write_tiny_policy(tmp_path / "guidance.onnx")
    out = tmp_path / "parity"
    # --param reaches the SITL's command line (the airframe's own value, so the flight is the same)
    r = _fly(scn_path, pol, out, PARITY_OFFSET, "--count", "1", "--max-time", "60", "--compare-inprocess",
             "--param", "FW_P_TC=0.3")  # fmt: skip
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "Air start" in r.stdout and "relative" in r.stdout
    doc = json.loads((out / "metrics.json").read_text())
    run = doc["mavlink"]["run"]
    assert run["start"] == "air" and run["lockstep"]["preflight"] == "all", run
    assert run["params"] == {"FW_P_TC": 0.3}, run
    assert run["lockstep"]["late_periods"] == 0 and "late_mission_current" not in run["lockstep"], run
    (sitl,) = doc["mavlink"]["episodes"][0]["metrics"]["uavs"]
    (inproc,) = doc["inprocess"]["episodes"][0]["metrics"]["uavs"]
    a, b = np.cumsum(sitl["checkpoint_times_s"]), np.cumsum(inproc["checkpoint_times_s"])
    assert len(b) >= 4 and len(a) == len(b), (a, b)  # the same checkpoints reached in the 60 s
    assert np.abs(a - b).max() <= REACH_TOLERANCE_S, (a, b)
    assert sitl["tdc_m"] == pytest.approx(inproc["tdc_m"], rel=0.02)
    # the wire (GCS link): each reach's MISSION_SET_CURRENT k is answered by MISSION_CURRENT k before the
    # vehicle's next position sample, i.e. between the same two steps
    pending: int | None = None
    answered = 0
    for m in _tlog(out / "flight.tlog"):
        kind = m.get_type()
        if kind == "MISSION_SET_CURRENT":
            pending = int(m.seq)
        elif kind == "MISSION_CURRENT" and pending is not None and int(m.seq) == pending:
            pending, answered = None, answered + 1
        elif kind == "LOCAL_POSITION_NED":
            assert pending is None, f"MISSION_CURRENT {pending} not answered before t={m.time_boot_ms} ms"
    assert answered >= len(a) - 1  # a MISSION_SET_CURRENT per checkpoint reached (not after the goal)


def test_a_traffic_aware_policy_flies_over_mavlink_as_in_process(tmp_path: Path) -> None:
    """Known answer: a policy with 3 traffic slots (the linear guidance plus a turn away from the nearest
    other UAV, -2 x nbr0_y on the yaw command) on the open course, 2 UAVs abreast 30 m apart converging on
    checkpoint 1: the pilots build the slots from ADSB_VEHICLE, and both UAVs reach the same checkpoints
    within REACH_TOLERANCE_S of the in-process run, which builds them from the swarm's truth (measured:
    0.1-0.2 s apart). The slots matter: the blind guidance reaches checkpoint 1 2.3-2.5 s earlier."""
    from autopilot.policy_pilot import course3d_spec, guidance_weights
    from deploy.onnx_policy import load_policy
    from experiments.evaluation import evaluate
    from flightsim.policy_io import observation_names

    scn_path = open_scenario(tmp_path / "open.toml")
    w54, b = guidance_weights()
    names = observation_names(15, 3)
    w = np.zeros((len(names), 2))
    w[:54] = w54
    w[names.index("nbr0_y"), 0] = -2.0
    pol = write_tiny_policy(tmp_path / "traffic.onnx", len(names), course3d_spec(15, False, 3), (w, b))
    out = tmp_path / "traffic"
    r = _fly(scn_path, pol, out, TRAFFIC_OFFSET, "--count", "2", "--max-time", "56", "--compare-inprocess")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    doc = json.loads((out / "metrics.json").read_text())
    sitl = doc["mavlink"]["episodes"][0]["metrics"]["uavs"]
    inproc = doc["inprocess"]["episodes"][0]["metrics"]["uavs"]
    for s_uav, i_uav in zip(sitl, inproc, strict=True):
        a, b_ = np.cumsum(s_uav["checkpoint_times_s"]), np.cumsum(i_uav["checkpoint_times_s"])
        assert len(b_) >= 3 and len(a) == len(b_), (a, b_)  # 3 in 56 s (the 4th at ~60 s)
        assert np.abs(a - b_).max() <= REACH_TOLERANCE_S, (a, b_)
    blind = evaluate("course3d", load_scenario(scn_path), load_policy(write_tiny_policy(tmp_path / "g.onnx")), 1,
                     int(doc["mavlink"]["run"]["seed"]), count=2, episode_limit_s=56.0)  # fmt: skip
    first_blind = [float(u.checkpoint_times_s[0]) for u in blind.episodes[0].metrics.uavs]
    first = [float(u["checkpoint_times_s"][0]) for u in inproc]
    gaps = [abs(x - y) for x, y in zip(first, first_blind, strict=True)]
    assert max(gaps) > 2 * REACH_TOLERANCE_S, (first, first_blind)
