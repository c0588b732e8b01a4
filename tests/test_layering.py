"""Layers import downward: the physics core loads no RL or MAVLink code; the autopilot no training code."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

_PROBE = """
import importlib, json, pkgutil, sys
pkg = importlib.import_module({pkg!r})
skip = {skip!r}
for info in pkgutil.walk_packages(pkg.__path__, {pkg!r} + "."):
    if any(info.name == s or info.name.startswith(s + ".") for s in skip):
        continue
    importlib.import_module(info.name)
print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] in {banned!r})))
"""


def _loaded(pkg: str, banned: list[str], skip: list[str]) -> list[str]:
    code = _PROBE.format(pkg=pkg, banned=banned, skip=skip)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    return list(json.loads(out.stdout.strip().splitlines()[-1]))


@pytest.mark.parametrize(
    "banned", [["torch", "gymnasium", "pettingzoo", "pymavlink", "mavsdk", "policies", "autopilot", "ground_station"]]
)
def test_physics_core_imports_no_rl_or_mavlink(banned: list[str]) -> None:
    # the RL environments live in flightsim.envs and are imported on their own
    assert _loaded("flightsim", banned, skip=["flightsim.envs"]) == []


def test_autopilot_imports_no_training_code() -> None:
    assert _loaded("autopilot", ["torch", "gymnasium", "pettingzoo", "policies", "ground_station"], skip=[]) == []


def test_probe_detects_a_banned_import() -> None:
    # the probe itself must be able to fail: numpy is imported by the core
    assert "numpy" in _loaded("flightsim", ["numpy"], skip=["flightsim.envs"])
