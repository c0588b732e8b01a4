"""Numbers in reports and tables: one formatter for every report (simulate, fly, the study's tables)."""

from __future__ import annotations

import math

MISSING = "–"
"""What a missing or non-finite value reads as in a table."""


def fmt(x: float | None, spec: str) -> str:
    """``format(x, spec)``, or :data:`MISSING` for None, NaN and +-inf."""
    return MISSING if x is None or not math.isfinite(x) else format(x, spec)


__all__ = ["MISSING", "fmt"]
