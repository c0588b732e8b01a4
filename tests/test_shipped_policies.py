"""The shipped policies (policies/shipped/<env>/<algo>.onnx): present, loadable, recorded, reproducible."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from deploy.onnx_policy import load_policy
from experiments.evaluation import evaluate
from flightsim import envs
from flightsim.envs.p2d import env_options_for

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "policies" / "shipped"
ALGOS = ("ddpg", "sac", "ppo", "trpo", "maddpg")
SCENARIOS = {"p2d": "scenarios/p2d/map01_n6.toml", "course3d": "scenarios/course3d.toml"}


def record(env: str, algo: str) -> dict:
    return json.loads((SHIPPED / env / f"{algo}.record.json").read_text())


@pytest.mark.parametrize("env", sorted(SCENARIOS))
@pytest.mark.parametrize("algo", ALGOS)
def test_every_algorithm_is_shipped_with_its_record_and_loads_for_its_env(env: str, algo: str) -> None:
    onnx = SHIPPED / env / f"{algo}.onnx"
    assert onnx.is_file() and (SHIPPED / env / f"{algo}.onnx.json").is_file()
    rec = record(env, algo)
    assert (rec["env"], rec["algo"], rec["scenario"]) == (env, algo, SCENARIOS[env])
    if rec.get("train_worlds") == "procedural":  # trained on procedural worlds, recorded on the test map
        # (Course3D's procedural courses keep --scenario as the template of the fleet, sensors and timing)
        template = f" --scenario {SCENARIOS[env]}" if env == "course3d" else ""
        assert rec["train_command"].startswith(f"swarm train --env {env} --algo {algo}{template} --worlds procedural")
        assert rec["num_agents"] >= 6 and rec["steps"] > 0  # the largest swarm drawn
    else:
        assert rec["train_command"].startswith(f"swarm train --env {env} --algo {algo} --scenario {SCENARIOS[env]}")
        assert rec["num_agents"] == 6 and rec["steps"] > 0
    summary = rec["evaluation"]["summary"]
    assert 0.0 <= summary["completed"]["mean"] <= 6.0 and 0.0 <= summary["collision_rate"]["mean"] <= 1.0
    # a P2D policy flies the action form its sidecar's spec records (the map-1 policies: heading only)
    opts = env_options_for(load_policy(onnx).spec) if env == "p2d" else {}
    batched = envs.make_batched(env, scenario=str(ROOT / SCENARIOS[env]), num_envs=1, **opts)
    policy = load_policy(onnx, batched.spec)  # refuses a spec that does not fit
    action = np.asarray(policy(batched.reset(seed=0)[0]))
    assert action.shape == (6, batched.spec.act_dim) and np.all(np.abs(action) <= 1.0)
    with (SHIPPED / env / f"{algo}.curves.csv").open(newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["key"] == "eval/return"]
    steps = [int(r["step"]) for r in rows]
    assert steps and steps == sorted(steps)
    # the best weights are those of an evaluation; the last, those of the step the run stopped at
    assert rec["checkpoint_step"] in steps if rec["checkpoint"] == "best" else rec["checkpoint_step"] >= steps[-1]
    assert rec["checkpoint_step"] <= rec["steps_trained"] <= rec["steps"]


def test_shipped_p2d_ppo_reproduces_its_recorded_evaluation() -> None:
    """Deterministic env and ONNX inference: the same 20 seeds give the recorded means exactly."""
    rec = record("p2d", "ppo")
    k = rec["evaluation"]["episodes"]
    policy = load_policy(SHIPPED / "p2d" / "ppo.onnx")
    ev = evaluate("p2d", ROOT / rec["scenario"], policy, episodes=k, seed=0)
    summary = ev.summary()
    for key in ("completed", "crashed", "collision_rate"):
        assert summary[key].mean == pytest.approx(rec["evaluation"]["summary"][key]["mean"], abs=1e-9), key
