"""Slow known-answer checks (minutes; skipped unless SWARM_SLOW=1):

* each algorithm on Pendulum-v1 at SB3's budget, mean of 3 seeds >= -250
  (the same as ``python -m policies.results.pendulum_check``; figures in policies/results/pendulum.json);
* MADDPG's centralised critic beats independent DDPG on the cooperative speaker/listener task
  (toy:signal, where a critic of the speaker's own observation and action sees no effect of its message).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from policies.train import TrainSpec, train

pytestmark = pytest.mark.skipif(os.environ.get("SWARM_SLOW") != "1", reason="slow: set SWARM_SLOW=1")

ROOT = Path(__file__).resolve().parents[1]
SIGNAL = {"batch_size": 256, "hidden": [64, 64], "learning_starts": 500, "gamma": 0.95, "noise_std": 0.2}


def test_pendulum_known_answers(tmp_path: Path) -> None:
    out = tmp_path / "pendulum.json"
    cmd = [sys.executable, "-m", "policies.results.pendulum_check", "--out", str(out)]
    subprocess.run(cmd, cwd=ROOT, check=True, timeout=3600)
    res = json.loads(out.read_text())["algorithms"]
    for algo in ("sac", "ddpg", "ppo", "trpo"):
        assert res[algo]["mean_eval_return"] >= -250, (algo, res[algo])


def _signal_score(tmp_path: Path, algo: str, overrides: dict[str, object]) -> float:
    job = TrainSpec(
        env="toy:signal",
        algo=algo,
        steps=6000,
        out=tmp_path / algo,
        overrides=overrides,
        eval_every=6000,
        eval_episodes=200,
        tensorboard=False,
        progress=False,
    )
    return float(train(job)["eval_return"])


@pytest.fixture(scope="module")
def ddpg_signal_score(tmp_path_factory: pytest.TempPathFactory) -> float:
    """Independent DDPG on the signal task, trained once for both critic forms."""
    return _signal_score(tmp_path_factory.mktemp("ddpg"), "ddpg", SIGNAL)


@pytest.mark.parametrize("critic", ["heads", "shared"])
def test_maddpg_beats_independent_ddpg_on_signal(tmp_path: Path, critic: str, ddpg_signal_score: float) -> None:
    maddpg = _signal_score(tmp_path, "maddpg", {**SIGNAL, "critic": critic})
    # optimum 0; ignoring the message -1/3; measured (seed 0): maddpg heads -0.010, shared -0.011; ddpg -0.260
    assert maddpg > -0.1 and maddpg > ddpg_signal_score + 0.1, (maddpg, ddpg_signal_score)
