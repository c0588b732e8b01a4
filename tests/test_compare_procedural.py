"""swarm compare with ``train_worlds = "procedural"``: P2D policies train on procedural worlds (as
``swarm train --worlds procedural``), MADDPG with a joint-input critic once per flown swarm size (the
pooled one, the preset's, once), and fly the maps; a tiny budget."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from experiments.compare import compare
from experiments.report.loading import describe_training

PRESET = """
name = "procedural"
algos = ["ppo", "maddpg"]
baselines = []
seeds = 1
train_evals = 1
train_eval_episodes = 1

[p2d]
maps = [1]
swarm_sizes = [6]
table_map = 1
train_worlds = "procedural"
episodes = 1
max_steps = 30

[p2d.train_steps]
default = 100

[p2d.overrides.default]
num_envs = 1
hidden = [16, 16]

[p2d.overrides.ppo]
rollout_size = 50
minibatch_size = 25
n_epochs = 1

[p2d.overrides.maddpg]
learning_starts = 50
batch_size = 16
critic = "shared"
"""


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("procedural")
    preset = folder / "compare_procedural.toml"
    preset.write_text(PRESET)
    res = compare(str(preset), folder / "out", workers=1, progress=False)
    assert res.run is not None and res.run.failed == {}
    return res.out


def test_procedural_worlds_train_without_a_map_and_fly_it(study: Path) -> None:
    ppo = json.loads((study / "train/p2d/ppo/procedural/seed0/run.json").read_text())
    # as swarm train --env p2d --worlds procedural: no scenario, a world drawn every episode
    assert ppo["scenario"] is None and ppo["env_options"]["worlds"] == "procedural"
    assert "swarm_sizes" not in ppo["env_options"] and ppo["num_agents"] == 20  # sizes drawn up to 20
    maddpg = json.loads((study / "train/p2d/maddpg/procedural_n6/seed0/run.json").read_text())
    assert maddpg["env_options"] == {"worlds": "procedural", "max_steps": 30, "swarm_sizes": [6]}
    assert maddpg["num_agents"] == 6
    side = json.loads((study / "train/p2d/ppo/procedural/seed0/policy.onnx.json").read_text())
    assert side["env_options"]["worlds"] == "procedural"
    assert any(n.startswith("route_") for n in side["spec"]["obs_names"])
    for algo in ("ppo", "maddpg"):
        cell = json.loads((study / f"cells/p2d/map01/n6/{algo}/seed0/result.json").read_text())
        assert cell["metrics"]["policy_sidecar"]["env_options"]["worlds"] == "procedural"
    md = (study / "report.md").read_text()
    assert "- P2D: PPO on procedural worlds (swarm size drawn from 6..20 every episode); MADDPG on procedural " in md
    assert "worlds with 6 UAVs; every policy flies maps 1 at 6 UAVs (procedural worlds never draw" in md


def test_where_a_policy_trained_from_its_metadata() -> None:
    assert describe_training({"scenario": "scenarios/p2d/map01_n6.toml", "num_agents": 6}, "p2d") == (
        "map 1 (map01_n6.toml, 6 UAVs)"
    )
    # a shipped sidecar written before env_options were recorded: no scenario means procedural worlds
    assert describe_training({"scenario": None, "num_agents": 20}, "p2d").startswith("procedural worlds (")
    opts = {"worlds": "procedural", "swarm_sizes": [10]}
    assert describe_training({"scenario": None, "env_options": opts}, "p2d") == "procedural worlds with 10 UAVs"
    assert describe_training({"scenario": "/x/course3d.toml", "num_agents": 6}, "course3d") == "course3d.toml (6 UAVs)"


def test_a_pooled_maddpg_critic_trains_once_for_every_swarm_size(tmp_path: Path) -> None:
    """With critic = "pooled" (any swarm size) the plan has one MADDPG training on procedural worlds,
    like the parameter-shared algorithms; the joint-input critics one per flown size."""
    from experiments.study.planning import plan
    from experiments.study.schema import load_preset

    def trainings(critic_line: str) -> list[tuple[str, int]]:
        text = PRESET.replace('swarm_sizes = [6]', 'swarm_sizes = [6, 20]').replace('critic = "shared"\n', critic_line)
        path = tmp_path / f"p{len(critic_line)}.toml"
        path.write_text(text)
        return sorted((u.algo, u.size) for u in plan(load_preset(str(path))) if u.kind == "train")

    assert trainings('critic = "shared"\n') == [("maddpg", 6), ("maddpg", 20), ("ppo", 0)]
    assert trainings('critic = "heads"\n') == [("maddpg", 6), ("maddpg", 20), ("ppo", 0)]
    assert trainings('critic = "pooled"\n') == [("maddpg", 0), ("ppo", 0)]
    assert trainings("") == [("maddpg", 0), ("ppo", 0)]  # the P2D preset's critic: pooled
