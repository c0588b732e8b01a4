"""Kept evaluation weights (evals/), export of one of them, and choosing among them on validation episodes."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from flightsim.envs.api import BatchStep, SpaceSpec
from policies.checkpoint_select import periodic_candidates, select_checkpoint
from policies.logger import read_metrics
from policies.train import agent_from_run, eval_steps, eval_weights_path, evaluate, evaluate_policy, make_env
from swarmcli.main import main

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

from select_checkpoint import main as select_main  # noqa: E402

SAC = ["--set", "batch_size=32", "--set", "hidden=[32, 32]", "--set", "learning_starts=50", "--set", "buffer_size=2000"]


def _train(out: Path, steps: int, *extra: str) -> Path:
    argv = ["train", "--env", "toy:bandit", "--algo", "sac", "--steps", str(steps), "--seed", "3", "--out", str(out)]
    argv += ["--eval-every", "100", "--eval-episodes", "4", "--quiet", "--no-tensorboard", *SAC, *extra]
    assert main(argv) == 0
    return out


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _train(tmp_path_factory.mktemp("sel") / "run", 400)


def test_every_evaluation_keeps_its_weights(run: Path) -> None:
    assert eval_steps(run) == [100, 200, 300, 400]
    ret = dict(read_metrics(run)["eval/return"])
    for step in eval_steps(run):
        ck = torch.load(eval_weights_path(run, step), weights_only=False)
        assert ck["step"] == step and ck["eval"]["eval/return"] == pytest.approx(ret[step], rel=1e-5)
    best = torch.load(run / "best.pt", weights_only=False)
    kept = torch.load(eval_weights_path(run, best["step"]), weights_only=False)
    for k, v in best["actor"].items():
        torch.testing.assert_close(kept["actor"][k], v, rtol=0, atol=0)
    # the last evaluation ran at the end of training: its weights are the last checkpoint's actor
    last, _ = agent_from_run(run, "last")
    at_400, meta = agent_from_run(run, "400")
    assert meta["checkpoint"] == "eval" and meta["checkpoint_step"] == 400
    kept_400 = at_400.export_module().state_dict()
    for k, v in last.export_module().state_dict().items():
        torch.testing.assert_close(kept_400[k], v, rtol=0, atol=0, msg=k)


def test_export_of_an_evaluations_weights(run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["export", str(run), "--checkpoint", "200", "--out", str(tmp_path / "p.onnx")]) == 0
    side = json.loads((tmp_path / "p.onnx.json").read_text())
    assert side["checkpoint"] == "eval" and side["checkpoint_step"] == 200
    capsys.readouterr()
    assert main(["export", str(run), "--checkpoint", "250", "--out", str(tmp_path / "q.onnx")]) == 2
    err = capsys.readouterr().err.strip()
    assert "no evaluation weights at step 250 (kept: 100, 200, 300, 400)" in err and len(err.splitlines()) == 1
    with pytest.raises(SystemExit) as exc:
        main(["export", str(run), "--checkpoint", "latest"])
    assert exc.value.code == 2 and "expected 'last', 'best' or an evaluation's env step" in capsys.readouterr().err


def test_no_eval_weights(tmp_path: Path) -> None:
    run = _train(tmp_path / "n", 200, "--no-eval-weights")
    assert eval_steps(run) == [] and (run / "best.pt").is_file()


def test_resume_drops_the_evaluations_after_its_checkpoint(tmp_path: Path) -> None:
    run = _train(tmp_path / "r", 200, "--checkpoint-every", "100")
    # as if the run had evaluated at 250 and been killed before its next checkpoint
    shutil.copy(eval_weights_path(run, 200), eval_weights_path(run, 250))
    assert main(["train", "--resume", str(run), "--steps", "300", "--quiet", "--no-tensorboard"]) == 0
    assert eval_steps(run) == [100, 200, 300]


def test_a_broken_candidate_is_not_chosen_and_scores_its_known_return(run: Path, tmp_path: Path) -> None:
    """Bandit reward -|a - 0.8 x|^2 with x uniform on [-1, 1]^2: an actor pinned at a = (1, 1) earns
    -2 (1 + 0.64 / 3) = -2.427 on average, far below a trained one's."""
    run = Path(shutil.copytree(run, tmp_path / "copy"))
    top = [s for s, _ in periodic_candidates(run, 2)]
    assert len(top) == 2 and set(top) <= {100, 200, 300, 400}
    broken = top[0]
    ck = torch.load(eval_weights_path(run, broken), weights_only=False)
    names = list(ck["actor"])
    w, b = names[-2], names[-1]  # the output layer's weight and bias
    ck["actor"][w] = torch.zeros_like(ck["actor"][w])
    ck["actor"][b] = torch.full_like(ck["actor"][b], 20.0)  # tanh(20) = 1: a = (1, 1)
    torch.save(ck, eval_weights_path(run, broken))
    res = select_checkpoint(run, top=2, episodes=400, seed=11)
    rows = {c["step"]: c for c in res["candidates"]}
    assert sorted(rows) == sorted(top) and res["chosen"] == top[1]
    assert rows[broken]["validation"]["eval/return"] == pytest.approx(-2.427, abs=0.15)
    # the same validation episodes as evaluate() on a fresh env with that seed
    agent, _ = agent_from_run(run, str(top[1]))
    direct = evaluate(agent, make_env("toy:bandit", 1), 400, seed=11)
    assert rows[top[1]]["validation"]["eval/return"] == pytest.approx(direct["eval/return"], rel=1e-9)


def test_the_script_writes_selection_json(run: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert select_main([str(run), "--top", "3", "--episodes", "20", "--quiet"]) == 0
    out = capsys.readouterr().out
    sel = json.loads((run / "selection.json").read_text())
    assert len(sel["candidates"]) == 3 and f"chosen: {sel['chosen']}" in out and "| step |" in out
    assert select_main([str(tmp_path / "nowhere"), "--quiet"]) == 2
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "run.json").write_text("{}")
    assert select_main([str(tmp_path / "empty"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "no kept evaluation weights" in err[1]


class _TwoLengths:
    """Two copies of one agent: copy 0's episodes last 1 step and earn 0, copy 1's last 5 and earn 1 in all."""

    num_envs, num_agents = 2, 1

    def __init__(self) -> None:
        self.spec = SpaceSpec(env="toy", obs_dim=1, act_dim=1, discrete=False, n_choices=0,
                              obs_names=("x",), act_names=("a",))  # fmt: skip
        self.t = [0, 0]

    def reset(self, seed: int | None = None) -> np.ndarray:
        self.t = [0, 0]
        return np.zeros((2, 1, 1), dtype=np.float32)

    def step(self, actions: np.ndarray) -> BatchStep:
        self.t = [t + 1 for t in self.t]
        done = np.array([[True], [self.t[1] == 5]])
        rew = np.array([[0.0], [0.2]], dtype=np.float32)
        if self.t[1] == 5:
            self.t[1] = 0
        return BatchStep(obs=np.zeros((2, 1, 1), dtype=np.float32), rewards=rew, terminated=done,
                         truncated=np.zeros((2, 1), bool), active=np.ones((2, 1), bool), info={})  # fmt: skip


def test_evaluation_over_copies_takes_each_copys_share() -> None:
    """Four episodes over two copies: two of each (mean return 0.5, mean length 3), not the first four
    to end (copy 0's four one-step episodes: 0 and 1)."""
    env = _TwoLengths()
    row = evaluate_policy(lambda obs: np.zeros((len(obs), 1)), env.spec, env, episodes=4, seed=0)
    assert row["eval/return"] == pytest.approx(0.5) and row["eval/length"] == pytest.approx(3.0)
    row = evaluate_policy(lambda obs: np.zeros((len(obs), 1)), env.spec, env, episodes=3, seed=0)
    assert row["eval/return"] == pytest.approx(2 / 3)  # copy 1 flies (3 + 1) // 2 = 2 of them
