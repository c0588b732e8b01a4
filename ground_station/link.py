"""The ground station's MAVLink link to a whole swarm: one UDP socket on the GCS port (14550 + K).

Every vehicle's GCS link sends to this port from its own address (18570 + i + K), so the socket
keeps one parser per peer address (frames of several vehicles never mix in one parser) and sends
to a vehicle at the address its messages came from (a vehicle link "answers whoever last sent to
it"; through a relay each vehicle must come from an address of its own). Every frame received or
sent goes to the tlog, when one is attached, stamped with the simulated time heard from the vehicles
(:attr:`GcsLink.sim_time_s`; ground_station.tlog). Identity: sysid 255,
compid MAV_COMP_ID_MISSIONPLANNER (190), heartbeats of type GCS (the vehicles' GCS-loss failsafe
counts them).

Signing (``signing_keys``, autopilot.signing.load_keys: one key per vehicle or one for all): every
frame the ground station sends to vehicle k is MAVLink 2 signed with k's key (link id 0, timestamps
from the wall clock, one more per frame), as a vehicle whose GCS link is signed requires. Received
frames are not checked here (the vehicles sign theirs; pymavlink parses them either way).
"""

from __future__ import annotations

import contextlib
import os
import socket
from dataclasses import dataclass
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as M  # noqa: E402

from ground_station.tlog import TlogWriter  # noqa: E402

GCS_BASE_PORT = 14550
GCS_SYSID = 255
GCS_COMPID = int(M.MAV_COMP_ID_MISSIONPLANNER)


@dataclass(frozen=True)
class Received:
    """One message from a vehicle."""

    sysid: int
    msg: Any


class GcsLink:
    """UDP endpoint of the GCS; :meth:`receive` never blocks."""

    def __init__(
        self, port_offset: int = 0, host: str = "127.0.0.1", tlog: TlogWriter | None = None,
        signing_keys: list[bytes] | None = None, port: int | None = None,
    ) -> None:  # fmt: skip
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)  # a swarm's bursts at a speed-up
        self.port = GCS_BASE_PORT + port_offset if port is None else port
        """The UDP port bound: 14550 + K, or ``port`` (the vehicles still send to 14550 + K: a relay or
        impairment proxy there forwards to it, e.g. autopilot.testing.LossyProxy; swarm fly --gcs-port)."""
        self.sock.bind((host, self.port))
        self.sock.setblocking(False)
        self.tlog = tlog
        self._parsers: dict[tuple[str, int], Any] = {}
        self.addr_of: dict[int, tuple[str, int]] = {}
        """Vehicle sysid -> the address its GCS link sends from."""
        self._out = M.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self._out.robust_parsing = True
        self.signing_keys = signing_keys
        self._signed_out: dict[int, Any] = {}
        """Vehicle sysid -> its packer with signing set up (signing_keys)."""
        self.received = 0
        self.bad_frames = 0
        self.sim_time_s = 0.0
        """The vehicles' simulated time as heard (the latest time_boot_ms), s: the tlog's clock."""

    def fileno(self) -> int:
        return self.sock.fileno()

    def receive(self) -> list[Received]:
        """Every message waiting on the socket, in arrival order."""
        out: list[Received] = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            p = self._parsers.get(addr)
            if p is None:
                p = self._parsers[addr] = M.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
                p.robust_parsing = True
            try:
                msgs = p.parse_buffer(data) or []
            except M.MAVError:
                self.bad_frames += 1
                continue
            good = [m for m in msgs if m.get_type() != "BAD_DATA"]
            self.bad_frames += len(msgs) - len(good)
            # the datagram's simulated time: a vehicle sends one step's frames in one datagram, so the
            # latest time_boot_ms in it dates them all (a HEARTBEAT, an ACK carry no time of their own)
            stamps = [t for m in good if (t := getattr(m, "time_boot_ms", None)) is not None]
            if stamps:
                self.sim_time_s = max(self.sim_time_s, max(stamps) / 1000.0)
            for m in good:
                sysid = m.get_srcSystem()
                self.addr_of[sysid] = addr
                if self.tlog is not None:
                    self.tlog.write_sim(m.get_msgbuf(), self.sim_time_s)
                out.append(Received(sysid, m))
        self.received += len(out)
        return out

    def send(self, sysid: int, msg: Any) -> bool:
        """Send msg to vehicle sysid (False when it has not been heard yet)."""
        addr = self.addr_of.get(sysid)
        if addr is None:
            return False
        out = self._packer(sysid)
        buf = msg.pack(out)
        out.seq = (out.seq + 1) % 256
        if self.tlog is not None:
            self.tlog.write_sim(buf, self.sim_time_s)
        with contextlib.suppress(OSError):
            self.sock.sendto(buf, addr)
        return True

    def _packer(self, sysid: int) -> Any:
        """The MAVLink packer for frames to vehicle sysid: signed with its key when signing_keys is set."""
        if not self.signing_keys:
            return self._out
        out = self._signed_out.get(sysid)
        if out is None:
            from autopilot.signing import key_for, timestamp_now

            out = self._signed_out[sysid] = M.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
            key = key_for(self.signing_keys, sysid - 1) if len(self.signing_keys) > 1 else self.signing_keys[0]
            out.signing.secret_key = key
            out.signing.sign_outgoing = True
            out.signing.link_id = 0
            out.signing.timestamp = timestamp_now()
        return out

    def broadcast(self, msg: Any) -> None:
        for sysid in list(self.addr_of):
            self.send(sysid, msg)

    # --- helpers ---

    def command(self, sysid: int, cmd: int, *params: float) -> bool:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        return self.send(sysid, M.MAVLink_command_long_message(sysid, 1, cmd, 0, *p))

    def set_mode(self, sysid: int, main_mode: int, sub_mode: int) -> bool:
        return self.command(sysid, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main_mode, sub_mode)

    def set_interval(self, sysid: int, msg_id: int, rate_hz: float) -> bool:
        return self.command(sysid, M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate_hz)

    def heartbeat(self) -> None:
        hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3)
        self.broadcast(hb)

    def close(self) -> None:
        self.sock.close()
