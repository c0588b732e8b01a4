"""Run folders: runs/<scenario>__<algo>__<seed>__<time>/, findable again by name."""

from __future__ import annotations

import time
from pathlib import Path

RUNS_ROOT = Path("runs")


def new_run_dir(scenario: str, algo: str, seed: int, root: Path = RUNS_ROOT) -> Path:
    """A fresh run folder path (not yet created) named for what ran and when (UTC)."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    base = root / f"{scenario}__{algo}__{seed}__{stamp}"
    path, k = base, 1
    while path.exists():
        k += 1
        path = base.with_name(f"{base.name}-{k}")
    return path
