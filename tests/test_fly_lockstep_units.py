"""Pieces of swarm fly's lockstep time model without a SITL: aligned telemetry streams, and the
one-line refusals of --kill-pilot and --wait-attach."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as M  # noqa: E402

from autopilot.telemetry import Streams  # noqa: E402
from tests.test_ground_station_units import write_tiny_policy  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("align", [False, True])
def test_requested_stream_runs_on_its_interval_grid_when_aligned(align: bool) -> None:
    att = M.MAVLINK_MSG_ID_ATTITUDE
    s = Streams({att: 4.0}, phase=0.3, align=align)
    sent: list[float] = []
    for k in range(1, 241):  # 6 s at 40 Hz (step times k / 40 s)
        t = k / 40.0
        if k == 93:  # t = 2.325 s: a client asks for 10 Hz
            assert s.set_interval_us(att, 100_000)
        sent += [t for mid in s.due(t) if mid == att]
    after = [t for t in sent if t >= 2.325]
    assert after[0] == pytest.approx(2.325)  # the first one at once, either way
    first = 2.4 if align else 2.425  # aligned: the multiples of 0.1 s; else 0.1 s after the request
    grid = [first + 0.1 * k for k in range(40) if first + 0.1 * k <= 6.0 + 1e-9]
    assert after[1:] == pytest.approx(grid)


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "swarmcli", *args], capture_output=True, text=True, cwd=ROOT,
                          env=env, timeout=60)  # fmt: skip


@pytest.mark.parametrize("value", ["3:10", "2", "x:1", "1:-2", "1:nan"])
def test_fly_bad_kill_pilot_is_one_line_exit_2(tmp_path: Path, value: str) -> None:
    pol = write_tiny_policy(tmp_path / "p.onnx")
    scn = str(ROOT / "scenarios" / "course3d.toml")
    r = _cli("fly", scn, "--policy", str(pol), "--count", "2", "--kill-pilot", value, "--out", str(tmp_path / "o"))
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and "--kill-pilot" in r.stderr, r.stderr
    assert not (tmp_path / "o").exists()


def test_sitl_wait_attach_needs_lockstep() -> None:
    r = _cli("sitl", str(ROOT / "scenarios" / "course3d.toml"), "--wait-attach")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--lockstep" in r.stderr, r.stderr


def test_fly_air_and_ground_start_together_is_one_line_exit_2(tmp_path: Path) -> None:
    pol = write_tiny_policy(tmp_path / "p.onnx")
    scn = str(ROOT / "scenarios" / "course3d.toml")
    r = _cli("fly", scn, "--policy", str(pol), "--air-start", "--ground-start", "--out", str(tmp_path / "o"))
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and "--air-start" in r.stderr and "--ground-start" in r.stderr, r.stderr
    assert not (tmp_path / "o").exists()


def test_compare_inprocess_starts_in_the_air_unless_ground_start() -> None:
    import argparse

    from swarmcli.fly_cmd import air_start_of

    def ns(**kw: bool) -> argparse.Namespace:
        return argparse.Namespace(**{"air_start": False, "ground_start": False, "compare_inprocess": False, **kw})

    assert not air_start_of(ns())  # plain swarm fly: a ground takeoff, as PX4 users fly
    assert air_start_of(ns(air_start=True))
    assert air_start_of(ns(compare_inprocess=True))
    assert not air_start_of(ns(compare_inprocess=True, ground_start=True))
    text = " ".join(_cli("fly", "--help").stdout.split())  # whatever the help's line wrapping
    assert "--ground-start" in text and "implies --air-start" in text
