"""`swarm fly` against a real SITL: mission upload, checkpoint sequencing, tlog, report, in-process comparison."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections import Counter
from typing import Any

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from autopilot.testing import ROOT, open_scenario  # noqa: E402
from tests.test_ground_station_units import write_tiny_policy  # noqa: E402

pytestmark = pytest.mark.slow
OFFSET = 3600  # distinct per test file


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("fly")
    scn = open_scenario(tmp / "open.toml")
    pol = write_tiny_policy(tmp / "guidance.onnx")
    out = tmp / "run"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "swarmcli", "fly", str(scn), "--policy", str(pol), "--count", "2",
           "--speedup", "8", "--port-offset", str(OFFSET), "--max-time", "40", "--compare-inprocess",
           "--out", str(out), "--wall-limit", "90"]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env, timeout=150)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return {"out": out, "stdout": r.stdout, "metrics": json.loads((out / "metrics.json").read_text())}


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
    assert set(doc) == {"mavlink", "inprocess", "difference"}
    assert doc["inprocess"]["episodes"][0]["values"]["tdc_m"] > 500
    assert f"report: {out / 'report.md'}" in flown["stdout"]
