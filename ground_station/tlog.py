"""Telemetry logs in the standard tlog format: per frame an 8-byte big-endian timestamp (Unix
microseconds) then the raw MAVLink frame, as QGroundControl and MAVProxy write them; pymavlink's
``mavutil.mavlink_connection("flight.tlog")``, ``mavlogdump.py`` and ``mavflightmodes.py`` read them.

Timestamps are **simulated time** (:meth:`TlogWriter.write_sim`): the wall clock when the log was
opened (:attr:`TlogWriter.base_unix_us`, so the stamps read as dates) plus the simulated seconds of the
frame, as a lockstep PX4 SITL log runs on simulated time. Durations in the log are then true
whatever ``--speedup`` the flight ran at (or however slowly a loaded machine ran it). The wall clock
is kept in a record of its own: a SYSTEM_TIME frame of the ground station (sysid 255, compid 190,
MAV_COMP_ID_MISSIONPLANNER) at the start and once per simulated second (:data:`WALL_RECORD_S`), with
``time_unix_usec`` = the wall clock when it was written and ``time_boot_ms`` = the simulated time of
its stamp (``mavlogdump.py --types SYSTEM_TIME`` lists them). These frames are written to the log
only, never sent.
"""

from __future__ import annotations

import math
import struct
import time
from pathlib import Path
from types import TracebackType

from pymavlink.dialects.v20 import common as M

_STAMP = struct.Struct(">Q")
WALL_RECORD_S = 1.0
"""Simulated seconds between two SYSTEM_TIME wall-clock records."""
GCS_SYSID = 255
GCS_COMPID = int(M.MAV_COMP_ID_MISSIONPLANNER)


FLUSH_FRAMES = 2000
"""Frames between two flushes at most (besides one per simulated second, :data:`WALL_RECORD_S`)."""


class TlogWriter:
    """Append frames to a tlog file. Flush policy: the file is flushed to the OS with every SYSTEM_TIME
    record (once per simulated second), every FLUSH_FRAMES frames, and on :meth:`close`; a process killed
    with SIGKILL leaves a log readable up to the last flush (at most a second of simulated time lost, and
    a cut last frame that readers skip). Nothing is fsynced: the OS has the data, a power cut may not."""

    def __init__(self, path: str | Path, wall_record_s: float | None = WALL_RECORD_S) -> None:
        """wall_record_s: simulated seconds between SYSTEM_TIME wall-clock records (None: none)."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "wb")  # noqa: SIM115 - closed by close()
        self.frames = 0
        self.base_unix_us = int(time.time() * 1e6)
        """Stamp of simulated time 0: the wall clock when the log was opened, Unix us."""
        self.wall_record_s = wall_record_s
        self._next_record_s = -math.inf
        self._mav = M.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)

    def write(self, frame: bytes, time_us: int | None = None) -> None:
        """One raw MAVLink frame (as received or sent), stamped time_us (default: the wall clock now)."""
        t = int(time.time() * 1e6) if time_us is None else int(time_us)
        self._fh.write(_STAMP.pack(t) + bytes(frame))
        self.frames += 1
        if self.frames % FLUSH_FRAMES == 0:
            self._fh.flush()

    def write_sim(self, frame: bytes, sim_time_s: float) -> None:
        """One raw MAVLink frame stamped with simulated time (module docstring); a SYSTEM_TIME record of
        the wall clock goes first when one is due."""
        stamp_us = self.base_unix_us + int(round(sim_time_s * 1e6))
        if self.wall_record_s is not None and sim_time_s >= self._next_record_s:
            rec = M.MAVLink_system_time_message(int(time.time() * 1e6), int(sim_time_s * 1000) & 0xFFFFFFFF)
            self.write(rec.pack(self._mav), stamp_us)
            self._mav.seq = (self._mav.seq + 1) % 256
            k = math.floor(sim_time_s / self.wall_record_s) + 1
            self._next_record_s = k * self.wall_record_s
            self._fh.flush()  # once per simulated second: a killed run's log ends at most a second early
        self.write(frame, stamp_us)

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: type[BaseException] | BaseException | TracebackType | None) -> None:
        self.close()
