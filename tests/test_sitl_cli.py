"""``swarm sitl`` bad input: one line, exit 2; a short run prints the port table and stops cleanly."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

from autopilot.testing import ROOT, open_scenario, start_sitl, stop_sitl

OFFSET = 3000
IN_USE_OFFSET = 3010
SECOND_OFFSET = 3020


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


def test_bad_param_is_one_line_naming_it_exit_2(tmp_path: Path) -> None:
    scn = open_scenario(tmp_path / "open.toml")
    cases = {
        "FW_NOPE=1": "unknown parameter 'FW_NOPE'",
        "FW_P_LIM_MAX=90": "FW_P_LIM_MAX: 90 outside [5, 60]",
        "FW_P_TC": "expected NAME=VALUE",
        "FW_P_TC=fast": "FW_P_TC: not a number",
    }
    for item, why in cases.items():
        r = _run(str(scn), "--param", item, "--duration", "0.1")
        assert r.returncode == 2, (item, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "--param" in lines[0] and why in lines[0], (item, lines)
    # swarm fly checks the same before it starts anything
    r = subprocess.run(
        [sys.executable, "-m", "swarmcli", "fly", str(scn), "--policy", "scripted", "--param", "FW_NOPE=1"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2 and "unknown parameter 'FW_NOPE'" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_short_run_prints_ports_and_exits(tmp_path: Path) -> None:
    scn = open_scenario(tmp_path / "open.toml")
    r = _run(str(scn), "--count", "2", "--port-offset", str(OFFSET), "--lockstep", "--duration", "2")
    assert r.returncode == 0, r.stderr
    assert f"{14580 + OFFSET} -> {14540 + OFFSET}" in r.stdout
    assert f"{18571 + OFFSET} -> {14550 + OFFSET}" in r.stdout


def _bound(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    return s


def _one_line_naming(r: subprocess.CompletedProcess[str], port: int) -> None:
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert f"udp 127.0.0.1:{port} is already in use" in lines[0]


def test_a_port_in_use_is_one_line_naming_it_exit_2(tmp_path: Path) -> None:
    """Another process holds the API port of vehicle 2, or the lockstep port: one line naming that port."""
    scn = open_scenario(tmp_path / "open.toml")
    k = IN_USE_OFFSET
    for port, pace in ((14581 + k, ["--speedup", "4"]), (4560 + k, ["--lockstep"])):
        holder = _bound(port)
        try:
            _one_line_naming(_run(str(scn), "--count", "2", "--port-offset", str(k), "--duration", "1", *pace), port)
        finally:
            holder.close()


def test_a_second_sitl_on_the_same_ports_is_refused(tmp_path: Path) -> None:
    """Two `swarm sitl` with the same --port-offset: the second stops with one line and exit 2 (no
    SO_REUSEADDR sharing), the first runs on."""
    scn = open_scenario(tmp_path / "open.toml")
    k = SECOND_OFFSET
    first = start_sitl(scn, 1, k, "--speedup", "1")
    try:
        end = time.monotonic() + 60
        while time.monotonic() < end:  # until the first SITL holds its API port
            try:
                _bound(14580 + k).close()
            except OSError:
                break
            assert first.poll() is None, stop_sitl(first)
            time.sleep(0.2)
        else:
            raise AssertionError("the first SITL never bound its ports")
        _one_line_naming(_run(str(scn), "--count", "1", "--port-offset", str(k), "--duration", "1"), 14580 + k)
        assert first.poll() is None
    finally:
        stop_sitl(first)


def test_no_scenario_flies_one_vehicle_in_the_empty_world() -> None:
    r = _run("--port-offset", str(OFFSET), "--lockstep", "--duration", "1")
    assert r.returncode == 0, r.stderr
    assert "swarm sitl: empty, 1 vehicles" in r.stdout
    assert f"{14580 + OFFSET} -> {14540 + OFFSET}" in r.stdout and f"{14581 + OFFSET}" not in r.stdout
