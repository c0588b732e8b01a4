"""swarm compare's Ray path against a local Ray instance started by the test (skipped without Ray)."""

from __future__ import annotations

import importlib.util
import os
import secrets
import subprocess
import sys
from pathlib import Path

import pytest

from experiments.study import is_done, load_preset, plan, run_study

# ray itself is imported by the study code only, after the fixture has set the auth token it reads
pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("ray") is None, reason="Ray is not installed (optional: pip install 'uavswarm[ray]')"
)

_HEAD = """
import sys, ray
ctx = ray.init(num_cpus=1, include_dashboard=False, logging_level="ERROR")
print(ctx.address_info["gcs_address"], flush=True)
sys.stdin.read()  # until the test closes our stdin
ray.shutdown()
"""


@pytest.fixture
def ray_cluster(monkeypatch: pytest.MonkeyPatch) -> object:
    """A one-CPU local Ray cluster in a child process; yields its address. Token auth on (a token
    shared with the driver through the environment), no dashboard, no usage reporting."""
    env = {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(16), "RAY_USAGE_STATS_ENABLED": "0"}
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    head = subprocess.Popen(
        [sys.executable, "-c", _HEAD], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=dict(os.environ)
    )
    try:
        assert head.stdout is not None
        address = head.stdout.readline().strip()
        assert address, "the Ray head did not start"
        yield address
    finally:
        assert head.stdin is not None
        head.stdin.close()
        try:
            head.wait(timeout=60)
        except subprocess.TimeoutExpired:
            head.kill()


def test_cells_run_as_ray_tasks(ray_cluster: str, tmp_path: Path) -> None:
    units = [u for u in plan(load_preset("tiny")) if u.env == "p2d" and u.algo == "ddpg" and u.size == 6]
    assert [u.kind for u in units] == ["train", "eval"]
    r = run_study(units, tmp_path, ray_address=ray_cluster, progress=False)
    assert r.failed == {} and r.ran == 2
    assert all(is_done(tmp_path, u) for u in units)
    assert (tmp_path / units[0].key / "policy.onnx").stat().st_size > 0
    assert (tmp_path / units[1].key / "trajectories.npz").stat().st_size > 0
