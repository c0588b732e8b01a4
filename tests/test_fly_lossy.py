"""`swarm fly` over a lossy GCS link: 2 UAVs take off, fly a short course (2 checkpoints and a goal)
and finish, with the ground station's link through autopilot.testing.LossyProxy at 20 % loss (bursts),
10 % duplicates, 10 % reordering and 5-25 ms delay in both directions (``swarm fly --gcs-port``: the
vehicles send to 14550+K, the proxy forwards to the ground station's own port). The ground station
re-sends what was lost (ground_station.sequencer): the mission upload, the stream requests, arm and
takeoff, MISSION_SET_CURRENT, the final hold. The lockstep flight's deadlines are simulated time
(--max-time); --wall-limit is only a hang guard. About a minute of wall time on two loaded cores.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from autopilot.testing import ROOT, LossyProxy, open_scenario

pytestmark = pytest.mark.slow
OFFSET = 2400  # distinct per test file: GCS remote 16950 (the proxy), vehicle GCS links 20970.., lockstep 6960
GCS_PORT = 14550 + OFFSET + 5  # the ground station's own port, behind the proxy
LOSS = float(os.environ.get("SWARM_LOSS", "0.2"))


def short_course(path: Path) -> Path:
    """The open course3d with checkpoints 1 and 2 and the goal at checkpoint 3 (about 1.2 km)."""
    text = open_scenario(path).read_text()
    head, _, rest = text.partition("[[course.checkpoints]]  # 3")
    goal = rest.split("\n")[1]  # checkpoint 3's pos_ned_m line
    tail = rest[rest.index("[course.goal]") :]
    tail = tail.replace(tail.split("\n")[1], goal, 1)
    path.write_text(head + tail)
    return path


def test_swarm_fly_completes_a_short_course_over_a_lossy_gcs_link(tmp_path: Path) -> None:
    scn = short_course(tmp_path / "short.toml")
    out = tmp_path / "run"
    proxy = LossyProxy(GCS_PORT + 1, ("127.0.0.1", 18570 + OFFSET), 14550 + OFFSET, loss=LOSS, burst=0.3,
                       duplicate=0.1, reorder=0.1, delay_s=0.005, jitter_s=0.02, seed=5,
                       client=("127.0.0.1", GCS_PORT))  # fmt: skip
    try:
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        cmd = [sys.executable, "-m", "swarmcli", "fly", str(scn), "--policy", "scripted", "--count", "2",
               "--speedup", "8", "--port-offset", str(OFFSET), "--gcs-port", str(GCS_PORT), "--out", str(out),
               "--max-time", "150", "--wall-limit", "500", "--quiet"]  # fmt: skip
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env, timeout=560)
    finally:
        proxy.close()
    print(f"proxy {proxy.stats}")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert proxy.stats["dropped"] > 100 and proxy.stats["duplicated"] > 0 and proxy.stats["reordered"] > 0
    doc = json.loads((out / "metrics.json").read_text())["mavlink"]
    events = doc["events"]
    assert sum("mission of 3 items accepted" in e for e in events) == 2, events
    uavs = doc["episodes"][0]["metrics"]["uavs"]
    assert [u["outcome"] for u in uavs] == ["done", "done"], (uavs, events)
    assert all(len(u["checkpoint_times_s"]) == 3 for u in uavs), uavs
    assert not doc["run"].get("wall_limit_hit"), doc["run"]
