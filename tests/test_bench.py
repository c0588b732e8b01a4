"""The benchmarks cannot rot: every bench/*.py runs at its smallest settings and reports its figures.

Each script runs as a subprocess, as a user runs it (from another directory, to catch paths taken
from the working directory), and must exit 0 and print JSON objects, one per line on stdout, with
the expected keys and finite positive figures. The scripts are found with a glob, so a new
benchmark without a case in CASES fails here. Nothing here times anything or asserts on speed:
these runs are far too short to mean anything; they only show that the benchmarks run and report.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "bench"

POS = "finite > 0"
NONNEG = "finite >= 0"
ANY = "present"

# script -> (its smallest arguments, one dict per JSON line it prints, in order: key -> POS, NONNEG,
# ANY or the exact value; a dotted key reaches into nested objects)
CASES: dict[str, tuple[list[str], list[dict[str, Any]]]] = {
    "flightsim_step.py": (
        ["--seconds", "0.25", "--counts", "1", "--env-steps", "5"],
        [
            {
                "uavs": 1, "obstacles": POS, "raw_jsbsim_wall_per_sim_s": POS, "swarm_wall_per_sim_s": POS,
                "ratio_swarm_over_raw": POS, "swarm_real_time_factor": POS, "raw_real_time_factor": POS,
                "uavs_alive_at_end": ANY,
            },
            {"env": "course3d", "agents": 6, "steps": 5, "agent_steps_per_s": POS},
        ],
    ),
    # 20 vehicles: the widened open course must stay a valid scenario (its layers narrowed)
    "sitl.py": (
        ["--counts", "20", "--seconds", "1", "--samples", "5"],
        [
            {
                "uavs": 20, "layer_spacing_m": POS, "lockstep_rtf_wall": POS, "lockstep_rtf_cpu": POS,
                "jitter_p50_ms": NONNEG, "jitter_p99_ms": NONNEG, "ack_p50_ms": POS, "ack_p99_ms": POS,
            }
        ],
    ),
    "train_throughput.py": (
        ["--algos", "ddpg", "--off-steps", "10", "--off-chunk", "10", "--p2d-counts", "6", "--p2d-warmup", "4",
         "--p2d-steps", "4"],
        [
            {
                "env": "Pendulum-v1", "steps_per_s.ddpg.ours": POS, "steps_per_s.ddpg.sb3": POS,
                "steps_per_s.ddpg.ratio": POS, "p2d_agent_transitions_per_s.n6.ddpg": POS,
                "p2d_agent_transitions_per_s.n6.maddpg": POS,
            }
        ],
    ),
    "env_step.py": (
        ["--quick"],
        [
            {
                "env": env, "agents": 6, "num_envs": b, "steps": POS, "agent_steps_per_s": POS, "resets": NONNEG,
                "baseline": "vmas.navigation", "baseline_steps": POS, "baseline_agent_steps_per_s": POS,
                "ratio_over_baseline": POS, **extra,
            }
            for env, b, extra in (("p2d", 1, {}), ("p2d", 4, {}), ("course3d", 2, {"workers": 1}),
                                  ("course3d", 2, {"workers": 2}))  # fmt: skip
        ],
    ),
    "course3d_reset.py": (
        ["--resets", "1", "--steps", "5"],
        [
            {
                "reset_scenario_s": POS, "reset_procedural_s": POS, "step_s": POS, "episode_steps": 2500,
                "episode_s": POS, "procedural_reset_share": POS, "extra_over_scenario_share": ANY,
            }
        ],
    ),
    # an SB3 and a BenchMARL peer, a few seconds a side and two seeds: both sides train, are evaluated and
    # report (neither reaches 0.8), the medians over the seeds and each seed's row
    "time_to_success.py": (
        ["--algos", "ppo,maddpg", "--budget-s", "6", "--eval-every", "400", "--eval-episodes", "1", "--seeds", "0,1"],
        [{"ppo.ours_s": POS, "ppo.peer_s": POS, "ppo.ratio": POS, "ppo.reached_ours": ANY, "ppo.reached_peer": ANY,
          "ppo.seeds": ANY, "ppo.ratio_per_seed": ANY,
          "maddpg.ours_s": POS, "maddpg.peer_s": POS, "maddpg.ratio": POS}],
    ),
}  # fmt: skip

# SITL subprocess tests carry the 'slow' marker (pyproject's convention; make test still runs them)
SLOW = {"sitl.py"}

SCRIPTS = sorted(p.name for p in BENCH.glob("*.py") if not p.name.startswith("_"))


def _get(obj: dict[str, Any], dotted: str) -> Any:
    for part in dotted.split("."):
        if not isinstance(obj, dict) or part not in obj:
            raise KeyError(dotted)
        obj = obj[part]
    return obj


def _check_line(line: dict[str, Any], expected: dict[str, Any], where: str) -> None:
    for key, want in expected.items():
        try:
            got = _get(line, key)
        except KeyError:
            pytest.fail(f"{where}: no {key!r} in {line}")
        if want in (POS, NONNEG):
            ok = isinstance(got, int | float) and not isinstance(got, bool) and math.isfinite(got)
            ok = ok and (got > 0 if want == POS else got >= 0)
            assert ok, f"{where}: {key} = {got!r}, expected a {want} number"
        elif want != ANY:
            assert got == want, f"{where}: {key} = {got!r}, expected {want!r}"


@pytest.mark.parametrize(
    "script", [pytest.param(s, marks=[pytest.mark.slow] if s in SLOW else []) for s in SCRIPTS]
)
def test_benchmark_runs_and_reports(script: str, tmp_path: Path) -> None:
    if script not in CASES:
        pytest.fail(f"bench/{script} has no case in tests/test_bench.py's CASES (its smallest args, its keys)")
    args, expected = CASES[script]
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    # the timeout only turns a hang into a failure; nothing is timed
    proc = subprocess.run(
        [sys.executable, str(BENCH / script), *args], cwd=tmp_path, env=env, capture_output=True, text=True,
        timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, f"bench/{script} {' '.join(args)} exited {proc.returncode}:\n{proc.stderr[-3000:]}"
    lines = [s for s in proc.stdout.splitlines() if s.strip()]
    parsed = []
    for s in lines:
        try:
            obj = json.loads(s)
        except json.JSONDecodeError:
            pytest.fail(f"bench/{script}: a stdout line that is not JSON: {s!r}")
        assert isinstance(obj, dict), f"bench/{script}: a JSON line that is not an object: {s!r}"
        parsed.append(obj)
    assert len(parsed) == len(expected), f"bench/{script}: {len(parsed)} JSON lines, expected {len(expected)}"
    for i, (line, want) in enumerate(zip(parsed, expected, strict=True)):
        _check_line(line, want, f"bench/{script} line {i + 1}")


def test_every_case_names_a_benchmark() -> None:
    assert sorted(CASES) == SCRIPTS, "CASES and bench/*.py differ"


@pytest.mark.parametrize("script", SCRIPTS)
def test_bad_argument_is_one_line_and_exit_2(script: str) -> None:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run(
        [sys.executable, str(BENCH / script), "--no-such-option"], cwd=ROOT, env=env, capture_output=True,
        text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert proc.stdout == ""
