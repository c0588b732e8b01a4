"""STATUSTEXT: a vehicle's texts as MAVLink 2 STATUSTEXT messages, long ones in chunks.

STATUSTEXT's ``text`` holds 50 characters. A longer text goes out as consecutive chunks of 50 with
the MAVLink 2 extension fields ``id`` (the same for every chunk of one text) and ``chunk_seq``
(0, 1, ...), as PX4 (v1.15, mavlink streams/STATUSTEXT.hpp) sends its log messages and as MAVProxy
and QGroundControl reassemble them. Following the MAVLink spec, ``id`` is 0 for a text that fits in
one message ("the only chunk": a receiver shows it at once) and 1..65535 (wrapping, never 0) for a
chunked text; a receiver knows the last chunk by a NUL in its text, so a chunked text whose length
is a multiple of 50 ends with an empty chunk. Texts are ASCII (other characters become '?').
"""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import common as mavlink

CHUNK_CHARS = 50
"""Characters in one STATUSTEXT."""


class StatusTexts:
    """Turns texts into STATUSTEXT messages; numbers the chunked ones (one counter per vehicle)."""

    def __init__(self) -> None:
        self._last_id = 0

    def messages(self, severity: int, text: str) -> list[Any]:
        """The STATUSTEXT message(s) of one text (module docstring)."""
        raw = text.encode("ascii", errors="replace")
        if len(raw) <= CHUNK_CHARS:
            return [mavlink.MAVLink_statustext_message(severity, raw, 0, 0)]
        self._last_id = self._last_id % 0xFFFF + 1
        chunks = [raw[k : k + CHUNK_CHARS] for k in range(0, len(raw), CHUNK_CHARS)]
        if len(chunks[-1]) == CHUNK_CHARS:
            chunks.append(b"")  # the terminating NUL
        return [mavlink.MAVLink_statustext_message(severity, c, self._last_id, k) for k, c in enumerate(chunks)]
