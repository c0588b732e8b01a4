"""Shared fixtures: the repository root and shipped scenarios."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"


@pytest.fixture
def course3d_path() -> Path:
    return SCENARIOS / "course3d.toml"
