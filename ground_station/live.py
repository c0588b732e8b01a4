"""Live terminal view of a flight: per UAV checkpoint progress, mode, altitude, speed, state.

On a TTY the table is redrawn in place (cursor up over the previous table, ANSI erase); otherwise
one summary line is printed every ``period_s`` of wall time, so logs and CI output stay readable.
"""

from __future__ import annotations

import sys
import time
from typing import Any, TextIO


def render_table(rows: list[dict[str, Any]], sim_time_s: float, title: str = "") -> str:
    """The table as text: one header line, one line per UAV (rows as GroundStation.rows() gives them)."""
    head = f"{title}  t={sim_time_s:7.1f} s" if title else f"t={sim_time_s:7.1f} s"
    lines = [head, f"{'UAV':>3}  {'progress':>8}  {'mode':<10} {'alt m':>7} {'speed m/s':>9} {'t s':>7}  state"]
    for r in rows:
        lines.append(
            f"{r['uav']:>3}  {r['progress']:>8}  {r['mode']:<10} {r['alt_m']:7.1f} {r['speed_m_s']:9.1f} "
            f"{r['t_s']:7.1f}  {r['state']}"
        )
    return "\n".join(lines)


def render_line(rows: list[dict[str, Any]], sim_time_s: float) -> str:
    """One line for non-TTY output: t, then per UAV 'id:progress/mode/alt/state'."""
    parts = [f"{r['uav']}:{r['progress']} {r['mode']} {r['alt_m']:.0f}m {r['state']}" for r in rows]
    return f"t={sim_time_s:.1f}s | " + " | ".join(parts)


class LiveView:
    """Refreshes at most every ``refresh_s`` (TTY) or prints a line every ``period_s`` (not a TTY)."""

    def __init__(
        self, stream: TextIO | None = None, tty: bool | None = None, refresh_s: float = 0.25, period_s: float = 5.0
    ) -> None:
        self.stream = stream if stream is not None else sys.stdout
        self.tty = self.stream.isatty() if tty is None else tty
        self.refresh_s = refresh_s
        self.period_s = period_s
        self._last_wall_s = -1e18
        self._lines = 0

    def update(self, rows: list[dict[str, Any]], sim_time_s: float, title: str = "", force: bool = False) -> bool:
        """Draw if due (or forced); returns whether something was written."""
        now = time.monotonic()
        if not force and now - self._last_wall_s < (self.refresh_s if self.tty else self.period_s):
            return False
        self._last_wall_s = now
        if self.tty:
            text = render_table(rows, sim_time_s, title)
            up = f"\x1b[{self._lines}F\x1b[J" if self._lines else ""
            self.stream.write(up + text + "\n")
            self._lines = text.count("\n") + 1
        else:
            self.stream.write(render_line(rows, sim_time_s) + "\n")
        self.stream.flush()
        return True
