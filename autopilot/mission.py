"""The MAVLink mission microservice: upload, download, clear, set current (mission_type MISSION).

Items are stored as :class:`MissionItem` (MISSION_ITEM_INT fields; legacy float MISSION_ITEMs are
converted). Every error is answered as the protocol says: a MISSION_ACK with the MAV_MISSION_RESULT
(INVALID_SEQUENCE, UNSUPPORTED, UNSUPPORTED_FRAME, INVALID_PARAMn, NO_SPACE, DENIED) and a log
line; an aborted upload keeps the previous mission. Fence and rally plans are not supported:
their lists download as empty, uploads of items are refused with MAV_MISSION_UNSUPPORTED.
Protocol timeouts are in wall-clock time (they concern the link, not the flight).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

log = logging.getLogger(__name__)

M = mavlink
SUPPORTED_COMMANDS = {
    M.MAV_CMD_NAV_WAYPOINT,
    M.MAV_CMD_NAV_LOITER_UNLIM,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    M.MAV_CMD_NAV_LAND,
    M.MAV_CMD_NAV_TAKEOFF,
    M.MAV_CMD_DO_CHANGE_SPEED,
}
POSITION_COMMANDS = {M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_TAKEOFF}
GLOBAL_FRAMES = {
    M.MAV_FRAME_GLOBAL,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    M.MAV_FRAME_GLOBAL_INT,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
}
RELATIVE_FRAMES = {M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
MAX_ITEMS = 500
RETRY_S = 1.0
MAX_RETRIES = 5


@dataclass(frozen=True)
class MissionItem:
    """One mission item (MISSION_ITEM_INT layout: x, y are degE7 for global frames)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7

    @property
    def relative_alt(self) -> bool:
        """True when z is above home (else above mean sea level = the ellipsoid here)."""
        return self.frame in RELATIVE_FRAMES

    @classmethod
    def from_msg(cls, msg: Any) -> MissionItem:
        """From MISSION_ITEM_INT or (legacy, float lat/lon) MISSION_ITEM."""
        if msg.get_type() == "MISSION_ITEM":
            x = int(round(msg.x * 1e7)) if math.isfinite(msg.x) and abs(msg.x) < 1e3 else 2**31 - 1
            y = int(round(msg.y * 1e7)) if math.isfinite(msg.y) and abs(msg.y) < 1e3 else 2**31 - 1
            frame = {M.MAV_FRAME_GLOBAL: M.MAV_FRAME_GLOBAL_INT}.get(msg.frame, msg.frame)
            frame = {M.MAV_FRAME_GLOBAL_RELATIVE_ALT: M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}.get(frame, frame)
        else:
            x, y, frame = int(msg.x), int(msg.y), int(msg.frame)
        return cls(
            int(msg.seq), frame, int(msg.command), int(msg.current), int(msg.autocontinue),
            float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4), x, y, float(msg.z),
        )  # fmt: skip

    def to_msg(self, target_system: int, target_component: int, legacy: bool = False) -> Any:
        if legacy:
            frame = {M.MAV_FRAME_GLOBAL_INT: M.MAV_FRAME_GLOBAL}.get(self.frame, self.frame)
            frame = {M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: M.MAV_FRAME_GLOBAL_RELATIVE_ALT}.get(frame, frame)
            return M.MAVLink_mission_item_message(
                target_system, target_component, self.seq, frame, self.command, self.current, self.autocontinue,
                self.param1, self.param2, self.param3, self.param4, self.lat_deg, self.lon_deg, self.z,
                M.MAV_MISSION_TYPE_MISSION,
            )  # fmt: skip
        return M.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current, self.autocontinue,
            self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z, M.MAV_MISSION_TYPE_MISSION,
        )  # fmt: skip


def validate_item(item: MissionItem) -> int:
    """MAV_MISSION_ACCEPTED, or the MAV_MISSION_RESULT error for an item this vehicle cannot fly."""
    if item.command not in SUPPORTED_COMMANDS:
        return int(M.MAV_MISSION_UNSUPPORTED)
    if item.command in POSITION_COMMANDS or item.command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        if item.command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            if item.frame not in GLOBAL_FRAMES | {M.MAV_FRAME_MISSION}:
                return int(M.MAV_MISSION_UNSUPPORTED_FRAME)
            return int(M.MAV_MISSION_ACCEPTED)
        if item.frame not in GLOBAL_FRAMES:
            return int(M.MAV_MISSION_UNSUPPORTED_FRAME)
        if not -90.0 <= item.lat_deg <= 90.0 or (item.x == 0 and item.y == 0):
            return int(M.MAV_MISSION_INVALID_PARAM5_X)
        if not -180.0 <= item.lon_deg <= 180.0:
            return int(M.MAV_MISSION_INVALID_PARAM6_Y)
        if not (math.isfinite(item.z) and -1000.0 <= item.z <= 10000.0):
            return int(M.MAV_MISSION_INVALID_PARAM7)
        if item.command == M.MAV_CMD_NAV_WAYPOINT and math.isfinite(item.param2) and not 0.0 <= item.param2 <= 1000:
            return int(M.MAV_MISSION_INVALID_PARAM2)
    elif item.command == M.MAV_CMD_DO_CHANGE_SPEED:
        if item.frame not in GLOBAL_FRAMES | {M.MAV_FRAME_MISSION}:
            return int(M.MAV_MISSION_UNSUPPORTED_FRAME)
        if not (math.isfinite(item.param2) and (item.param2 in (-1.0, -2.0) or 0.0 < item.param2 <= 100.0)):
            return int(M.MAV_MISSION_INVALID_PARAM2)
    return int(M.MAV_MISSION_ACCEPTED)


class MissionProtocol:
    """Mission transfers of one vehicle.

    get_items() / set_items(items) read and replace the vehicle's mission; set_current(seq) returns
    False for an invalid index; notify(text, severity) sends a STATUSTEXT.
    """

    def __init__(
        self,
        get_items: Callable[[], list[MissionItem]],
        set_items: Callable[[list[MissionItem]], None],
        set_current: Callable[[int], bool],
        notify: Callable[[str, int], None],
    ) -> None:
        self.get_items = get_items
        self.set_items = set_items
        self.set_current = set_current
        self.notify = notify
        self._upload: list[MissionItem] | None = None
        self._upload_count = 0
        self._upload_peer: tuple[int, int] = (0, 0)
        self._upload_send: Callable[[Any], None] | None = None
        self._upload_legacy = False
        self._last_request_s = 0.0
        self._retries = 0
        self._last_upload: tuple[tuple[int, int], int] | None = None
        """(peer, last seq) of the upload completed last: a re-sent last item is ACKed again."""

    def _ack(self, send: Callable[[Any], None], peer: tuple[int, int], result: int, mission_type: int = 0) -> None:
        send(M.MAVLink_mission_ack_message(peer[0], peer[1], result, mission_type))

    def _request(self) -> None:
        assert self._upload is not None and self._upload_send is not None
        seq = len(self._upload)
        peer = self._upload_peer
        if self._upload_legacy:
            self._upload_send(M.MAVLink_mission_request_message(peer[0], peer[1], seq, M.MAV_MISSION_TYPE_MISSION))
        else:
            self._upload_send(M.MAVLink_mission_request_int_message(peer[0], peer[1], seq, M.MAV_MISSION_TYPE_MISSION))
        self._last_request_s = time.monotonic()

    def _abort(self, result: int, why: str) -> None:
        log.warning("mission upload aborted: %s", why)
        if self._upload_send is not None:
            self._ack(self._upload_send, self._upload_peer, result)
        self.notify(f"mission upload failed: {why}", M.MAV_SEVERITY_WARNING)
        self._upload = None

    def tick(self) -> None:
        """Re-request a missing item after RETRY_S, give up after MAX_RETRIES (wall time)."""
        if self._upload is None:
            return
        if time.monotonic() - self._last_request_s > RETRY_S:
            self._retries += 1
            if self._retries > MAX_RETRIES:
                self._abort(int(M.MAV_MISSION_OPERATION_CANCELLED), "timeout")
                return
            self._request()

    def handle(self, msg: Any, send: Callable[[Any], None]) -> bool:
        """Handle a mission message; returns False when ``msg`` is not one."""
        t = msg.get_type()
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = int(getattr(msg, "mission_type", 0))
        if t == "MISSION_COUNT":
            if mtype != M.MAV_MISSION_TYPE_MISSION:
                result = M.MAV_MISSION_ACCEPTED if msg.count == 0 else M.MAV_MISSION_UNSUPPORTED
                self._ack(send, peer, int(result), mtype)
                return True
            if msg.count == 0:
                self._upload = None
                self.set_items([])
                self._ack(send, peer, int(M.MAV_MISSION_ACCEPTED))
                return True
            if msg.count > MAX_ITEMS:
                log.warning("MISSION_COUNT %d > %d", msg.count, MAX_ITEMS)
                self._ack(send, peer, int(M.MAV_MISSION_NO_SPACE))
                return True
            self._last_upload = None
            self._upload, self._upload_count, self._upload_peer = [], int(msg.count), peer
            self._upload_send, self._upload_legacy, self._retries = send, False, 0
            self._request()
            return True
        if t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            if mtype != M.MAV_MISSION_TYPE_MISSION:
                self._ack(send, peer, int(M.MAV_MISSION_UNSUPPORTED), mtype)
                return True
            if self._upload is None:
                done = self._last_upload
                if done is not None and done == (peer, int(msg.seq)):
                    # the last item again: our ACK was lost, the client re-sent it (lossy links) -> ACK again
                    self._ack(send, peer, int(M.MAV_MISSION_ACCEPTED))
                    return True
                log.warning("%s seq %d outside an upload", t, msg.seq)
                self._ack(send, peer, int(M.MAV_MISSION_DENIED))
                return True
            expected = len(self._upload)
            if msg.seq < expected:
                return True  # a duplicate of an item we have (our request crossed it, or a link duplicated it)
            if msg.seq != expected:
                self._abort(int(M.MAV_MISSION_INVALID_SEQUENCE), f"item {msg.seq}, expected {expected}")
                return True
            item = MissionItem.from_msg(msg)
            result = validate_item(item)
            if result != M.MAV_MISSION_ACCEPTED:
                self._abort(result, f"item {msg.seq}: cmd {item.command} frame {item.frame} rejected ({result})")
                return True
            self._upload.append(item)
            self._upload_legacy = t == "MISSION_ITEM"
            self._retries = 0
            if len(self._upload) == self._upload_count:
                items = self._upload
                self._upload = None
                self._last_upload = (peer, len(items) - 1)
                self.set_items(items)
                self._ack(send, peer, int(M.MAV_MISSION_ACCEPTED))
                current = next((i.seq for i in items if i.current), 0)
                self.set_current(current)
            else:
                self._request()
            return True
        if t == "MISSION_REQUEST_LIST":
            n = len(self.get_items()) if mtype == M.MAV_MISSION_TYPE_MISSION else 0
            send(M.MAVLink_mission_count_message(peer[0], peer[1], n, mtype))
            return True
        if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            items = self.get_items()
            if mtype != M.MAV_MISSION_TYPE_MISSION or not 0 <= msg.seq < len(items):
                log.warning("%s for seq %d of %d (type %d)", t, msg.seq, len(items), mtype)
                self._ack(send, peer, int(M.MAV_MISSION_INVALID_SEQUENCE), mtype)
                return True
            send(items[msg.seq].to_msg(peer[0], peer[1], legacy=t == "MISSION_REQUEST"))
            return True
        if t == "MISSION_CLEAR_ALL":
            if mtype in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_ALL):
                self._upload = None
                self.set_items([])
            self._ack(send, peer, int(M.MAV_MISSION_ACCEPTED), mtype)
            return True
        if t == "MISSION_SET_CURRENT":
            if not self.set_current(int(msg.seq)):
                log.warning("MISSION_SET_CURRENT %d out of range", msg.seq)
                self._ack(send, peer, int(M.MAV_MISSION_INVALID_SEQUENCE))
                self.notify(f"mission: no item {msg.seq}", M.MAV_SEVERITY_WARNING)
            return True
        # MISSION_ACK ends a download: nothing to do
        return t == "MISSION_ACK"
