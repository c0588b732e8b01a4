"""MAVLink 2 framing for telemetry: pack a message's payload once, frame it per link.

Telemetry goes to two links (API and GCS); pymavlink's ``MAVLink.send`` would build and pack the
message once per link. Here a message becomes an :data:`Encoded` (message id, CRC extra, payload
with MAVLink 2's trailing zeros cut) once, and :func:`frame` adds the header of a link (its own
sequence number, the vehicle's system/component ids) and the checksum: one ``struct`` call and one
CRC call per link. The bytes are exactly what pymavlink would send (a test checks it).
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

Encoded = tuple[int, int, bytes]
"""(message id, CRC extra, payload) of one message, payload already truncated (MAVLink 2)."""

_STX_V2 = 0xFD
_HEAD = struct.Struct("<BBBBBBBHB")
"""MAVLink 2 header: STX, payload length, incompat flags, compat flags, seq, sysid, compid, msgid (24 bit)."""
_CRC = struct.Struct("<H")
_EXTRA = [bytes((k,)) for k in range(256)]
_mcrf4xx = getattr(mavlink, "mcrf4xx", None)
"""fastcrc's CRC-16/MCRF4XX (the X.25 CRC MAVLink uses), when pymavlink found it."""


def _take_payload(_mav: Any, _crc_extra: int, payload: bytes, force_mavlink1: bool = False) -> bytes:
    return payload


def encode(msg: Any) -> Encoded:
    """A pymavlink message as (id, crc_extra, truncated payload)."""
    # the generated pack() packs the fields and hands the payload to _pack(), which frames it:
    # shadowing _pack on this instance returns the payload instead
    msg._pack = _take_payload
    payload = msg.pack(None)
    cls = type(msg)  # class attributes: some messages have a field named "id" (STATUSTEXT, DISTANCE_SENSOR)
    return truncate(int(cls.id), int(cls.crc_extra), payload)


def truncate(msg_id: int, crc_extra: int, payload: bytes) -> Encoded:
    """An Encoded from a full payload (MAVLink 2 drops trailing zero bytes, keeping at least one)."""
    cut = payload.rstrip(b"\x00")
    return msg_id, crc_extra, cut if cut else payload[:1]


def _crc(data: bytes) -> int:
    if _mcrf4xx is not None:
        return int(_mcrf4xx(data, 0xFFFF))
    c = mavlink.x25crc(data)
    return int(c.crc)


Signer = Callable[[bytes], bytes]
"""The 13-byte MAVLink 2 signature block of a frame (autopilot.signing.LinkSigning.signature)."""


def frame(enc: Encoded, seq: int, sysid: int, compid: int, sign: Signer | None = None) -> bytes:
    """The MAVLink 2 frame of an encoded message with this sequence number and sender; signed (incompat
    flag 0x01 and the signature block appended) when `sign` is given."""
    msg_id, crc_extra, payload = enc
    flags = 0 if sign is None else 1
    body = _HEAD.pack(_STX_V2, len(payload), flags, 0, seq & 0xFF, sysid, compid, msg_id & 0xFFFF, msg_id >> 16)
    body += payload
    crc = _crc(body[1:] + _EXTRA[crc_extra])
    out = body + _CRC.pack(crc)
    return out if sign is None else out + sign(out)


def frames(
    encs: list[Encoded], seq: int, sysid: int, compid: int, sign: Signer | None = None
) -> tuple[list[bytes], int]:
    """The frames of several encoded messages with consecutive sequence numbers from seq; returns
    (frames, the next sequence number). :func:`frame` in a loop, without a call per message."""
    if sign is not None:
        signed = [frame(e, (seq + k) & 0xFF, sysid, compid, sign) for k, e in enumerate(encs)]
        return signed, (seq + len(encs)) & 0xFF
    head, crc_pack, extras, crc = _HEAD.pack, _CRC.pack, _EXTRA, _mcrf4xx
    out = []
    for msg_id, crc_extra, payload in encs:
        body = head(_STX_V2, len(payload), 0, 0, seq, sysid, compid, msg_id & 0xFFFF, msg_id >> 16) + payload
        c = crc(body[1:] + extras[crc_extra], 0xFFFF) if crc is not None else _crc(body[1:] + extras[crc_extra])
        out.append(body + crc_pack(c))
        seq = (seq + 1) & 0xFF
    return out, seq


def packer(cls: Any) -> Callable[..., Encoded]:
    """A function taking a message's fields positionally, in the generated constructor's order
    (``cls.fieldnames``, extension fields included; arrays as sequences), and returning its Encoded,
    as :func:`encode` of ``cls(*fields)`` would, without building the message object (telemetry
    builders run for every vehicle at up to the control rate)."""
    names = list(cls.fieldnames)
    order = [names.index(n) for n in cls.ordered_fieldnames]
    arrays = [length > 1 for length in cls.lengths]  # per ordered field
    st = cls.unpacker
    mid, extra = int(cls.id), int(cls.crc_extra)
    if not any(arrays):
        pick = operator.itemgetter(*order)

        def pack_flat(*fields: Any) -> Encoded:
            return truncate(mid, extra, st.pack(*pick(fields)))

        return pack_flat

    def pack_arrays(*fields: Any) -> Encoded:
        vals: list[Any] = []
        for i, is_array in zip(order, arrays, strict=True):
            if is_array:
                vals.extend(fields[i])
            else:
                vals.append(fields[i])
        return truncate(mid, extra, st.pack(*vals))

    return pack_arrays
