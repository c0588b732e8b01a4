"""UDP transport: one non-blocking socket per MAVLink link, and the MAVLink 2 codec over it.

The transport knows nothing of vehicles. A :class:`UdpLink` is a socket bound to a local address
that sends to a remote address; like PX4's UDP links it switches its remote to whoever last sent
to it (so a client that connects from another port is answered there). Ports are bound
exclusively (:func:`bind_udp`: no SO_REUSEADDR): a port in use is a :class:`BindError` naming it.
:class:`MavEndpoint` puts pymavlink's codec (``mavlink.MAVLink(file)``, which needs only
``write()``) on a link and turns received datagrams into messages; frames that do not parse (bad
CRC, truncated, unknown id) come back counted and logged, never raised.

Sending: replies (:meth:`MavEndpoint.send`) leave at once, one datagram each. Telemetry is queued
pre-encoded (:meth:`MavEndpoint.queue`, see autopilot.wire) and :meth:`MavEndpoint.flush` sends
the step's frames packed into as few datagrams as fit ``MAX_BATCH_BYTES`` (as PX4 does on UDP:
one ``sendto`` per link and step instead of one per message; every MAVLink parser reads several
frames from one datagram).
"""

from __future__ import annotations

import errno
import logging
import socket
import time
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot.wire import Encoded, frame, frames

log = logging.getLogger(__name__)

Address = tuple[str, int]
_MAX_DATAGRAM = 65535
RCVBUF_BYTES = 1 << 20
"""Receive buffer asked for each link socket (a swarm's requests can arrive in bursts)."""
MAX_BATCH_BYTES = 1400
"""Largest datagram of batched telemetry: under a 1500-byte Ethernet MTU (no IP fragments off loopback)."""


class BindError(OSError):
    """A UDP port could not be bound; ``address`` is the (host, port) that failed. Its text names
    it: ``udp 127.0.0.1:14580: Address already in use``."""

    def __init__(self, address: Address, cause: OSError) -> None:
        super().__init__(cause.errno, f"udp {address[0]}:{address[1]}: {cause.strerror or cause}")
        self.address = address
        self.in_use = cause.errno == errno.EADDRINUSE


def bind_udp(local: Address, rcvbuf_bytes: int | None = None) -> socket.socket:
    """A non-blocking UDP socket bound to ``local``, exclusively: no SO_REUSEADDR, so a port that
    another process (another SITL with the same port offset, a PX4 SITL) holds is an error
    (:class:`BindError`) rather than two processes silently sharing it."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        if rcvbuf_bytes is not None:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf_bytes)
        sock.bind(local)
    except OSError as exc:
        sock.close()
        raise BindError(local, exc) from None
    sock.setblocking(False)
    return sock


class UdpLink:
    """A bound, non-blocking UDP socket with a remote to send to (a file-like ``write``)."""

    def __init__(self, local: Address, remote: Address, name: str = "") -> None:
        self.name = name or f"udp {local[0]}:{local[1]}"
        self.local = local
        self.default_remote = remote
        self.remote: Address = remote
        """Where datagrams go: the configured remote until a peer has sent something."""
        self.peer_seen = False
        self.sock = bind_udp(local, RCVBUF_BYTES)
        self.tx_bytes = 0
        self.tx_errors = 0

    def fileno(self) -> int:
        return self.sock.fileno()

    def write(self, data: bytes) -> int:
        """Send one datagram to the remote; a full buffer or no listener drops it (UDP semantics)."""
        try:
            n = self.sock.sendto(data, self.remote)
        except OSError:
            # ECONNREFUSED from an earlier datagram, ENOBUFS: UDP may drop; count and go on
            self.tx_errors += 1
            return 0
        self.tx_bytes += n
        return n

    def receive(self) -> list[bytes]:
        """Every datagram waiting now (never blocks)."""
        out: list[bytes] = []
        while True:
            try:
                data, addr = self.sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                # ICMP port unreachable reported on a later recv; nothing to read
                continue
            if addr != self.remote:
                self.remote = (addr[0], int(addr[1]))
            self.peer_seen = True
            out.append(data)
        return out

    def close(self) -> None:
        self.sock.close()


@dataclass
class LinkStats:
    """Receive counters of one endpoint."""

    messages: int = 0
    bad_frames: int = 0
    last_warning_s: float = field(default=-1e9)


class MavEndpoint:
    """MAVLink 2 codec on a link, for one system/component id."""

    def __init__(self, link: UdpLink, sysid: int, compid: int = 1) -> None:
        self.link = link
        self.mav = mavlink.MAVLink(link, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.stats = LinkStats()
        self._out: list[bytes] = []

    def send(self, msg: Any) -> None:
        """Send a message now (its own datagram)."""
        self.mav.send(msg)

    def queue(self, enc: Encoded) -> None:
        """Frame an encoded message with this link's next sequence number; sent by :meth:`flush`."""
        mav = self.mav
        self._out.append(frame(enc, mav.seq, mav.srcSystem, mav.srcComponent))
        mav.seq = (mav.seq + 1) % 256

    def queue_many(self, encs: list[Encoded]) -> None:
        """:meth:`queue` for several messages (one call for a step's telemetry)."""
        mav = self.mav
        out, mav.seq = frames(encs, mav.seq, mav.srcSystem, mav.srcComponent)
        self._out.extend(out)

    def flush(self) -> None:
        """Send the queued frames, as few datagrams of at most MAX_BATCH_BYTES as they fit in."""
        out = self._out
        if not out:
            return
        self._out = []
        buf = b""
        for f in out:
            if buf and len(buf) + len(f) > MAX_BATCH_BYTES:
                self.link.write(buf)
                buf = b""
            buf += f
        self.link.write(buf)

    def receive(self) -> list[Any]:
        """Decoded messages from every waiting datagram; bad frames are counted and logged (rate limited)."""
        msgs: list[Any] = []
        for data in self.link.receive():
            try:
                parsed = self.mav.parse_buffer(data) or []
            except Exception as exc:  # noqa: BLE001 - a hostile frame must never stop the vehicle
                parsed = [mavlink.MAVLink_bad_data(bytearray(data[:16]), f"parser error: {exc}")]
            for m in parsed:
                if m.get_type() == "BAD_DATA":
                    self._bad(m)
                else:
                    self.stats.messages += 1
                    msgs.append(m)
        return msgs

    def _bad(self, m: Any) -> None:
        self.stats.bad_frames += 1
        log.debug("%s: rejected frame: %s", self.link.name, getattr(m, "reason", "bad data"))
        now = time.monotonic()
        if now - self.stats.last_warning_s > 5.0:
            self.stats.last_warning_s = now
            log.warning(
                "%s: rejected malformed frame (%s); %d so far",
                self.link.name,
                getattr(m, "reason", "bad data"),
                self.stats.bad_frames,
            )
