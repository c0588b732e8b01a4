"""Bundled JSBSim data: this folder is the JSBSim root (aircraft/, engine/, systems/)."""

from __future__ import annotations

from functools import cache
from pathlib import Path

MODELS_ROOT = Path(__file__).resolve().parent
"""The JSBSim root directory passed to FGFDMExec(root_dir=...)."""


@cache
def aircraft_model_names() -> tuple[str, ...]:
    """Names of the bundled aircraft models (aircraft/NAME/NAME.xml)."""
    folder = MODELS_ROOT / "aircraft"
    if not folder.is_dir():
        return ()
    return tuple(sorted(p.name for p in folder.iterdir() if (p / f"{p.name}.xml").is_file()))
