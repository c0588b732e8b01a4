"""`swarm fly` against a real SITL: mission upload, checkpoint sequencing, tlog, report, in-process comparison;
lockstep determinism under CPU load, a pilot killed in flight, --connect without a lockstep SITL."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from autopilot.testing import ROOT, open_scenario, start_sitl, stop_sitl  # noqa: E402
from tests.test_ground_station_units import write_tiny_policy  # noqa: E402

pytestmark = pytest.mark.slow
OFFSET = 3600  # distinct per test file
CONNECT_OFFSET = 3620
PERIOD_S = 0.1  # the scenario's decision period (timing.control_hz 10)


def _fly(scn: Path, pol: Path, out: Path, *extra: str, offset: int = OFFSET, wall_limit_s: float = 90,
         timeout_s: float = 150) -> subprocess.CompletedProcess[str]:  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "swarmcli", "fly", str(scn), "--policy", str(pol), "--speedup", "8",
           "--port-offset", str(offset), "--out", str(out), "--wall-limit", str(wall_limit_s), *extra]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env, timeout=timeout_s)


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("fly")
    scn = open_scenario(tmp / "open.toml")
    pol = write_tiny_policy(tmp / "guidance.onnx")
    out = tmp / "run"
    # --ground-start: the takeoff flow (--compare-inprocess alone starts in the air: tests/test_fly_air_start.py)
    r = _fly(scn, pol, out, "--count", "2", "--max-time", "40", "--compare-inprocess", "--ground-start")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return {"out": out, "stdout": r.stdout, "metrics": json.loads((out / "metrics.json").read_text()),
            "scn": scn, "pol": pol, "tmp": tmp}  # fmt: skip


def _uavs(doc: dict[str, Any]) -> list[dict[str, Any]]:
    return list(doc["mavlink"]["episodes"][0]["metrics"]["uavs"])


def _starts_s(doc: dict[str, Any]) -> list[float]:
    """The simulated times the UAVs' episodes started (their first OFFBOARD heartbeat), s."""
    return [float(e.split("t=")[1].split(" s")[0]) for e in doc["mavlink"]["events"] if "OFFBOARD at" in e]


def test_missions_uploaded_and_checkpoints_sequenced(flown: dict[str, Any]) -> None:
    events = flown["metrics"]["mavlink"]["events"]
    assert sum("mission of 15 items accepted" in e for e in events) == 2
    assert sum("OFFBOARD" in e for e in events) == 2  # each pilot switched its vehicle itself
    # the guidance policy reaches the first checkpoints of the open course within 40 s
    m = flown["metrics"]["mavlink"]["episodes"][0]["metrics"]["uavs"]
    assert all(len(u["checkpoint_times_s"]) >= 1 for u in m), m
    assert all(u["outcome"] == "timeout" for u in m)  # the 40 s episode limit


def test_tlog_readable_with_expected_messages(flown: dict[str, Any]) -> None:
    conn = mavutil.mavlink_connection(str(flown["out"] / "flight.tlog"))
    seen: Counter[str] = Counter()
    while (m := conn.recv_match()) is not None:
        seen[m.get_type()] += 1
    for kind in ("HEARTBEAT", "LOCAL_POSITION_NED", "DISTANCE_SENSOR", "MISSION_COUNT", "MISSION_ITEM_INT",
                 "MISSION_ACK", "MISSION_SET_CURRENT", "MISSION_CURRENT", "COMMAND_LONG", "COMMAND_ACK"):  # fmt: skip
        assert seen[kind] > 0, (kind, seen)


def test_report_and_comparison(flown: dict[str, Any]) -> None:
    out = flown["out"]
    text = (out / "report.md").read_text()
    assert "SITL - in-process" in text and "![top view](top.png)" in text and "![side view](side.png)" in text
    assert (out / "top.png").stat().st_size > 10_000 and (out / "side.png").stat().st_size > 10_000
    doc = flown["metrics"]
    assert set(doc) == {"mavlink", "inprocess", "difference", "relative_difference"}
    assert doc["mavlink"]["run"]["start"] == "ground" and "Ground start" in text
    assert doc["inprocess"]["episodes"][0]["values"]["tdc_m"] > 500
    assert f"report: {out / 'report.md'}" in flown["stdout"]


def test_lockstep_flight_is_the_same_under_cpu_load(flown: dict[str, Any]) -> None:
    """The same flight with a busy loop on every core: the SITL only steps as the fly loop grants, and
    the pilots' and the ground station's timers run on simulated time, so every checkpoint is passed
    at the same simulated time (within one decision period) as in the unloaded run."""
    hog = [sys.executable, "-c", "while True: pass"]
    hogs = [subprocess.Popen(hog) for _ in range(os.cpu_count() or 2)]
    try:
        out = flown["tmp"] / "loaded"
        r = _fly(flown["scn"], flown["pol"], out, "--count", "2", "--max-time", "40", "--quiet",
                 wall_limit_s=240, timeout_s=300)  # fmt: skip
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    loaded = json.loads((out / "metrics.json").read_text())
    assert loaded["mavlink"]["run"]["time_model"] == "lockstep"
    assert not loaded["mavlink"]["run"].get("wall_limit_hit")
    base = flown["metrics"]
    assert _starts_s(loaded) == pytest.approx(_starts_s(base), abs=PERIOD_S)
    a, b = _uavs(base), _uavs(loaded)
    assert sum(len(u["checkpoint_times_s"]) for u in a) >= 2  # something to compare
    for ua, ub in zip(a, b, strict=True):
        assert ub["outcome"] == ua["outcome"]
        assert len(ub["checkpoint_times_s"]) == len(ua["checkpoint_times_s"]), (ua, ub)
        assert ub["checkpoint_times_s"] == pytest.approx(ua["checkpoint_times_s"], abs=PERIOD_S)
        assert ub["tdc_m"] == pytest.approx(ua["tdc_m"], rel=0.01)


def test_killed_pilot_triggers_the_offboard_failsafe_and_the_flight_goes_on(flown: dict[str, Any]) -> None:
    """UAV 2's pilot dies 10 s into its episode: its vehicle loiters after COM_OF_LOSS_T (0.5 s simulated),
    the ground station records it to the episode limit as usual, and the sim keeps advancing for UAV 1
    (the lockstep grant comes from the fly loop, not from the pilots): UAV 1 flies as without the kill."""
    out = flown["tmp"] / "killed"
    r = _fly(flown["scn"], flown["pol"], out, "--count", "2", "--max-time", "40", "--kill-pilot", "2:10", "--quiet")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    doc = json.loads((out / "metrics.json").read_text())
    run = doc["mavlink"]["run"]
    assert run["pilot_killed"]["uav"] == 2 and run["pilot_phases"][1] == "killed"
    kill_s = _starts_s(doc)[1] + run["pilot_killed"]["episode_time_s"]
    # the GCS link (tlog): UAV 2's failsafe STATUSTEXT and LOITER heartbeats after the kill
    conn = mavutil.mavlink_connection(str(out / "flight.tlog"))
    t_s, failsafe_s, modes_after = 0.0, None, set()
    while (m := conn.recv_match()) is not None:
        if m.get_srcSystem() != 2:
            continue
        kind = m.get_type()
        if kind == "LOCAL_POSITION_NED":
            t_s = m.time_boot_ms / 1000.0
        elif kind == "STATUSTEXT" and "offboard lost" in m.text and failsafe_s is None:
            failsafe_s = t_s
        elif kind == "HEARTBEAT" and failsafe_s is not None:
            modes_after.add(mavutil.mode_string_v10(m))
    assert failsafe_s is not None, "no offboard-loss failsafe"
    assert kill_s + 0.3 <= failsafe_s <= kill_s + 1.0, (kill_s, failsafe_s)
    assert modes_after == {"LOITER"}, modes_after
    u1, u2 = _uavs(doc)
    assert u2["outcome"] == "timeout"  # recorded to the episode limit, as any UAV that stops progressing
    assert u2["duration_s"] == pytest.approx(40.0, abs=PERIOD_S)
    base1 = _uavs(flown["metrics"])[0]
    assert u1["outcome"] == base1["outcome"]
    assert u1["checkpoint_times_s"] == pytest.approx(base1["checkpoint_times_s"], abs=PERIOD_S)


def test_connect_without_lockstep_sitl_is_one_line_and_realtime_flies(flown: dict[str, Any]) -> None:
    """--connect to a real-time SITL: a one-line error naming --realtime; with --realtime it flies. To a
    running 'swarm sitl --lockstep' (that ran free before we attached) it flies in lockstep."""
    tmp = flown["tmp"]
    proc = start_sitl(flown["scn"], 1, CONNECT_OFFSET, "--speedup", "8")
    try:
        r = _fly(flown["scn"], flown["pol"], tmp / "connect", "--connect", "--count", "1", "--max-time", "5",
                 "--quiet", offset=CONNECT_OFFSET)  # fmt: skip
        assert r.returncode == 2, r.stdout[-2000:] + r.stderr[-2000:]
        assert r.stderr.count("\n") == 1 and "--realtime" in r.stderr and "--lockstep" in r.stderr, r.stderr
        r = _fly(flown["scn"], flown["pol"], tmp / "connect_rt", "--connect", "--realtime", "--count", "1",
                 "--max-time", "5", "--quiet", offset=CONNECT_OFFSET)  # fmt: skip
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    finally:
        stop_sitl(proc)
    doc = json.loads((tmp / "connect_rt" / "metrics.json").read_text())
    assert doc["mavlink"]["run"]["time_model"] == "real time"
    assert len(_starts_s(doc)) == 1  # the pilot took the vehicle into OFFBOARD
    proc = start_sitl(flown["scn"], 1, CONNECT_OFFSET, "--lockstep")
    try:
        r = _fly(flown["scn"], flown["pol"], tmp / "connect_ls", "--connect", "--count", "1", "--max-time", "5",
                 "--quiet", offset=CONNECT_OFFSET)  # fmt: skip
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    finally:
        stop_sitl(proc)
    run = json.loads((tmp / "connect_ls" / "metrics.json").read_text())["mavlink"]["run"]
    assert run["time_model"] == "lockstep" and run["lockstep"]["late_periods"] == 0, run
    assert len(run["pilot_decisions"]) == 1 and run["pilot_decisions"][0] >= 40  # 5 s of decisions at 10 Hz
