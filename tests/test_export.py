"""``swarm export``: ONNX matches torch, the sidecar describes the spec, mismatches and corrupt files are refused."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from deploy.onnx_policy import PolicyFileError, PolicySpecError, load_policy
from policies.train import agent_from_run
from swarmcli.main import main


def _run(tmp: Path, algo: str, env: str, *sets: str) -> Path:
    out = tmp / algo
    argv = ["train", "--env", env, "--algo", algo, "--steps", "300", "--out", str(out), "--quiet", "--no-tensorboard"]
    extra = [x for s in sets for x in ("--set", s)]
    assert main([*argv, *extra, "--eval-episodes", "1"]) == 0
    return out


@pytest.mark.parametrize(
    ("algo", "env", "sets"),
    [
        ("sac", "toy:bandit", ("batch_size=32", "hidden=[32, 32]", "learning_starts=50")),
        ("ppo", "toy:bandit", ("rollout_size=128", "obs_norm=true")),
        ("trpo", "toy:bandit-discrete", ("rollout_size=128",)),
        ("maddpg", "toy:signal", ("batch_size=32", "hidden=[32, 32]", "learning_starts=50")),
    ],
)
def test_onnx_matches_torch_on_1000_observations(tmp_path: Path, algo: str, env: str, sets: tuple[str, ...]) -> None:
    run = _run(tmp_path, algo, env, *sets)
    onnx_path = tmp_path / "policy.onnx"
    assert main(["export", str(run), "--out", str(onnx_path)]) == 0
    meta = json.loads((tmp_path / "policy.onnx.json").read_text())
    assert meta["algo"] == algo and meta["env"] == env and meta["spec"]["env"] == env
    assert meta["run_dir"] == str(run.resolve()) and "scenario" in meta

    agent, run_meta = agent_from_run(run)
    policy = load_policy(onnx_path, run_meta["spec"])
    obs = np.random.default_rng(0).uniform(-3, 3, (1000, meta["spec"]["obs_dim"])).astype(np.float32)
    with torch.no_grad():
        ref = agent.export_module()(torch.from_numpy(obs)).numpy()
    got = policy(obs)
    assert got.shape == ref.shape
    if meta["spec"]["discrete"]:
        assert got.dtype == np.int64 and np.array_equal(got, ref)
    else:
        np.testing.assert_allclose(got, ref, atol=1e-5, rtol=0)
        assert np.abs(got).max() <= 1.0
    assert policy(obs[0]).shape == (meta["spec"]["act_dim"],)


def test_spec_mismatch_and_corrupt_files_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = _run(tmp_path, "ddpg", "toy:bandit", "batch_size=32", "hidden=[16]", "learning_starts=50")
    onnx_path = tmp_path / "p.onnx"
    assert main(["export", str(run), "--out", str(onnx_path)]) == 0
    spec = json.loads((tmp_path / "p.onnx.json").read_text())["spec"]
    with pytest.raises(PolicySpecError, match=r"obs_dim: policy has 2, environment has 5"):
        load_policy(onnx_path, {**spec, "obs_dim": 5})
    with pytest.raises(PolicySpecError, match="env: policy has 'toy:bandit', environment has 'p2d'"):
        load_policy(onnx_path, {**spec, "env": "p2d"})
    from flightsim.envs.api import SpaceSpec

    load_policy(onnx_path, SpaceSpec(env="toy:bandit", obs_dim=2, act_dim=2, discrete=False))  # fits

    blob = onnx_path.read_bytes()
    onnx_path.write_bytes(blob[: len(blob) // 2])
    with pytest.raises(PolicyFileError, match="sha256"):
        load_policy(onnx_path)
    (tmp_path / "p.onnx.json").write_text("{not json")
    with pytest.raises(PolicyFileError, match="not valid JSON"):
        load_policy(onnx_path)

    (run / "checkpoint.pt").write_bytes(b"junk")
    capsys.readouterr()
    assert main(["export", str(run), "--out", str(tmp_path / "q.onnx")]) == 2
    err = capsys.readouterr().err
    assert "not a readable checkpoint" in err and len(err.strip().splitlines()) == 1
    assert main(["export", str(tmp_path / "missing")]) == 2


def test_onnx_policy_loads_and_runs_without_torch(tmp_path: Path) -> None:
    """The autopilot side: onnxruntime + numpy only (torch made unimportable in a fresh interpreter)."""
    import subprocess
    import sys

    run = _run(tmp_path, "ddpg", "toy:bandit", "batch_size=32", "hidden=[16]", "learning_starts=50")
    assert main(["export", str(run), "--out", str(tmp_path / "p.onnx")]) == 0
    code = (
        "import sys; sys.modules['torch'] = None\n"
        "import numpy as np\n"
        "from deploy.onnx_policy import load_policy\n"
        f"p = load_policy({str(tmp_path / 'p.onnx')!r}, {{'env': 'toy:bandit', 'obs_dim': 2, 'act_dim': 2, "
        "'discrete': False})\n"
        "print(p(np.zeros((3, 2), np.float32)).shape)\n"
    )
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "(3, 2)"
