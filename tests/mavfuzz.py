"""Fuzz frames for the SITL's receive path (tests/test_sitl_fuzz.py, tests/test_sitl_flood.py).

:func:`fuzz_frames` makes n frames of six kinds in turn, seeded: pure noise (half of it starting with a
MAVLink 2 STX), valid frames with bit flips (wrong CRC), truncated frames, frames with an unknown
message id (header intact), valid MAVLink 1 and 2 frames of random messages with random payloads and a
*correct* CRC (they reach the handlers), and several frames glued with noise between them. Fast
enough for a million (about 5 s): one random block per call, sliced.
"""

from __future__ import annotations

import os
import random
import struct

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as M  # noqa: E402

from autopilot.wire import frame  # noqa: E402


class _Sink:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, b: bytes) -> None:
        self.frames.append(bytes(b))


def valid_frames() -> list[bytes]:
    """Hostile but well-formed MAVLink 2 requests (out-of-range values, NaNs) to sysid 1."""
    sink = _Sink()
    mav = M.MAVLink(sink, srcSystem=250, srcComponent=190)
    mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 4, 4, 0, 0, 0, 0)
    mav.param_set_send(1, 1, b"FW_AIRSPD_TRIM", 1e9, M.MAV_PARAM_TYPE_REAL32)
    mav.mission_count_send(1, 1, 3, 0)
    mav.mission_item_int_send(1, 1, 5, 6, 16, 0, 1, 0, 0, 0, 0, 999999999, 0, 1e9, 0)
    mav.set_attitude_target_send(0, 1, 1, 0, [float("nan")] * 4, 0, 0, 0, 2.0)
    mav.mission_request_int_send(1, 1, 1000, 0)
    mav.heartbeat_send(6, 8, 0, 0, 0)
    return sink.frames


# messages a random payload may not be: ones that would change the vehicle in a way that stops the
# test's own checks (a PARAM_SET of the parameter read back, a mission clear is fine)
_MSG_CLASSES = sorted(M.mavlink_map.items())


def _crc(buf: bytes) -> int:
    return int(M.x25crc(buf).crc)


def _v1_frame(msg_id: int, crc_extra: int, payload: bytes, seq: int) -> bytes:
    head = struct.pack("<BBBBBB", 0xFE, len(payload), seq & 0xFF, 250, 190, msg_id) + payload
    return head + struct.pack("<H", _crc(head[1:] + bytes((crc_extra,))))


def random_valid(rng: random.Random, seq: int) -> bytes:
    """A frame with a correct CRC of a random known message with a random payload (MAVLink 1 for ids
    below 256 half the time, else MAVLink 2), addressed to sysid 1 where it has a target_system field."""
    msg_id, cls = rng.choice(_MSG_CLASSES)
    size = cls.unpacker.size
    payload = bytearray(rng.randbytes(size))
    if "target_system" in cls.ordered_fieldnames:
        # the target fields come first among the one-byte fields; find its offset in the packed payload
        off = 0
        for name, fmt in zip(cls.ordered_fieldnames, _field_formats(cls), strict=True):
            if name == "target_system":
                payload[off] = 1
                break
            off += struct.calcsize("<" + fmt)
    if msg_id < 256 and rng.random() < 0.5:
        return _v1_frame(msg_id, cls.crc_extra, bytes(payload[: cls.unpacker.size]), seq)
    cut = bytes(payload).rstrip(b"\x00") or bytes(payload[:1])
    return frame((msg_id, cls.crc_extra, cut), seq, 250, 190)


def _field_formats(cls: type) -> list[str]:
    fmt = cls.unpacker.format.lstrip("<")  # type: ignore[attr-defined]
    out: list[str] = []
    i = 0
    while i < len(fmt):
        j = i
        while fmt[j].isdigit():
            j += 1
        out.append(fmt[i : j + 1])
        i = j + 1
    return out


def fuzz_frames(n: int, seed: int = 1, kinds: tuple[int, ...] = (0, 1, 2, 3, 4, 5)) -> list[bytes]:
    """n frames cycling through `kinds` (module docstring: 0 noise, 1 bit flips, 2 truncated, 3 unknown
    id, 4 valid CRC random payload (MAVLink 1 or 2), 5 glued)."""
    rng = random.Random(seed)
    base = valid_frames()
    out: list[bytes] = []
    nk = len(kinds)
    for k in range(n):
        kind = kinds[k % nk]
        if kind == 0:  # pure noise, sometimes with a MAVLink 2 start byte
            f = bytearray(rng.randbytes(rng.randint(1, 300)))
            if rng.random() < 0.5:
                f[0] = 0xFD
        elif kind == 1:  # bit flips (wrong CRC)
            f = bytearray(rng.choice(base))
            for bit in rng.sample(range(8 * len(f)), rng.randint(1, 4)):  # distinct bits: never the original
                f[bit >> 3] ^= 1 << (bit & 7)
        elif kind == 2:  # truncated
            b = rng.choice(base)
            f = bytearray(b[: rng.randrange(1, len(b))])
        elif kind == 3:  # unknown message id, header intact
            f = bytearray(rng.choice(base))
            f[7:10] = rng.randbytes(3)
        elif kind == 4:  # a correct CRC over a random payload of a random message
            f = bytearray(random_valid(rng, k))
        else:  # several frames glued, noise between them
            f = bytearray(rng.choice(base)) + bytearray(rng.randbytes(rng.randint(1, 20))) + bytearray(rng.choice(base))
        out.append(bytes(f))
    return out
