"""MAVLink FTP (FILE_TRANSFER_PROTOCOL): a server with an empty, read-only file system.

The SITL has no files to offer. MAVProxy (and QGroundControl for some firmware) try FTP first for the
parameter list (``@PARAM/param.pck``) and fall back to PARAM_REQUEST_LIST when the transfer fails;
an FTP request left unanswered costs the client its retry timeouts first. So every request gets an
answer at once, per the FTP spec (https://mavlink.io/en/services/ftp.html): the reply's header
carries the request's session and opcode (``req_opcode``) and its sequence number + 1, and a NAK
holds the error code in data[0] (size 1):

* TerminateSession, ResetSessions: ACK (there is nothing to close);
* ListDirectory, OpenFileRO, RemoveFile, RemoveDirectory, Rename, CalcFileCRC32: NAK FileNotFound;
* CreateFile, OpenFileWO, CreateDirectory: NAK FileProtected (read-only);
* ReadFile, BurstReadFile, WriteFile, TruncateFile: NAK InvalidSession (no file is ever open);
* anything else: NAK UnknownCommand.

PX4 answers a missing file the same way (NAK FileNotFound). AUTOPILOT_VERSION does not advertise
MAV_PROTOCOL_CAPABILITY_FTP.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

log = logging.getLogger(__name__)

HEADER = struct.Struct("<HBBBBBBI")
"""seq_number, session, opcode, size, req_opcode, burst_complete, padding, offset."""
PAYLOAD_BYTES = 251

OP_TERMINATE_SESSION = 1
OP_RESET_SESSIONS = 2
OP_LIST_DIRECTORY = 3
OP_OPEN_FILE_RO = 4
OP_READ_FILE = 5
OP_CREATE_FILE = 6
OP_WRITE_FILE = 7
OP_REMOVE_FILE = 8
OP_CREATE_DIRECTORY = 9
OP_REMOVE_DIRECTORY = 10
OP_OPEN_FILE_WO = 11
OP_TRUNCATE_FILE = 12
OP_RENAME = 13
OP_CALC_FILE_CRC32 = 14
OP_BURST_READ_FILE = 15
OP_ACK = 128
OP_NAK = 129

ERR_INVALID_SESSION = 4
ERR_UNKNOWN_COMMAND = 7
ERR_FILE_PROTECTED = 9
ERR_FILE_NOT_FOUND = 10

_ERRORS = {
    **dict.fromkeys((OP_LIST_DIRECTORY, OP_OPEN_FILE_RO, OP_REMOVE_FILE, OP_REMOVE_DIRECTORY, OP_RENAME,
                     OP_CALC_FILE_CRC32), ERR_FILE_NOT_FOUND),
    **dict.fromkeys((OP_CREATE_FILE, OP_OPEN_FILE_WO, OP_CREATE_DIRECTORY), ERR_FILE_PROTECTED),
    **dict.fromkeys((OP_READ_FILE, OP_BURST_READ_FILE, OP_WRITE_FILE, OP_TRUNCATE_FILE), ERR_INVALID_SESSION),
}  # fmt: skip
"""The NAK error code of each request opcode (module docstring); unlisted: ERR_UNKNOWN_COMMAND."""


def reply_payload(request: bytes) -> bytes | None:
    """The payload (251 bytes) answering an FTP request payload; None when it is too short to be one."""
    if len(request) < HEADER.size:
        return None
    seq, session, opcode, _size, _req, _burst, _pad, _offset = HEADER.unpack_from(request)
    if opcode in (OP_ACK, OP_NAK):
        return None  # a reply, not a request
    if opcode in (OP_TERMINATE_SESSION, OP_RESET_SESSIONS):
        head, data = HEADER.pack((seq + 1) & 0xFFFF, session, OP_ACK, 0, opcode, 0, 0, 0), b""
    else:
        err = _ERRORS.get(opcode, ERR_UNKNOWN_COMMAND)
        head, data = HEADER.pack((seq + 1) & 0xFFFF, session, OP_NAK, 1, opcode, 0, 0, 0), bytes((err,))
    return (head + data).ljust(PAYLOAD_BYTES, b"\0")


class FtpServer:
    """The FTP microservice of one vehicle (component 1): answers FILE_TRANSFER_PROTOCOL requests."""

    def handle(self, msg: Any, send: Callable[[Any], None]) -> bool:
        """Answer an FTP request; returns False when ``msg`` is not FILE_TRANSFER_PROTOCOL."""
        if msg.get_type() != "FILE_TRANSFER_PROTOCOL":
            return False
        if msg.target_component not in (0, 1) or msg.target_network != 0:
            return True
        reply = reply_payload(bytes(msg.payload))
        if reply is None:
            return True
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        log.debug("FTP opcode %d from %d/%d: answered opcode %d", msg.payload[3], *src, reply[3])
        send(mavlink.MAVLink_file_transfer_protocol_message(0, src[0], src[1], list(reply)))
        return True
