"""``swarm train``: run folder contents, bad input as one line + exit 2, seed determinism, exact resume."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

import pytest
import torch

from policies.logger import read_metrics
from swarmcli.main import main

FAST_SAC = [
    "--set",
    "batch_size=32",
    "--set",
    "hidden=[32, 32]",
    "--set",
    "learning_starts=50",
    "--set",
    "buffer_size=2000",
]


def _train(tmp: Path, name: str, steps: int, *extra: str) -> Path:
    out = tmp / name
    args = ["train", "--env", "toy:bandit", "--algo", "sac", "--steps", str(steps), "--seed", "3", "--out", str(out)]
    assert main([*args, *FAST_SAC, "--quiet", "--eval-episodes", "2", *extra]) == 0
    return out


def _actor(run: Path) -> torch.Tensor:
    ck = torch.load(run / "checkpoint.pt", weights_only=False)
    return torch.cat([v.flatten() for v in ck["agent"]["actor"].values()])


def test_run_folder_has_config_logs_and_checkpoint(tmp_path: Path) -> None:
    run = _train(tmp_path, "r", 200, "--eval-every", "100")
    cfg = tomllib.loads((run / "config.toml").read_text())
    assert cfg["batch_size"] == 32 and cfg["run"]["algo"] == "sac" and cfg["run"]["env"] == "toy:bandit"
    meta = json.loads((run / "run.json").read_text())
    assert meta["spec"]["obs_dim"] == 2 and meta["num_agents"] == 1
    keys = read_metrics(run)
    assert [s for s, _ in keys["eval/return"]] == [100, 200]
    assert "train/steps_per_s" in keys and "loss/critic" in keys and "train/episode_return" in keys
    assert all(k.split("/")[0] in ("train", "eval", "loss") for k in keys)
    assert any((run / "tb").iterdir())  # TensorBoard events
    assert not list(run.glob("*.tmp*"))  # atomic writes leave no temp files


def test_same_seed_same_result_and_resume_matches_uninterrupted(tmp_path: Path) -> None:
    a = _train(tmp_path, "a", 300, "--no-tensorboard")
    b = _train(tmp_path, "b", 300, "--no-tensorboard")
    torch.testing.assert_close(_actor(a), _actor(b), rtol=0, atol=0)
    c = _train(tmp_path, "c", 150, "--no-tensorboard")
    assert (
        main(["train", "--resume", str(c), "--steps", "300", "--quiet", "--eval-episodes", "2", "--no-tensorboard"])
        == 0
    )
    torch.testing.assert_close(_actor(a), _actor(c), rtol=0, atol=0)
    steps = [s for s, _ in read_metrics(c)["eval/return"]]
    assert steps == sorted(steps) and steps[-1] == 300


def test_resume_keeps_the_runs_evaluation_and_checkpoint_schedule(tmp_path: Path) -> None:
    """A resumed run evaluates and checkpoints as it was started to (not at the defaults of its new
    --steps, 10 per run), unless given again."""
    run = _train(tmp_path, "s", 200, "--no-tensorboard", "--eval-every", "100", "--checkpoint-every", "100")
    schedule = json.loads((run / "run.json").read_text())["schedule"]
    assert schedule == {"eval_every": 100, "eval_episodes": 2, "checkpoint_every": 100}
    assert main(["train", "--resume", str(run), "--steps", "500", "--quiet", "--no-tensorboard"]) == 0
    assert json.loads((run / "run.json").read_text())["schedule"] == schedule
    assert [s for s, _ in read_metrics(run)["eval/return"]] == [100, 200, 300, 400, 500]
    again = ["train", "--resume", str(run), "--steps", "600", "--quiet", "--no-tensorboard", "--eval-every", "50"]
    assert main(again) == 0
    assert [s for s, _ in read_metrics(run)["eval/return"]][-2:] == [550, 600]
    bad = ["train", "--env", "toy:bandit", "--algo", "sac", "--eval-episodes", "0", "--out", str(tmp_path / "x")]
    assert main(bad) == 2


def test_ppo_resume_mid_rollout_is_exact(tmp_path: Path) -> None:
    def run(name: str, steps: int) -> Path:
        out = tmp_path / name
        argv = ["train", "--env", "toy:bandit", "--algo", "ppo", "--steps", str(steps), "--out", str(out), "--quiet"]
        assert main([*argv, "--set", "rollout_size=128", "--no-tensorboard", "--eval-episodes", "2"]) == 0
        return out

    a = run("a", 400)
    c = run("c", 200)  # 200 is not a multiple of the 128-step rollout
    assert (
        main(["train", "--resume", str(c), "--steps", "400", "--quiet", "--no-tensorboard", "--eval-episodes", "2"])
        == 0
    )
    torch.testing.assert_close(_actor(a), _actor(c), rtol=0, atol=0)


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--env", "toy:bandit", "--algo", "dqn", "--steps", "10"], "unknown --algo 'dqn'"),
        (["--env", "nope", "--algo", "sac", "--steps", "10"], "unknown environment 'nope'"),
        (["--env", "gym:NoSuchEnv-v0", "--algo", "sac", "--steps", "10"], "NoSuchEnv"),
        (["--env", "p2d", "--algo", "sac", "--steps", "10"], "needs --scenario"),
        (["--env", "p2d", "--algo", "sac", "--steps", "10", "--scenario", "missing.toml"], "scenario file not found"),
        (["--env", "toy:bandit", "--algo", "sac", "--steps", "0"], "--steps must be a positive integer"),
        (["--env", "toy:bandit", "--algo", "sac", "--steps", "ten"], "invalid int value"),
        (["--env", "toy:bandit", "--algo", "sac", "--steps", "10", "--set", "batchsize=3"], "batchsize: unknown key"),
        (["--env", "toy:bandit", "--algo", "sac", "--steps", "10", "--set", "gamma=2"], "gamma must be in"),
        (["--env", "toy:bandit-discrete", "--algo", "ddpg", "--steps", "10"], "needs continuous actions"),
        (["--env", "toy:bandit", "--algo", "sac"], "--steps N is required"),
    ],
)
def test_bad_input_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], needle: str
) -> None:
    with pytest.raises(SystemExit) if "ten" in argv else _nullctx():
        code = main(["train", *argv, "--out", str(tmp_path / "x"), "--quiet", "--no-tensorboard"])
        assert code == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_corrupt_checkpoint_on_resume_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = _train(tmp_path, "r", 60, "--no-tensorboard")
    (run / "checkpoint.pt").write_bytes(b"\x00garbage")
    assert main(["train", "--resume", str(run), "--steps", "100", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "not a readable checkpoint" in err and len(err.strip().splitlines()) == 1
    assert main(["train", "--resume", str(tmp_path / "nothing"), "--steps", "100"]) == 2


class _nullctx:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *a: object) -> None:
        return None


P2D_N6 = Path(__file__).resolve().parents[1] / "scenarios" / "p2d" / "map01_n6.toml"


@pytest.mark.skipif(not P2D_N6.exists(), reason="P2D scenarios not in this checkout")
@pytest.mark.parametrize(
    ("algo", "extra", "opts"),
    [
        # procedural worlds (a new one every episode), discrete [heading, speed] choices
        ("ppo", ["--worlds", "procedural", "--env-opt", "discrete=true", "--env-opt", "swarm_sizes=[2, 3]"],
         {"discrete": True}),
        # map 1 with the heading-only action (the form of the map-1 policies shipped before issue 15)
        ("maddpg", ["--scenario", str(P2D_N6), "--allow-test-map", "--env-opt", "speed_action=false", "--set",
                    "learning_starts=16", "--set", "batch_size=16", "--set", "hidden=[32, 32]"],
         {"speed_action": False}),
    ],
)  # fmt: skip
def test_trains_and_exports_on_p2d(tmp_path: Path, algo: str, extra: list[str], opts: dict[str, Any]) -> None:
    pytest.importorskip("flightsim.envs.p2d")
    from deploy.onnx_policy import load_policy
    from flightsim import envs

    out = tmp_path / algo
    argv = ["train", "--env", "p2d", "--algo", algo, "--steps", "64", "--out", str(out)]
    argv += ["--env-opt", "max_steps=40", "--set", "num_envs=2", "--quiet", "--no-tensorboard", "--eval-episodes", "1"]
    assert main([*argv, *extra]) == 0
    meta = json.loads((out / "run.json").read_text())
    assert (out / "scenario.toml").exists() == (meta["scenario"] is not None)
    assert main(["export", str(out), "--out", str(tmp_path / "p.onnx")]) == 0
    env = envs.make_batched("p2d", scenario=str(P2D_N6), num_envs=1, **opts)
    policy = load_policy(tmp_path / "p.onnx", env.spec)  # the spec it was trained on fits map 1
    assert policy(env.reset(seed=0)[0]).shape[0] == env.num_agents
    assert env.spec.act_dim == (1 if opts.get("speed_action") is False else 2)


@pytest.mark.skipif(not P2D_N6.exists(), reason="P2D scenarios not in this checkout")
def test_training_refuses_the_test_maps(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # map 1 under another name is still map 1: it is known by its occupancy
    copy = tmp_path / "my_map.toml"
    copy.write_text(P2D_N6.read_text())
    heldout = P2D_N6.parent / "heldout" / "held03_n6.toml"
    for scn, name in ((copy, "paper map 1"), (heldout, "held-out map 3")):
        argv = ["train", "--env", "p2d", "--algo", "ppo", "--scenario", str(scn), "--steps", "8"]
        assert main([*argv, "--out", str(tmp_path / "r"), "--quiet"]) == 2
        err = capsys.readouterr().err.strip()
        assert f"is {name}, a test map" in err and "--worlds procedural" in err and len(err.splitlines()) == 1
    argv = ["train", "--env", "p2d", "--algo", "ppo", "--worlds", "procedural", "--scenario", str(P2D_N6)]
    assert main([*argv, "--steps", "8", "--quiet"]) == 2
    assert "drop --scenario" in capsys.readouterr().err


@pytest.mark.skipif(not P2D_N6.exists(), reason="P2D scenarios not in this checkout")
def test_best_checkpoint_is_the_best_evaluation_and_exports(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    argv = ["train", "--env", "p2d", "--algo", "ppo", "--scenario", str(P2D_N6), "--steps", "96", "--out", str(out)]
    argv += ["--allow-test-map", "--env-opt", "max_steps=30", "--set", "num_envs=2"]
    argv += ["--set", "rollout_size=24", "--set", "minibatch_size=12"]
    argv += ["--eval-every", "16", "--eval-episodes", "1", "--quiet", "--no-tensorboard"]
    assert main(argv) == 0
    m = read_metrics(out)
    succ, ret, hit = dict(m["eval/success_rate"]), dict(m["eval/return"]), dict(m["eval/collision_rate"])
    assert len(succ) == 6 and all(0.0 <= v <= 1.0 for v in [*succ.values(), *hit.values()])
    # the first evaluation with the highest (success rate, return)
    best_step = max(sorted(ret), key=lambda s: (succ[s], ret[s]))
    best = torch.load(out / "best.pt", weights_only=False)
    # the CSV keeps 6 significant digits
    assert best["step"] == best_step and best["eval"]["eval/return"] == pytest.approx(ret[best_step], rel=1e-5)
    assert main(["export", str(out), "--checkpoint", "best", "--out", str(tmp_path / "b.onnx")]) == 0
    side = json.loads((tmp_path / "b.onnx.json").read_text())
    assert side["checkpoint"] == "best" and side["checkpoint_step"] == best_step
    (out / "best.pt").unlink()
    capsys.readouterr()
    assert main(["export", str(out), "--checkpoint", "best", "--out", str(tmp_path / "c.onnx")]) == 2
    err = capsys.readouterr().err.strip()
    assert "no best.pt" in err and len(err.splitlines()) == 1
