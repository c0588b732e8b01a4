"""policies.critic_check / scripts/critic_check.py: the critic's Q beside Monte-Carlo returns."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from policies.critic_check import critic_vs_returns, discounted_returns, kept_steps
from policies.train import TrainSpec, agent_from_run, make_env, train

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

from critic_check import main  # noqa: E402


def _train(out: Path, env: str, algo: str, steps: int, **overrides: object) -> Path:
    opts = {"num_agents": 2} if env == "toy:signal" else {}
    train(TrainSpec(env=env, algo=algo, steps=steps, out=out, overrides=dict(overrides), env_options=opts,
                    eval_episodes=2, progress=False, tensorboard=False))  # fmt: skip
    return out


def test_discounted_returns_and_the_cut_tail() -> None:
    np.testing.assert_allclose(discounted_returns(np.ones(3), 0.5), [1.75, 1.5, 1.0])
    np.testing.assert_allclose(discounted_returns(np.array([1.0]), 0.5, tail=2.0), [2.0])
    assert kept_steps(1000, cut=True, gamma=0.99) == 700  # ceil(3 / 0.01) steps of unknown tail
    assert kept_steps(1000, cut=False, gamma=0.99) == 1000
    assert kept_steps(10, cut=True, gamma=0.99) == 0


@pytest.fixture(scope="module")
def ddpg_bandit(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cc") / "ddpg"
    return _train(out, "toy:bandit", "ddpg", 1500, batch_size=32, hidden=[32, 32], learning_starts=100)


def test_a_trained_critic_matches_the_bandit_reward(ddpg_bandit: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # one-step episodes: G = r, so a critic that learned the reward has no bias
    assert main([str(ddpg_bandit), "--episodes", "200", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["pairs"] == 200 and res["episodes"] == 200 and res["step"] == 1500
    assert abs(res["bias"]) < 0.05 and res["corr"] > 0.3
    assert res["phases"][0]["pairs"] == 200 and res["phases"][1]["pairs"] == 0 and res["phases"][1]["bias"] is None


def test_an_offset_critic_shows_its_offset(ddpg_bandit: Path) -> None:
    agent, meta = agent_from_run(ddpg_bandit)
    with torch.no_grad():
        last = [m for m in agent.critic.modules() if hasattr(m, "bias") and m.bias is not None][-1]
        last.bias += 1.0
    res = critic_vs_returns(agent, make_env("toy:bandit", 2), 100, seed=5)
    assert res["pairs"] == 100
    assert abs(res["bias"] - 1.0) < 0.05


def test_maddpg_pairs_every_agent_step(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = _train(tmp_path / "m", "toy:signal", "maddpg", 400, batch_size=32, hidden=[16], learning_starts=100)
    assert main([str(run), "--episodes", "5", "--copies", "2", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    # two-step episodes, both agents act at both steps; the run's gamma (MADDPG's default 0.95)
    # (two copies reset at the same step: the last step may finish one episode more than asked)
    assert res["episodes"] in (5, 6) and res["pairs"] == res["episodes"] * 2 * 2
    assert res["gamma"] == 0.95


def test_a_run_without_a_q_critic_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = _train(tmp_path / "p", "toy:bandit", "ppo", 256, rollout_size=128)
    assert main([str(run)]) == 2
    assert "ppo has no Q critic" in capsys.readouterr().err
    assert main([str(tmp_path / "nothing")]) == 2
    assert "not a training run folder" in capsys.readouterr().err
