"""The MAVLink mission microservice: upload, download, clear, set current, for each plan type.

Items are stored as :class:`MissionItem` (MISSION_ITEM_INT fields; legacy float MISSION_ITEMs are
converted). Every error is answered as the protocol says: a MISSION_ACK with the MAV_MISSION_RESULT
(INVALID_SEQUENCE, UNSUPPORTED, UNSUPPORTED_FRAME, INVALID_PARAMn, NO_SPACE, DENIED) and a log
line; an aborted upload keeps the previous plan. The plans a vehicle keeps are :class:`Plan`s by
mission_type (MISSION here; FENCE and RALLY items are validated by autopilot.fence); a type without
a plan downloads as empty and its uploads are refused with MAV_MISSION_UNSUPPORTED. One upload at a
time, as PX4. Protocol timeouts are in wall-clock time (they concern the link, not the flight).

Lossy links, as PX4's MavlinkMissionManager: during an upload the request for the expected item is
sent again whenever nothing was sent for RETRY_S (PX4's MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT, 250 ms)
while the client was heard within CLIENT_GONE_S (beyond PX4: see there), and the upload is given
up (a STATUSTEXT, no MISSION_ACK, as PX4: a late OPERATION_CANCELLED would fail
the client's next transfer) when nothing came from the client for PROTOCOL_TIMEOUT_S (PX4's
MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT, 5 s). A duplicated item
is ignored; so is a stale one, an answer to one of our requests that crossed a re-sent request or
MISSION_COUNT (any seq up to the highest we requested in this upload); an item we never asked for is
a protocol error (INVALID_SEQUENCE). An item older than the one before the expected one means the
client went back: MAVSDK answers a stale (duplicated or reordered) request for an earlier item by
re-sending it and then waits for a request of the item after it, ignoring ours for the expected one
until it gives up (measured: 1 in 30 uploads at 20 % loss), so the upload continues from the item
after the one re-sent (items already received come again, unchanged). A repeated MISSION_COUNT
restarts the transfer from item 0 (the client's retry when our request was lost, or a new upload).
After an upload completed, the last item again is ACKed again (the client lost our ACK) and an
earlier item of it is a stale duplicate, ignored (PX4 answers that with MAV_MISSION_ERROR, which
fails a client whose re-sent request crossed ours).
A client that has shown a lossy link (we had to re-request an item, or got a duplicate, a stale item or
a repeated count from it) gets the final ACCEPTED again every RETRY_S, ACK_REPEATS times, until it sends
a mission message other than an item (a re-sent item of that upload is a duplicate): MAVSDK does not
re-send the last item when that ACK is lost, it waits and times out (PX4 loses such uploads too). On a
clean link nothing is repeated.

Downloads: a MISSION_REQUEST_LIST is answered with MISSION_COUNT, except a repeat from the same client
for the same type within RETRY_S of our count with nothing else from it in between (a duplicated
datagram, or a client retry queued behind the first while we were slow): MAVSDK (to 3.x) resets its
download to item 0 on every MISSION_COUNT without dropping the items it already has, so a second count
that crosses its first item request makes it return the first waypoint twice. A retry after a lost
count comes later than RETRY_S (MAVSDK waits 0.5 s) and is answered.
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
    M.MAV_CMD_NAV_LOITER_TIME,
    M.MAV_CMD_NAV_LOITER_TURNS,
    M.MAV_CMD_NAV_LOITER_TO_ALT,
    M.MAV_CMD_DO_JUMP,
    M.MAV_CMD_DO_LAND_START,
}
LOITER_COMMANDS = {
    M.MAV_CMD_NAV_LOITER_UNLIM,
    M.MAV_CMD_NAV_LOITER_TIME,
    M.MAV_CMD_NAV_LOITER_TURNS,
    M.MAV_CMD_NAV_LOITER_TO_ALT,
}
POSITION_COMMANDS = {M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_TAKEOFF} | LOITER_COMMANDS
GLOBAL_FRAMES = {
    M.MAV_FRAME_GLOBAL,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    M.MAV_FRAME_GLOBAL_INT,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
}
RELATIVE_FRAMES = {M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
MAX_ITEMS = 500
RETRY_S = 0.25
"""Upload: the request for the expected item is sent again after this long without sending (wall s)."""
PROTOCOL_TIMEOUT_S = 5.0
"""Upload: given up after this long without a message from the client (wall s)."""
CLIENT_GONE_S = 1.5
"""Upload: no more re-requests after this long without a message from the client (wall s); the upload
stays open until PROTOCOL_TIMEOUT_S for a re-sent item or a new MISSION_COUNT. MAVSDK sends an item at
most 5 times (its 0.5 s waits count too): after 6 unanswered requests it has given up, and a request of
ours that reaches its *next* upload before its MISSION_COUNT got through switches that upload to
waiting for requests, so it never sends its count again and fails too (three failed calls in a row
at 20 % loss before this)."""
ACK_REPEATS = 8
"""A lossy client's final MISSION_ACK ACCEPTED is sent again up to this many times (every RETRY_S: 2 s,
within MAVSDK's 5 x 0.5 s wait for it), until the client sends a mission message."""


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
    mission_type: int = 0
    """MAV_MISSION_TYPE of the plan the item belongs to (MISSION 0, FENCE 1, RALLY 2)."""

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
            int(getattr(msg, "mission_type", 0)),
        )  # fmt: skip

    def to_msg(self, target_system: int, target_component: int, legacy: bool = False) -> Any:
        if legacy:
            frame = {M.MAV_FRAME_GLOBAL_INT: M.MAV_FRAME_GLOBAL}.get(self.frame, self.frame)
            frame = {M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: M.MAV_FRAME_GLOBAL_RELATIVE_ALT}.get(frame, frame)
            return M.MAVLink_mission_item_message(
                target_system, target_component, self.seq, frame, self.command, self.current, self.autocontinue,
                self.param1, self.param2, self.param3, self.param4, self.lat_deg, self.lon_deg, self.z,
                self.mission_type,
            )  # fmt: skip
        return M.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current, self.autocontinue,
            self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z, self.mission_type,
        )  # fmt: skip


def check_global_position(item: MissionItem) -> int:
    """MAV_MISSION_ACCEPTED for an item in a global frame with a valid latitude / longitude, else the
    MAV_MISSION_RESULT error (UNSUPPORTED_FRAME, INVALID_PARAM5_X, INVALID_PARAM6_Y); any plan type."""
    if item.frame not in GLOBAL_FRAMES:
        return int(M.MAV_MISSION_UNSUPPORTED_FRAME)
    if not -90.0 <= item.lat_deg <= 90.0 or (item.x == 0 and item.y == 0):
        return int(M.MAV_MISSION_INVALID_PARAM5_X)
    if not -180.0 <= item.lon_deg <= 180.0:
        return int(M.MAV_MISSION_INVALID_PARAM6_Y)
    return int(M.MAV_MISSION_ACCEPTED)


def validate_item(item: MissionItem) -> int:
    """MAV_MISSION_ACCEPTED, or the MAV_MISSION_RESULT error for an item this vehicle cannot fly."""
    if item.command not in SUPPORTED_COMMANDS:
        return int(M.MAV_MISSION_UNSUPPORTED)
    if item.command in POSITION_COMMANDS or item.command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        if item.command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            if item.frame not in GLOBAL_FRAMES | {M.MAV_FRAME_MISSION}:
                return int(M.MAV_MISSION_UNSUPPORTED_FRAME)
            return int(M.MAV_MISSION_ACCEPTED)
        where = check_global_position(item)
        if where != M.MAV_MISSION_ACCEPTED:
            return where
        if not (math.isfinite(item.z) and -1000.0 <= item.z <= 10000.0):
            return int(M.MAV_MISSION_INVALID_PARAM7)
        if item.command == M.MAV_CMD_NAV_WAYPOINT and math.isfinite(item.param2) and not 0.0 <= item.param2 <= 1000:
            return int(M.MAV_MISSION_INVALID_PARAM2)
        timed = item.command in (M.MAV_CMD_NAV_LOITER_TIME, M.MAV_CMD_NAV_LOITER_TURNS)
        if timed and not (math.isfinite(item.param1) and item.param1 >= 0.0):
            return int(M.MAV_MISSION_INVALID_PARAM1)
    elif item.command == M.MAV_CMD_DO_CHANGE_SPEED:
        if item.frame not in GLOBAL_FRAMES | {M.MAV_FRAME_MISSION}:
            return int(M.MAV_MISSION_UNSUPPORTED_FRAME)
        if not (math.isfinite(item.param2) and (item.param2 in (-1.0, -2.0) or 0.0 < item.param2 <= 100.0)):
            return int(M.MAV_MISSION_INVALID_PARAM2)
    elif item.command == M.MAV_CMD_DO_JUMP:
        if not (math.isfinite(item.param1) and item.param1 >= 0 and item.param1 == int(item.param1)):
            return int(M.MAV_MISSION_INVALID_PARAM1)
        if not (math.isfinite(item.param2) and item.param2 >= -1):
            return int(M.MAV_MISSION_INVALID_PARAM2)
    return int(M.MAV_MISSION_ACCEPTED)


def check_mission_plan(items: list[MissionItem]) -> tuple[int, str]:
    """(MAV_MISSION_ACCEPTED, "") or (error, why) for a whole mission: DO_JUMP targets another
    item of it (PX4's MissionFeasibility rejects a jump out of the mission or onto itself)."""
    for item in items:
        if item.command == M.MAV_CMD_DO_JUMP:
            target = int(item.param1)
            if not 0 <= target < len(items) or target == item.seq:
                return int(M.MAV_MISSION_INVALID_PARAM1), f"item {item.seq}: DO_JUMP to {target} is not another item"
    return int(M.MAV_MISSION_ACCEPTED), ""


def _accept_all(_items: list[MissionItem]) -> tuple[int, str]:
    return int(M.MAV_MISSION_ACCEPTED), ""


@dataclass
class Plan:
    """One plan type a vehicle keeps: read it, replace it, and check an item and a whole upload."""

    get_items: Callable[[], list[MissionItem]]
    set_items: Callable[[list[MissionItem]], None]
    validate: Callable[[MissionItem], int] = validate_item
    """MAV_MISSION_RESULT of one item."""
    check: Callable[[list[MissionItem]], tuple[int, str]] = _accept_all
    """(MAV_MISSION_RESULT, why) of a complete upload, before it replaces the plan."""


class MissionProtocol:
    """Plan transfers of one vehicle.

    plans: the vehicle's plans by MAV_MISSION_TYPE (a type missing here downloads as empty and
    refuses uploads); set_current(seq) sets the current mission item (False for an invalid index);
    notify(text, severity) sends a STATUSTEXT.
    """

    def __init__(
        self, plans: dict[int, Plan], set_current: Callable[[int], bool], notify: Callable[[str, int], None]
    ) -> None:
        self.plans = plans
        self.set_current = set_current
        self.notify = notify
        self._upload: list[MissionItem] | None = None
        self._upload_type = 0
        self._upload_count = 0
        self._upload_peer: tuple[int, int] = (0, 0)
        self._upload_send: Callable[[Any], None] | None = None
        self._upload_legacy = False
        self._last_request_s = 0.0
        self._last_recv_s = 0.0
        self._max_requested = -1
        """The highest seq requested in this upload (across restarts by a repeated MISSION_COUNT)."""
        self._lossy: set[tuple[int, int]] = set()
        """Clients whose link lost or duplicated a transfer's messages (module docstring)."""
        self._ack_repeat: tuple[Callable[[Any], None], tuple[int, int], int, float, int] | None = None
        """(send, peer, mission type, next time, repeats left) of a final ACK being repeated."""
        self._count_sent: tuple[tuple[int, int], int, float] | None = None
        """(peer, mission type, wall time) of the last MISSION_COUNT answering a request list, until that
        client sends anything else."""
        self._last_upload: tuple[tuple[int, int], int, int] | None = None
        """(peer, last seq, mission type) of the upload completed last: a re-sent last item is ACKed again,
        an earlier one is ignored."""

    def _ack(self, send: Callable[[Any], None], peer: tuple[int, int], result: int, mission_type: int = 0) -> None:
        send(M.MAVLink_mission_ack_message(peer[0], peer[1], result, mission_type))

    def _request(self) -> None:
        assert self._upload is not None and self._upload_send is not None
        seq = len(self._upload)
        peer, mtype = self._upload_peer, self._upload_type
        if self._upload_legacy:
            self._upload_send(M.MAVLink_mission_request_message(peer[0], peer[1], seq, mtype))
        else:
            self._upload_send(M.MAVLink_mission_request_int_message(peer[0], peer[1], seq, mtype))
        self._last_request_s = time.monotonic()
        self._max_requested = max(self._max_requested, seq)

    def _abort(self, result: int, why: str, ack: bool = True) -> None:
        log.warning("plan upload (type %d) aborted: %s", self._upload_type, why)
        if self._upload_send is not None and ack:
            self._ack(self._upload_send, self._upload_peer, result, self._upload_type)
        kinds = {M.MAV_MISSION_TYPE_FENCE: "geofence", M.MAV_MISSION_TYPE_RALLY: "rally"}
        kind = kinds.get(self._upload_type, "mission")
        self.notify(f"{kind} upload failed: {why}", M.MAV_SEVERITY_WARNING)
        self._upload = None

    def tick(self) -> None:
        """Re-request the expected item RETRY_S after the last request; give up PROTOCOL_TIMEOUT_S after the
        client's last message (wall time)."""
        now = time.monotonic()
        if self._ack_repeat is not None and now >= self._ack_repeat[3]:
            send, peer, mtype, _, left = self._ack_repeat
            self._ack(send, peer, int(M.MAV_MISSION_ACCEPTED), mtype)
            self._ack_repeat = (send, peer, mtype, now + RETRY_S, left - 1) if left > 1 else None
        if self._upload is None:
            return
        if now - self._last_recv_s > PROTOCOL_TIMEOUT_S:
            self._abort(int(M.MAV_MISSION_OPERATION_CANCELLED), "timeout", ack=False)  # the client is gone
        elif now - self._last_request_s > RETRY_S and now - self._last_recv_s < CLIENT_GONE_S:
            self._lossy.add(self._upload_peer)  # the item (or our request) did not come
            self._request()

    def _store(self, mtype: int, items: list[MissionItem]) -> None:
        self.plans[mtype].set_items(items)

    def handle(self, msg: Any, send: Callable[[Any], None]) -> bool:
        """Handle a mission message; returns False when ``msg`` is not one."""
        t = msg.get_type()
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = int(getattr(msg, "mission_type", 0))
        plan = self.plans.get(mtype)
        moved_on = t.startswith("MISSION_") and t not in ("MISSION_ITEM", "MISSION_ITEM_INT")  # not a re-sent item
        if self._ack_repeat is not None and self._ack_repeat[1] == peer and moved_on:
            self._ack_repeat = None  # the client moved on: it has our ACK
        last_count = self._count_sent
        repeat_list = (t == "MISSION_REQUEST_LIST" and last_count is not None and last_count[:2] == (peer, mtype)
                       and time.monotonic() - last_count[2] < RETRY_S)  # fmt: skip
        from_counted = last_count is not None and last_count[0] == peer
        if from_counted and t.startswith("MISSION_") and t != "MISSION_REQUEST_LIST":
            self._count_sent = None  # the client sent something after our count
        if t == "MISSION_COUNT":
            if plan is None:
                result = M.MAV_MISSION_ACCEPTED if msg.count == 0 else M.MAV_MISSION_UNSUPPORTED
                self._ack(send, peer, int(result), mtype)
                return True
            if msg.count == 0:
                if self._upload_type == mtype:
                    self._upload = None
                self._store(mtype, [])
                self._ack(send, peer, int(M.MAV_MISSION_ACCEPTED), mtype)
                return True
            if msg.count > MAX_ITEMS:
                log.warning("MISSION_COUNT %d > %d", msg.count, MAX_ITEMS)
                self._ack(send, peer, int(M.MAV_MISSION_NO_SPACE), mtype)
                return True
            same = self._upload is not None and (self._upload_peer, self._upload_type) == (peer, mtype)
            if same:
                self._lossy.add(peer)  # our request (or its count) was lost or duplicated
            else:
                self._max_requested = -1  # a new upload (a repeated count restarts this one: stale items ignored)
            self._last_upload = None
            self._upload, self._upload_count, self._upload_peer = [], int(msg.count), peer
            self._upload_send, self._upload_legacy, self._upload_type = send, False, mtype
            self._last_recv_s = time.monotonic()
            self._request()
            return True
        if t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            if plan is None:
                self._ack(send, peer, int(M.MAV_MISSION_UNSUPPORTED), mtype)
                return True
            if self._upload is None or mtype != self._upload_type:
                done = self._last_upload
                if self._upload is None and done is not None and done == (peer, int(msg.seq), mtype):
                    # the last item again: our ACK was lost, the client re-sent it (lossy links) -> ACK again
                    self._lossy.add(peer)
                    self._ack(send, peer, int(M.MAV_MISSION_ACCEPTED), mtype)
                    return True
                stale = done is not None and (done[0], done[2]) == (peer, mtype) and 0 <= msg.seq < done[1]
                if self._upload is None and stale:
                    self._lossy.add(peer)
                    return True  # an earlier item of that upload: a stale duplicate (module docstring)
                log.warning("%s seq %d (type %d) outside an upload", t, msg.seq, mtype)
                self._ack(send, peer, int(M.MAV_MISSION_DENIED), mtype)
                return True
            expected = len(self._upload)
            if peer == self._upload_peer:
                self._last_recv_s = time.monotonic()
            if 0 <= msg.seq < expected - 1:
                # the client went back: it answered a stale request of ours for this item and now waits
                # for a request of the one after it, ignoring ours (MAVSDK) -> follow it (module docstring)
                self._lossy.add(peer)
                del self._upload[msg.seq + 1 :]
                self._request()
                return True
            if msg.seq != expected and 0 <= msg.seq <= self._max_requested:
                self._lossy.add(peer)
                return True  # a duplicate, or an answer to a request that crossed a re-sent one (module docstring)
            if msg.seq != expected:
                self._abort(int(M.MAV_MISSION_INVALID_SEQUENCE), f"item {msg.seq}, expected {expected}")
                return True
            item = MissionItem.from_msg(msg)
            result = plan.validate(item)
            if result != M.MAV_MISSION_ACCEPTED:
                self._abort(result, f"item {msg.seq}: cmd {item.command} frame {item.frame} rejected ({result})")
                return True
            self._upload.append(item)
            self._upload_legacy = t == "MISSION_ITEM"
            if len(self._upload) == self._upload_count:
                items = self._upload
                result, why = plan.check(items)
                if result != M.MAV_MISSION_ACCEPTED:
                    self._abort(result, why)
                    return True
                self._upload = None
                self._last_upload = (peer, len(items) - 1, mtype)
                self._store(mtype, items)
                self._ack(send, peer, int(M.MAV_MISSION_ACCEPTED), mtype)
                if peer in self._lossy:
                    self._ack_repeat = (send, peer, mtype, time.monotonic() + RETRY_S, ACK_REPEATS)
                if mtype == M.MAV_MISSION_TYPE_MISSION:
                    self.set_current(next((i.seq for i in items if i.current), 0))
            else:
                self._request()
            return True
        if t == "MISSION_REQUEST_LIST":
            if repeat_list:
                log.debug("repeated MISSION_REQUEST_LIST from %s within %.2f s of our count: ignored", peer, RETRY_S)
                return True
            n = len(plan.get_items()) if plan is not None else 0
            send(M.MAVLink_mission_count_message(peer[0], peer[1], n, mtype))
            self._count_sent = (peer, mtype, time.monotonic())
            return True
        if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            items = plan.get_items() if plan is not None else []
            if not 0 <= msg.seq < len(items):
                log.warning("%s for seq %d of %d (type %d)", t, msg.seq, len(items), mtype)
                self._ack(send, peer, int(M.MAV_MISSION_INVALID_SEQUENCE), mtype)
                return True
            send(items[msg.seq].to_msg(peer[0], peer[1], legacy=t == "MISSION_REQUEST"))
            return True
        if t == "MISSION_CLEAR_ALL":
            for k in self.plans if mtype == M.MAV_MISSION_TYPE_ALL else [mtype] if plan is not None else []:
                if self._upload is not None and self._upload_type == k:
                    self._upload = None
                self._store(k, [])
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
