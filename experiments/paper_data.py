"""The paper's reported numbers (Tables 4-7, A1-A7) as data: ``experiments/paper/*.csv``.

See ``experiments/paper/README.md`` for where each file comes from. Values parse to ``int``
(the ``uav`` and ``map`` columns), ``float`` (numbers) or ``str`` (names, the ``table`` column
of p2d_ohp included, and the marks ``X`` for crashed and ``∞`` for stuck)::

    t = load_table("table5")
    t.value("act_s", algo="ddpg")      # 1241.34
    load_table("tableA3").value("time_s", algo="sac", uav=3)   # '∞'
"""

from __future__ import annotations

import csv
import functools
from dataclasses import dataclass
from pathlib import Path

PAPER_DIR = Path(__file__).resolve().parent / "paper"
"""Folder of the paper's tables as CSV files."""

Value = int | float | str

TABLES: dict[str, str] = {
    "table4": "Table 4: P2D, 6-UAV swarm, time and steps per UAV (mean ± std over 6 runs)",
    "tableA3": "Table A3: P2D, 10-UAV swarm, time and steps per UAV",
    "tableA4": "Table A4: P2D, 20-UAV swarm, time and steps per UAV",
    "p2d_ohp": "OHP (%) of Tables 4, A3 and A4",
    "table5": "Table 5: U3D, average time to complete, OHP (%), average reward (mean ± std)",
    "table6": "Table 6: U3D, total distance covered, distance to goal, average velocity (mean ± std)",
    "table7": "Table 7: training process in P2D and U3D",
    "tableA1": "Table A1: U3D, time to reach each checkpoint (s)",
    "tableA2": "Table A2: U3D, distance flown per checkpoint section",
    "tableA5": "Table A5: P2D, final distance to goal per map",
    "tableA6": "Table A6: P2D, total distance covered per map",
    "tableA7": "Table A7: P2D, average velocity per map",
}
"""Every table shipped: file stem -> what it holds."""

MARKS = ("X", "∞")
"""Non-numeric entries: 'X' a crashed UAV, '∞' a UAV stuck until the episode ended."""

_INT_COLUMNS = ("uav", "map")
_STR_COLUMNS = ("table", "algo", "env", "checkpoint")  # names, even where they look like numbers ('4')


class PaperDataError(ValueError):
    """A paper table is missing or a lookup does not match exactly one row."""


def _parse(column: str, text: str) -> Value:
    if text in MARKS or column in _STR_COLUMNS:
        return text
    if column in _INT_COLUMNS:
        return int(text)
    try:
        return float(text)
    except ValueError:
        return text


@dataclass(frozen=True)
class PaperTable:
    """One table: its column names and rows (column -> value)."""

    name: str
    columns: tuple[str, ...]
    rows: tuple[dict[str, Value], ...]

    def where(self, **match: Value) -> list[dict[str, Value]]:
        """Rows whose columns equal every given value."""
        return [r for r in self.rows if all(r.get(k) == v for k, v in match.items())]

    def value(self, column: str, **match: Value) -> Value:
        """The value in ``column`` of the one row matching ``match``; PaperDataError unless exactly one."""
        if column not in self.columns:
            raise PaperDataError(f"{self.name}: no column {column!r}; columns: {', '.join(self.columns)}")
        rows = self.where(**match)
        if len(rows) != 1:
            raise PaperDataError(f"{self.name}: {len(rows)} rows match {match} (expected one)")
        return rows[0][column]

    def number(self, column: str, **match: Value) -> float | None:
        """As :meth:`value`, but None for the marks and missing rows (for numeric comparisons)."""
        rows = self.where(**match)
        if len(rows) != 1:
            return None
        v = rows[0].get(column)
        return float(v) if isinstance(v, int | float) else None


@functools.lru_cache(maxsize=32)
def load_table(name: str, folder: Path = PAPER_DIR) -> PaperTable:
    """Read ``<folder>/<name>.csv`` (``name`` one of :data:`TABLES` for the shipped folder)."""
    path = Path(folder) / f"{name}.csv"
    if not path.is_file():
        raise PaperDataError(f"paper table not found: {path} (expected one of: {', '.join(TABLES)})")
    with path.open(newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        header = tuple(next(reader))
        rows = []
        for line, raw in enumerate(reader, start=2):
            if len(raw) != len(header):
                raise PaperDataError(f"{path}:{line}: {len(raw)} fields, expected {len(header)}")
            rows.append({c: _parse(c, v) for c, v in zip(header, raw, strict=True)})
    return PaperTable(name=name, columns=header, rows=tuple(rows))


def load_all(folder: Path = PAPER_DIR) -> dict[str, PaperTable]:
    """Every shipped table by name."""
    return {name: load_table(name, folder) for name in TABLES}
