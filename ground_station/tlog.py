"""Telemetry logs in the standard tlog format: per frame an 8-byte big-endian timestamp (Unix
microseconds, wall clock) then the raw MAVLink frame, as QGroundControl and MAVProxy write them;
pymavlink's ``mavutil.mavlink_connection("flight.tlog")`` and ``mavlogdump.py`` read them."""

from __future__ import annotations

import struct
import time
from pathlib import Path
from types import TracebackType

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Append frames to a tlog file; frames are buffered and flushed on :meth:`close`."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "wb")  # noqa: SIM115 - closed by close()
        self.frames = 0

    def write(self, frame: bytes, time_us: int | None = None) -> None:
        """One raw MAVLink frame (as received or sent), stamped time_us (default now)."""
        t = int(time.time() * 1e6) if time_us is None else int(time_us)
        self._fh.write(_STAMP.pack(t) + bytes(frame))
        self.frames += 1

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: type[BaseException] | BaseException | TracebackType | None) -> None:
        self.close()
