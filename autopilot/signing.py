"""MAVLink 2 message signing (https://mavlink.io/en/guide/message_signing.html), per link.

A signed frame has incompat flag 0x01 and 13 more bytes: link id (1), timestamp (6, little endian,
10 us units since 2015-01-01 00:00 GMT), signature (6) = the first 48 bits of
SHA-256(secret key + the frame up to and including the timestamp). :class:`LinkSigning` holds one
link's 32-byte key and state, as the C library and PX4 / ArduPilot keep it:

* outgoing: every frame signed with this link's id and a timestamp that grows by at least 1 per frame
  (the wall clock, or one more than the last timestamp sent or accepted, whichever is larger);
* incoming (:meth:`LinkSigning.check`): the signature must match; a stream (link id, sysid, compid)
  must never go back or repeat a timestamp (replays are rejected); a stream not seen before is
  accepted only when its timestamp is at most a minute behind ours. Stream timestamps are updated only
  by frames whose signature is good (a forged frame cannot lock a stream out). Unsigned frames are
  refused except the ids in :data:`UNSIGNED_OK` (HEARTBEAT, RADIO_STATUS: what the spec lets a link
  accept unsigned; ArduPilot accepts RADIO_STATUS unsigned, PX4 a similar short list).

Keys: :func:`load_keys` reads a key file (one key per line for vehicles 1, 2, ...; a single key for all):
64 hex digits are the key itself, any other line is a passphrase whose SHA-256 is the key (as
MAVProxy's ``signing setup PASSPHRASE``). This module knows nothing of vehicles.
"""

from __future__ import annotations

import hashlib
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

KEY_BYTES = 32
IFLAG_SIGNED = 0x01
SIGNATURE_BYTES = 13
EPOCH_UNIX_S = 1420070400
"""2015-01-01 00:00:00 GMT, the signing timestamps' epoch, in Unix seconds."""
TICKS_PER_S = 100_000
"""Signing timestamp units (10 us) per second."""
NEW_STREAM_WINDOW_TICKS = 60 * TICKS_PER_S
"""A new stream's first timestamp may be this far behind ours (one minute, per the spec)."""
UNSIGNED_OK = frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_RADIO_STATUS})
"""Message ids accepted unsigned on a signed link (they command nothing)."""


class SigningKeyError(ValueError):
    """A key file that cannot be used; the text is one line naming the file and the problem."""


def timestamp_now(clock: Callable[[], float] = time.time) -> int:
    """The signing timestamp of the wall clock now (10 us units since 2015)."""
    return max(0, int((clock() - EPOCH_UNIX_S) * TICKS_PER_S))


def key_from_text(line: str) -> bytes:
    """A key from one line: 64 hex digits, or a passphrase (its SHA-256)."""
    s = line.strip()
    if len(s) == 2 * KEY_BYTES:
        try:
            return bytes.fromhex(s)
        except ValueError:
            pass
    return hashlib.sha256(s.encode()).digest()


def load_keys(path: str | Path) -> list[bytes]:
    """The keys of a key file (module docstring), in order; SigningKeyError with a one-line reason."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"{p}: {exc.strerror or exc}") from None
    if len(data) == KEY_BYTES and not data.strip().isascii():
        return [data]  # a raw 32-byte key
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise SigningKeyError(f"{p}: not a key file (32 raw bytes, or lines of 64 hex digits or passphrases)") from None
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.strip().startswith("#")]
    if not lines:
        raise SigningKeyError(f"{p}: no key in the file (one line per vehicle: 64 hex digits or a passphrase)")
    short = [i + 1 for i, ln in enumerate(lines) if len(ln) < 8 and len(ln) != 2 * KEY_BYTES]
    if short:
        raise SigningKeyError(f"{p}: key line {short[0]}: a passphrase needs at least 8 characters")
    return [key_from_text(ln) for ln in lines]


def key_for(keys: list[bytes], index: int) -> bytes:
    """The key of vehicle `index` (0-based): line index + 1 of the file, or its only key."""
    return keys[0] if len(keys) == 1 else keys[index]


@dataclass
class SigningStats:
    accepted: int = 0
    unsigned_accepted: int = 0
    rejected_unsigned: int = 0
    rejected_signature: int = 0
    rejected_replay: int = 0

    @property
    def rejected(self) -> int:
        return self.rejected_unsigned + self.rejected_signature + self.rejected_replay


class LinkSigning:
    """One link's signing key and state (module docstring)."""

    def __init__(self, key: bytes, link_id: int = 0, clock: Callable[[], float] = time.time) -> None:
        if len(key) != KEY_BYTES:
            raise ValueError(f"a signing key is {KEY_BYTES} bytes, got {len(key)}")
        self.key = bytes(key)
        self.link_id = link_id & 0xFF
        self.clock = clock
        self.timestamp = timestamp_now(clock)
        """The last timestamp sent or accepted (10 us units since 2015)."""
        self.streams: dict[tuple[int, int, int], int] = {}
        self.stats = SigningStats()
        self.last_signed = False
        """Whether the frame of the last :meth:`check` was signed with the key (False: accepted unsigned)."""

    def set_key(self, key: bytes, initial_timestamp: int = 0) -> None:
        """A new key (SETUP_SIGNING): the timestamp moves to initial_timestamp if that is later."""
        if len(key) != KEY_BYTES:
            raise ValueError(f"a signing key is {KEY_BYTES} bytes, got {len(key)}")
        self.key = bytes(key)
        self.timestamp = max(self.timestamp, int(initial_timestamp), timestamp_now(self.clock))
        self.streams.clear()

    def next_timestamp(self) -> int:
        self.timestamp = max(self.timestamp + 1, timestamp_now(self.clock))
        return self.timestamp

    def signature(self, frame: bytes) -> bytes:
        """The 13-byte signature block for a frame (header with IFLAG_SIGNED set, payload, CRC)."""
        block = struct.pack("<BQ", self.link_id, self.next_timestamp())[:7]
        digest = hashlib.sha256(self.key + frame + block).digest()[:6]
        return block + digest

    def check(self, frame: bytes | bytearray, msg_id: int) -> str | None:
        """None when the received frame may be accepted, else why not ("unsigned", "bad signature",
        "replay", "stale stream"); counts it either way."""
        st = self.stats
        self.last_signed = False
        if len(frame) < 12 or frame[0] != 0xFD or not frame[2] & IFLAG_SIGNED or len(frame) < 12 + SIGNATURE_BYTES:
            if msg_id in UNSIGNED_OK:
                st.unsigned_accepted += 1
                return None
            st.rejected_unsigned += 1
            return "unsigned"
        link_id = frame[-13]
        ts = int.from_bytes(frame[-12:-6], "little")
        if hashlib.sha256(self.key + bytes(frame[:-6])).digest()[:6] != bytes(frame[-6:]):
            st.rejected_signature += 1
            return "bad signature"
        stream = (link_id, frame[5], frame[6])
        last = self.streams.get(stream)
        if last is not None and ts <= last:
            st.rejected_replay += 1
            return "replay"
        if last is None and ts + NEW_STREAM_WINDOW_TICKS < self.timestamp:
            st.rejected_replay += 1
            return "stale stream"
        self.streams[stream] = ts
        self.timestamp = max(self.timestamp, ts)
        st.accepted += 1
        self.last_signed = True
        return None
