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

Receiving is bounded (floods): per receive tick (:meth:`MavEndpoint.new_tick`; the SITL starts one
every control step, and every control period of wall time while it waits) a link parses at most
``RX_DATAGRAMS_PER_TICK`` datagrams and ``RX_BYTES_PER_TICK`` bytes. What is waiting beyond that is
read and dropped unparsed, the *oldest* first: a request sent after a burst is among the newest
datagrams and is answered in the tick it arrives, and the kernel's receive buffer never holds a
backlog that delays later answers (a 20,000-frame burst used to delay a PARAM_VALUE by 8.2 s).
Drops are counted (:class:`LinkStats`) and logged once per ``WARN_INTERVAL_S``. The link's remote
follows the sender of the last datagram that held a valid message (garbage from another port does
not redirect the vehicle's telemetry). Each datagram is parsed on its own: a truncated frame at the end
of one cannot swallow the next.
"""

from __future__ import annotations

import errno
import logging
import socket
import time
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot.signing import LinkSigning
from autopilot.wire import Encoded, encode, frame, frames

log = logging.getLogger(__name__)

Address = tuple[str, int]
Datagram = tuple[bytes, Address]
_MAX_DATAGRAM = 65535
RCVBUF_BYTES = 1 << 20
"""Receive buffer asked for each link socket (a swarm's requests can arrive in bursts)."""
RX_DATAGRAMS_PER_TICK = 64
"""Datagrams one link parses per receive tick: 2,560 per second at 40 Hz, far above a ground station's
needs (a mission upload is one frame per round trip), at most ~1.3 ms of parsing per tick."""
RX_BYTES_PER_TICK = 8192
"""Bytes one link parses per receive tick (pymavlink's robust parser costs ~0.3 us per byte of noise)."""
RX_READ_PER_POLL = 4096
"""Most datagrams read (kept or dropped) from a socket in one poll: more than its receive buffer holds."""
WARN_INTERVAL_S = 5.0
"""Wall seconds between two warnings of one link about dropped or malformed frames."""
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

    def receive(self, max_datagrams: int = RX_READ_PER_POLL, max_bytes: int = 1 << 30) -> tuple[list[Datagram], int]:
        """The datagrams waiting now (never blocks), at most RX_READ_PER_POLL read: the newest that fit
        max_datagrams and max_bytes, in arrival order, and how many older (or oversized) ones were dropped."""
        got: list[Datagram] = []
        recv = self.sock.recvfrom
        for _ in range(RX_READ_PER_POLL):
            try:
                data, addr = recv(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                # ICMP port unreachable reported on a later recv; nothing to read
                continue
            got.append((data, addr))
        if len(got) <= max_datagrams and sum(len(d) for d, _ in got) <= max_bytes:
            return got, 0
        kept: list[Datagram] = []
        left = max_bytes
        for d in reversed(got):
            if len(kept) >= max_datagrams:
                break
            if len(d[0]) <= left:
                kept.append(d)
                left -= len(d[0])
        kept.reverse()
        return kept, len(got) - len(kept)

    def heard_from(self, addr: Address) -> None:
        """A valid message came from addr: answer there (PX4: a UDP link answers whoever last sent to it)."""
        if addr != self.remote:
            self.remote = (addr[0], int(addr[1]))
        self.peer_seen = True

    def close(self) -> None:
        self.sock.close()


@dataclass
class LinkStats:
    """Receive counters of one endpoint."""

    messages: int = 0
    bad_frames: int = 0
    dropped_datagrams: int = 0
    """Datagrams read and discarded unparsed: over the tick's receive budget (flood)."""
    last_warning_s: float = field(default=-1e9)
    last_drop_warning_s: float = field(default=-1e9)
    refused: int = 0
    """Messages refused by signing (unsigned, wrongly signed, replayed)."""
    last_refusal_warning_s: float = field(default=-1e9)
    dropped_at_warning: int = 0


class MavEndpoint:
    """MAVLink 2 codec on a link, for one system/component id."""

    def __init__(self, link: UdpLink, sysid: int, compid: int = 1) -> None:
        self.link = link
        self.mav = mavlink.MAVLink(link, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.stats = LinkStats()
        self._out: list[bytes] = []
        self.signing: LinkSigning | None = None
        """MAVLink 2 signing of this link (autopilot.signing): None, unsigned; else every frame sent is
        signed and a received message is accepted only when signed with the key (or in UNSIGNED_OK)."""
        self.rx_datagrams_per_tick = RX_DATAGRAMS_PER_TICK
        """This link's receive budget per tick (module docstring); bytes scale with it."""
        self._rx_datagrams_left = RX_DATAGRAMS_PER_TICK
        self._rx_bytes_left = RX_BYTES_PER_TICK

    def send(self, msg: Any) -> None:
        """Send a message now (its own datagram)."""
        if self.signing is None:
            self.mav.send(msg)
            return
        mav = self.mav
        self.link.write(frame(encode(msg), mav.seq, mav.srcSystem, mav.srcComponent, self.signing.signature))
        mav.seq = (mav.seq + 1) % 256

    def queue(self, enc: Encoded) -> None:
        """Frame an encoded message with this link's next sequence number; sent by :meth:`flush`."""
        mav = self.mav
        sign = None if self.signing is None else self.signing.signature
        self._out.append(frame(enc, mav.seq, mav.srcSystem, mav.srcComponent, sign))
        mav.seq = (mav.seq + 1) % 256

    def queue_many(self, encs: list[Encoded]) -> None:
        """:meth:`queue` for several messages (one call for a step's telemetry)."""
        mav = self.mav
        sign = None if self.signing is None else self.signing.signature
        out, mav.seq = frames(encs, mav.seq, mav.srcSystem, mav.srcComponent, sign)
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

    def new_tick(self) -> None:
        """Start a receive tick: a budget of rx_datagrams_per_tick datagrams (RX_DATAGRAMS_PER_TICK by default)
        and as many bytes as RX_BYTES_PER_TICK scaled alike."""
        n = self.rx_datagrams_per_tick
        self._rx_datagrams_left = n
        self._rx_bytes_left = RX_BYTES_PER_TICK * n // RX_DATAGRAMS_PER_TICK

    def receive(self) -> list[Any]:
        """Decoded messages from the waiting datagrams that fit the tick's budget (the newest; the rest
        are dropped, counted and warned about); bad frames are counted and logged (rate limited)."""
        msgs: list[Any] = []
        got, dropped = self.link.receive(self._rx_datagrams_left, self._rx_bytes_left)
        if dropped:
            self._dropped(dropped)
        self._rx_datagrams_left -= len(got)
        for data, addr in got:
            self._rx_bytes_left -= len(data)
            self._reset_parser()
            try:
                parsed = self.mav.parse_buffer(data) or []
            except Exception as exc:  # noqa: BLE001 - a hostile frame must never stop the vehicle
                parsed = [mavlink.MAVLink_bad_data(bytearray(data[:16]), f"parser error: {exc}")]
            good = False
            for m in parsed:
                t = m.get_type()
                if t == "BAD_DATA":
                    self._bad(m)
                elif t.startswith("UNKNOWN_"):
                    # an id outside the dialect: no CRC extra to check it by (the C library rejects it)
                    self._bad(m)
                elif self.signing is not None and (why := self.signing.check(m.get_msgbuf(), m.get_msgId())):
                    self._refused(m, why)
                else:
                    m._link_signed = self.signing is not None and self.signing.last_signed
                    self.stats.messages += 1
                    msgs.append(m)
                    good = True
            if good:
                self.link.heard_from(addr)
        return msgs

    def _reset_parser(self) -> None:
        """Forget any partial frame: a UDP datagram holds whole frames, so each is parsed on its own (the
        tail of a truncated frame would otherwise swallow the start of the next datagram, a request)."""
        mav = self.mav
        if mav.buf_index or mav.buf:
            mav.buf = bytearray()
            mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False

    def _dropped(self, n: int) -> None:
        st = self.stats
        st.dropped_datagrams += n
        now = time.monotonic()
        if now - st.last_drop_warning_s > WARN_INTERVAL_S:
            log.warning(
                "%s: receive budget of %d datagrams per tick exceeded (flood?): dropped %d datagrams "
                "since the last warning, %d in all",
                self.link.name, self.rx_datagrams_per_tick, st.dropped_datagrams - st.dropped_at_warning,
                st.dropped_datagrams,
            )  # fmt: skip
            st.last_drop_warning_s = now
            st.dropped_at_warning = st.dropped_datagrams

    def _refused(self, m: Any, why: str) -> None:
        """A message that signing refuses (unsigned, bad signature, replay): dropped, counted, warned about."""
        st = self.stats
        st.refused += 1
        now = time.monotonic()
        if now - st.last_refusal_warning_s > WARN_INTERVAL_S:
            st.last_refusal_warning_s = now
            log.warning("%s: refused %s %s from %d/%d (signing is on); %d refused so far", self.link.name, why,
                        m.get_type(), m.get_srcSystem(), m.get_srcComponent(), st.refused)  # fmt: skip

    def _bad(self, m: Any) -> None:
        self.stats.bad_frames += 1
        log.debug("%s: rejected frame: %s", self.link.name, getattr(m, "reason", "bad data"))
        now = time.monotonic()
        if now - self.stats.last_warning_s > WARN_INTERVAL_S:
            self.stats.last_warning_s = now
            log.warning(
                "%s: rejected malformed frame (%s); %d so far",
                self.link.name,
                getattr(m, "reason", "bad data"),
                self.stats.bad_frames,
            )
