"""Crash safety: ``kill -9`` of ``swarm train`` mid-run, then ``--resume``, ends bit-identical to an
uninterrupted continuation from the same checkpoint."""

from __future__ import annotations

import contextlib
import csv
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from autopilot.testing import ROOT
from policies.logger import read_metrics
from swarmcli.main import main

FAST_SAC = ["--set", "batch_size=32", "--set", "hidden=[32, 32]", "--set", "learning_starts=50",
            "--set", "buffer_size=2000"]  # fmt: skip
COMMON = ["--quiet", "--eval-episodes", "2", "--no-tensorboard", "--checkpoint-every", "200", "--eval-every", "400"]
K_STEPS = 400
TOTAL_STEPS = 2000


def _actor(run: Path) -> torch.Tensor:
    ck = torch.load(run / "checkpoint.pt", weights_only=False)
    return torch.cat([v.flatten() for k, v in sorted(ck["agent"]["actor"].items())])


def _last_logged_step(run: Path) -> int:
    try:
        with (run / "metrics.csv").open(newline="") as f:
            rows = [r for r in csv.reader(f) if r and r[0].isdigit()]
    except OSError:
        return 0
    return max((int(r[0]) for r in rows), default=0)


def _two_runs_from_one(tmp_path: Path, seed: int, common: list[str]) -> tuple[Path, Path, list[str]]:
    """A K_STEPS run copied twice: a continued to TOTAL_STEPS uninterrupted, b left to continue; returns
    (a, b, the command that continues b in a subprocess)."""
    base = tmp_path / "base"
    argv = ["train", "--env", "toy:bandit", "--algo", "sac", "--seed", str(seed), "--out", str(base), *FAST_SAC]
    assert main([*argv, "--steps", str(K_STEPS), *common]) == 0
    a, b = tmp_path / "a", tmp_path / "b"
    shutil.copytree(base, a)
    shutil.copytree(base, b)
    assert main(["train", "--resume", str(a), "--steps", str(TOTAL_STEPS), *common]) == 0
    cmd = [sys.executable, "-m", "swarmcli", "train", "--resume", str(b), "--steps", str(TOTAL_STEPS), *common]
    return a, b, cmd


def _signal_at_second_eval(proc: subprocess.Popen[str], run: Path, sig: int) -> int | None:
    """Send ``sig`` to the training ``proc`` once ``run`` has logged its evaluation at K_STEPS + 400;
    the step logged then, or None when it ended first (the 300 s only turn a hang into a failure)."""
    end = time.monotonic() + 300
    while time.monotonic() < end and proc.poll() is None:
        step = _last_logged_step(run)
        if step >= K_STEPS + 400:
            proc.send_signal(sig)
            return step
        time.sleep(0.01)
    return None


def test_kill_9_mid_train_then_resume_matches_uninterrupted(tmp_path: Path) -> None:
    # a: continues to TOTAL_STEPS without interruption; b: the same continuation in a subprocess,
    # killed with SIGKILL once it has checkpointed at least once
    a, b, cmd = _two_runs_from_one(tmp_path, 5, COMMON)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    killed_at = None
    try:
        # the evaluation at 800: past the checkpoint at 600, not yet finished
        killed_at = _signal_at_second_eval(proc, b, signal.SIGKILL)
    finally:
        if proc.poll() is None and killed_at is None:
            proc.kill()
        proc.wait()
    assert killed_at is not None, (
        f"the run ended before it could be killed: {proc.stderr.read()[-500:] if proc.stderr else ''}"
    )
    assert killed_at < TOTAL_STEPS
    assert proc.returncode == -signal.SIGKILL
    ck_step = int(torch.load(b / "checkpoint.pt", weights_only=False)["step"])
    assert K_STEPS < ck_step < TOTAL_STEPS, ck_step  # it resumes from a checkpoint of its own, not the copy's
    assert main(["train", "--resume", str(b), "--steps", str(TOTAL_STEPS), *COMMON]) == 0
    assert torch.equal(_actor(a), _actor(b)), "resumed after kill -9: weights differ from the uninterrupted run"
    ca = torch.load(a / "checkpoint.pt", weights_only=False)
    cb = torch.load(b / "checkpoint.pt", weights_only=False)
    for k in ca["agent"]:
        if isinstance(ca["agent"][k], dict):
            for name, t in ca["agent"][k].items():
                if isinstance(t, torch.Tensor):
                    assert torch.equal(t, cb["agent"][k][name]), (k, name)
    # the logs read as one run: the same evaluations at the same steps, no half rows
    ma, mb = read_metrics(a), read_metrics(b)
    assert ma["eval/return"] == mb["eval/return"]
    assert not list(b.glob("*.tmp*")), "a temp checkpoint of the killed run was left behind"


def test_sigterm_mid_train_checkpoints_where_it_stopped_and_resumes_exactly(tmp_path: Path) -> None:
    # checkpoints only every 10,000 steps: what SIGTERM saves is its own, at the step it stopped
    common = [c if c != "200" else "10000" for c in COMMON]
    a, b, cmd = _two_runs_from_one(tmp_path, 6, common)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        sent = _signal_at_second_eval(proc, b, signal.SIGTERM) is not None  # the evaluation at 800
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert sent, f"the run ended before the signal: {err[-500:]}"
    assert proc.returncode == 130, err[-500:]
    ck_step = int(torch.load(b / "checkpoint.pt", weights_only=False)["step"])
    assert K_STEPS + 400 <= ck_step < TOTAL_STEPS  # where it stopped (no periodic checkpoint after 400)
    assert f"interrupted at step {ck_step}: checkpoint written" in out and "--resume" in out
    assert main(["train", "--resume", str(b), "--steps", str(TOTAL_STEPS), *common]) == 0
    assert torch.equal(_actor(a), _actor(b)), "resumed after SIGTERM: weights differ from the uninterrupted run"


def test_vehicle_fault_is_isolated_and_the_others_fly_on(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """An exception inside one vehicle's step (injected) isolates that vehicle: reported (log, EMERGENCY
    STATUSTEXT, a crashed and disarmed vehicle), never updated again, while the others keep flying
    their course and height (in process, air start, no client)."""
    from autopilot.sitl import Sitl, SitlConfig
    from autopilot.testing import open_scenario
    from flightsim.scenario import load_scenario

    scn = load_scenario(open_scenario(tmp_path / "open.toml"))
    sitl = Sitl(scn, SitlConfig(count=3, air_start=True, port_offset=3780))
    try:
        for _ in range(40):  # 1 s
            sitl.step()
        bad = sitl.vehicles[1]
        calls = {"n": 0}

        def broken(*args: object, **kwargs: object) -> None:
            calls["n"] += 1
            raise ZeroDivisionError("injected fault")

        bad.update = broken  # type: ignore[method-assign]
        h0 = -sitl.last.truth.pos_ned_m[:, 2].copy()
        p0 = sitl.last.truth.pos_ned_m.copy()
        t0 = sitl.swarm.time_s
        with caplog.at_level(logging.ERROR, logger="autopilot.sitl"):
            for _ in range(200):  # 5 s
                sitl.step()
        assert sitl.swarm.time_s == pytest.approx(t0 + 5.0)
        assert calls["n"] == 1, "the faulty vehicle's controller was called again after its fault"
        assert list(sitl.faults) == [1] and "ZeroDivisionError: injected fault" in sitl.faults[1]
        assert any("flight controller fault" in r.getMessage() and r.exc_info for r in caplog.records)
        assert bad.crashed and not bad.armed
        tr = sitl.last.truth
        for i in (0, 2):  # the others hold their height and fly on at their airspeed
            v = sitl.vehicles[i]
            assert v.armed and not v.crashed and i not in sitl.faults
            assert abs(-tr.pos_ned_m[i, 2] - h0[i]) < 5.0
            assert float(np.linalg.norm(tr.pos_ned_m[i, :2] - p0[i, :2])) > 5.0 * 15.0
        # the faulty one, engine off, is gliding down (its controls are zero)
        assert -tr.pos_ned_m[1, 2] < h0[1] - 1.0
    finally:
        sitl.close()


def _children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        with contextlib.suppress(OSError):
            out += [int(x) for x in (task / "children").read_text().split()]
    return out


@pytest.mark.slow
@pytest.mark.skipif(sys.platform != "linux", reason="reads /proc for the SITL child")
def test_kill_9_of_swarm_fly_leaves_a_readable_tlog_and_no_sitl(tmp_path: Path) -> None:
    """SIGKILL of ``swarm fly`` mid-flight: flight.tlog reads to its end (flushed once per simulated
    second), metrics.json is whole or absent, and the SITL child stops (parent-death signal)."""
    from autopilot.testing import open_scenario
    from tests.test_ground_station_units import write_tiny_policy

    scn = open_scenario(tmp_path / "open.toml")
    pol = write_tiny_policy(tmp_path / "guidance.onnx")
    out = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "swarmcli", "fly", str(scn), "--policy", str(pol), "--speedup", "4", "--count", "1",
           "--port-offset", "3800", "--out", str(out), "--max-time", "120", "--wall-limit", "200"]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    tlog = out / "flight.tlog"
    sitl: list[int] = []
    try:
        end = time.monotonic() + 120
        while time.monotonic() < end and proc.poll() is None:
            sitl = sitl or _children(proc.pid)
            if tlog.is_file() and tlog.stat().st_size > 200_000:
                break
            time.sleep(0.1)
        assert proc.poll() is None, "swarm fly ended before it was killed"
        assert sitl, "no SITL child found"
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    # the SITL notices (SIGTERM from the kernel) and stops
    end = time.monotonic() + 30
    while time.monotonic() < end and any(Path(f"/proc/{p}").exists() for p in sitl):
        time.sleep(0.1)
    assert not any(Path(f"/proc/{p}").exists() for p in sitl), "the SITL outlived swarm fly"
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(tlog))
    n, first, last = 0, None, None
    while (m := conn.recv_match()) is not None:
        if m.get_type() == "BAD_DATA":
            continue
        n += 1
        first = m._timestamp if first is None else first
        last = m._timestamp
    assert n > 1000 and first is not None and last is not None
    assert last - first > 5.0, f"the tlog covers {last - first:.1f} s of simulated time"
    assert not (out / "metrics.json").exists() or json.loads((out / "metrics.json").read_text())
