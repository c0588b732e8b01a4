"""``swarm sitl`` bad input: one line, exit 2; a short run prints the port table and stops cleanly."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from autopilot.testing import ROOT, open_scenario

OFFSET = 3000


def _run(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "swarmcli", "sitl", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )


def test_missing_scenario_is_one_line_exit_2(tmp_path: Path) -> None:
    r = _run(str(tmp_path / "nope.toml"))
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "error" in r.stderr


def test_bad_count_is_one_line_exit_2(tmp_path: Path) -> None:
    scn = open_scenario(tmp_path / "open.toml")
    for bad in ("0", "99"):
        r = _run(str(scn), "--count", bad)
        assert r.returncode == 2
        assert len(r.stderr.strip().splitlines()) == 1 and "--count" in r.stderr


def test_short_run_prints_ports_and_exits(tmp_path: Path) -> None:
    scn = open_scenario(tmp_path / "open.toml")
    r = _run(str(scn), "--count", "2", "--port-offset", str(OFFSET), "--lockstep", "--duration", "2")
    assert r.returncode == 0, r.stderr
    assert f"{14580 + OFFSET} -> {14540 + OFFSET}" in r.stdout
    assert f"{18571 + OFFSET} -> {14550 + OFFSET}" in r.stdout
