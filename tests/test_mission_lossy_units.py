"""The mission upload on a lossy link, message by message (autopilot.mission, no sockets, a fake
wall clock): what a duplicated or reordered MISSION_COUNT, a stale item, a lost ACK and silence do.
These are the sequences that failed mission uploads through LossyProxy at 20 % loss (issue 19)."""

from __future__ import annotations

from typing import Any

import pytest
from pymavlink.dialects.v20 import common as M

import autopilot.mission as mission
from autopilot.mission import MissionItem, MissionProtocol, Plan


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> Clock:
    c = Clock()
    monkeypatch.setattr(mission.time, "monotonic", c)
    return c


def _proto() -> tuple[MissionProtocol, list[MissionItem]]:
    store: list[MissionItem] = []

    def set_items(items: list[MissionItem]) -> None:
        store[:] = items

    return MissionProtocol({0: Plan(lambda: list(store), set_items)}, lambda _s: True, lambda _t, _s: None), store


def _from(msg: Any) -> Any:
    msg._header = M.MAVLink_header(msg.id, srcSystem=245, srcComponent=190)
    return msg


def _item(seq: int, k: int = 0) -> Any:
    lat, lon = 473977420 + 1000 * seq, 85455940 + k
    return _from(M.MAVLink_mission_item_int_message(1, 1, seq, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 1,
                                                    0, 20, 0, 0, lat, lon, 500.0, 0))  # fmt: skip


def _count(n: int) -> Any:
    return _from(M.MAVLink_mission_count_message(1, 1, n, 0))


def _kinds(sent: list[Any]) -> list[str]:
    out = []
    for m in sent:
        t = m.get_type()
        out.append(f"REQ{m.seq}" if t == "MISSION_REQUEST_INT" else f"ACK{m.type}" if t == "MISSION_ACK" else t)
    return out


def test_a_repeated_count_overtaking_an_item_restarts_without_an_error(clock: Clock) -> None:
    # the client re-sent MISSION_COUNT (our request was late); the link held it back behind item 0
    proto, store = _proto()
    sent: list[Any] = []
    proto.handle(_count(3), sent.append)
    proto.handle(_item(0), sent.append)  # -> REQ1
    proto.handle(_count(3), sent.append)  # the repeated count: restart -> REQ0
    proto.handle(_item(1), sent.append)  # the answer to REQ1: stale now, ignored (it was an abort)
    proto.handle(_item(0), sent.append)
    proto.handle(_item(1), sent.append)
    proto.handle(_item(2), sent.append)
    assert _kinds(sent) == ["REQ0", "REQ1", "REQ0", "REQ1", "REQ2", f"ACK{M.MAV_MISSION_ACCEPTED}"]
    assert [i.seq for i in store] == [0, 1, 2]


def test_after_the_upload_the_last_item_is_acked_again_and_an_earlier_one_ignored(clock: Clock) -> None:
    proto, _ = _proto()
    sent: list[Any] = []
    proto.handle(_count(3), sent.append)
    for s in range(3):
        proto.handle(_item(s), sent.append)
    assert _kinds(sent)[-1] == f"ACK{M.MAV_MISSION_ACCEPTED}"
    del sent[:]
    proto.handle(_item(2), sent.append)  # our ACK was lost: the client sends the last item again
    proto.handle(_item(1), sent.append)  # a stale answer to a re-sent request that crossed item 1 (was DENIED)
    assert _kinds(sent) == [f"ACK{M.MAV_MISSION_ACCEPTED}"]


class _GoesBackClient:
    """A client's upload side as MAVSDK's (MavlinkMissionTransferClient::UploadWorkItem, to 3.x): a request
    for an item it already sent re-sends that item and makes the one after it the next expected; a
    request beyond that is ignored ("sequence incorrect")."""

    def __init__(self) -> None:
        self.next_seq = 0

    def answer(self, request: Any) -> Any | None:
        if request.seq > self.next_seq:
            return None
        self.next_seq = request.seq + 1
        return _item(request.seq)


def test_a_client_that_went_back_to_an_earlier_item_is_followed(clock: Clock) -> None:
    # 20 % loss measured this (1 upload in 30 with MAVSDK): a duplicated request for item 2 reached the
    # client after it had sent item 3; it re-sent item 2 and then ignored our requests for item 4
    proto, store = _proto()
    client = _GoesBackClient()
    sent: list[Any] = []
    proto.handle(_count(6), sent.append)
    for _ in range(4):  # items 0-3 as asked
        proto.handle(client.answer(sent[-1]), sent.append)
    assert _kinds(sent) == ["REQ0", "REQ1", "REQ2", "REQ3", "REQ4"]
    stale = client.answer(_from(M.MAVLink_mission_request_int_message(1, 1, 2, 0)))  # the duplicated REQ2
    assert client.answer(sent[-1]) is None  # the client now ignores our REQ4
    proto.handle(stale, sent.append)
    assert _kinds(sent)[-1] == "REQ3"  # we follow it
    for _ in range(3):
        reply = client.answer(sent[-1])
        assert reply is not None
        proto.handle(reply, sent.append)
    assert _kinds(sent)[-3:] == ["REQ4", "REQ5", f"ACK{M.MAV_MISSION_ACCEPTED}"]
    assert [i.seq for i in store] == list(range(6))


def test_a_duplicate_of_the_previous_item_asks_nothing_again(clock: Clock) -> None:
    proto, _ = _proto()
    sent: list[Any] = []
    proto.handle(_count(4), sent.append)
    proto.handle(_item(0), sent.append)
    proto.handle(_item(1), sent.append)
    proto.handle(_item(1), sent.append)  # a duplicated datagram: the client is where we are
    assert _kinds(sent) == ["REQ0", "REQ1", "REQ2"]


def test_an_item_never_asked_for_is_still_an_invalid_sequence(clock: Clock) -> None:
    proto, store = _proto()
    sent: list[Any] = []
    proto.handle(_count(3), sent.append)
    proto.handle(_item(2), sent.append)
    assert _kinds(sent) == ["REQ0", f"ACK{M.MAV_MISSION_INVALID_SEQUENCE}"]
    assert store == []


def test_requests_are_resent_after_250_ms_and_the_upload_times_out_after_5_s_of_silence(clock: Clock) -> None:
    proto, store = _proto()
    sent: list[Any] = []
    proto.handle(_count(2), sent.append)
    clock.t += 0.2
    proto.tick()
    assert _kinds(sent) == ["REQ0"]
    clock.t += 0.1
    proto.tick()  # 0.3 s after the request: again
    assert _kinds(sent) == ["REQ0", "REQ0"]
    proto.handle(_item(0), sent.append)
    for _ in range(18):  # 4.5 s: re-requested every 0.25 s; duplicates of item 0 keep the transfer alive
        clock.t += 0.25
        proto.tick()
        proto.handle(_item(0), sent.append)
    assert set(_kinds(sent)[2:]) == {"REQ1"}
    clock.t += 1.2
    proto.tick()
    assert _kinds(sent)[-1] == "REQ1"  # 1.2 s without a message from the client: still asking
    n = len(sent)
    for _ in range(12):  # to 4.56 s: one more request (1.48 s), then none after CLIENT_GONE_S = 1.5 s
        clock.t += 0.28
        proto.tick()
    assert _kinds(sent)[n:] == ["REQ1"]
    clock.t += 0.3
    proto.tick()
    assert len(sent) == n + 1
    clock.t += 0.2  # 5.06 s without a message from the client: given up, without an ACK (as PX4; a late
    proto.tick()  # OPERATION_CANCELLED would fail the client's next transfer)
    n = len(sent)
    clock.t += 0.3
    proto.tick()
    assert len(sent) == n and not any(k.startswith("ACK") for k in _kinds(sent))  # no more requests either
    proto.handle(_item(1), sent.append)  # too late
    assert _kinds(sent)[-1] == f"ACK{M.MAV_MISSION_DENIED}"
    assert store == []


def _upload_clean(proto: MissionProtocol, sent: list[Any], n: int = 2) -> None:
    proto.handle(_count(n), sent.append)
    for s in range(n):
        proto.handle(_item(s), sent.append)


def test_a_lossy_clients_final_ack_is_repeated_until_it_sends_a_mission_message(clock: Clock) -> None:
    # MAVSDK does not re-send the last item when the final ACK is lost: it waits, then times out
    proto, _ = _proto()
    sent: list[Any] = []
    _upload_clean(proto, sent)  # a clean link: the ACK once, nothing repeated
    for _ in range(12):
        clock.t += 0.25
        proto.tick()
    assert _kinds(sent) == ["REQ0", "REQ1", f"ACK{M.MAV_MISSION_ACCEPTED}"]
    del sent[:]
    proto.handle(_count(2), sent.append)
    clock.t += 0.3
    proto.tick()  # item 0 did not come: re-requested, the link is lossy
    proto.handle(_item(0), sent.append)
    proto.handle(_item(1), sent.append)
    assert _kinds(sent) == ["REQ0", "REQ0", "REQ1", f"ACK{M.MAV_MISSION_ACCEPTED}"]
    del sent[:]
    for _ in range(3):
        clock.t += 0.26
        proto.tick()
    assert _kinds(sent) == [f"ACK{M.MAV_MISSION_ACCEPTED}"] * 3
    proto.handle(_from(M.MAVLink_mission_request_list_message(1, 1, 0)), sent.append)  # it moved on
    del sent[:]
    for _ in range(12):
        clock.t += 0.26
        proto.tick()
    assert sent == []
    # and at most ACK_REPEATS times for a client that stays silent
    _upload_clean(proto, sent)
    del sent[:]
    for _ in range(40):
        clock.t += 0.26
        proto.tick()
    assert _kinds(sent) == [f"ACK{M.MAV_MISSION_ACCEPTED}"] * mission.ACK_REPEATS


def test_a_duplicate_of_the_last_item_does_not_stop_the_ack_repeats(clock: Clock) -> None:
    proto, _ = _proto()
    sent: list[Any] = []
    proto.handle(_count(2), sent.append)
    proto.handle(_count(2), sent.append)  # repeated: lossy
    _upload_clean(proto, sent)
    del sent[:]
    proto.handle(_item(1), sent.append)  # a duplicated request made the client send it twice
    clock.t += 0.26
    proto.tick()
    assert _kinds(sent) == [f"ACK{M.MAV_MISSION_ACCEPTED}"] * 2


def _request_list() -> Any:
    return _from(M.MAVLink_mission_request_list_message(1, 1, 0))


def _request_item(seq: int) -> Any:
    return _from(M.MAVLink_mission_request_int_message(1, 1, seq, 0))


def test_a_repeated_request_list_right_after_our_count_is_not_answered_twice(clock: Clock) -> None:
    # MAVSDK resets its download on every MISSION_COUNT without dropping the items it has: a second
    # count crossing its request for item 0 made it return the first waypoint twice
    proto, store = _proto()
    store[:] = [mission.MissionItem.from_msg(_item(k)) for k in range(3)]
    sent: list[Any] = []
    proto.handle(_request_list(), sent.append)
    clock.t += 0.05
    proto.handle(_request_list(), sent.append)  # a duplicate, or a retry queued behind the first
    assert _kinds(sent) == ["MISSION_COUNT"]
    proto.handle(_request_item(0), sent.append)
    assert _kinds(sent) == ["MISSION_COUNT", "MISSION_ITEM_INT"] and sent[1].seq == 0
    # once the client moved on, a request list is a new download, however soon
    proto.handle(_request_list(), sent.append)
    assert _kinds(sent)[-1] == "MISSION_COUNT"
    # a retry after a lost count comes later than RETRY_S: answered
    clock.t += mission.RETRY_S + 0.01
    proto.handle(_request_list(), sent.append)
    assert _kinds(sent).count("MISSION_COUNT") == 3 and sent[-1].count == 3


def test_a_client_that_went_quiet_is_not_asked_again_until_it_speaks(clock: Clock) -> None:
    # MAVSDK gives an item up after 5 sends; our requests must not reach its next upload before its count
    proto, store = _proto()
    sent: list[Any] = []
    proto.handle(_count(2), sent.append)
    proto.handle(_item(0), sent.append)  # -> REQ1, then silence
    for _ in range(12):  # 3.1 s
        clock.t += 0.26
        proto.tick()
    # the request, then a re-request every tick (0.26 s > RETRY_S) while silent for less than 1.5 s
    assert _kinds(sent) == ["REQ0"] + ["REQ1"] * 6
    proto.handle(_item(1), sent.append)  # a client that re-sends on its own (QGC, pymavlink) carries on
    assert _kinds(sent)[-1] == f"ACK{M.MAV_MISSION_ACCEPTED}" and [i.seq for i in store] == [0, 1]
    # MAVSDK's next call: a new count restarts an upload left quiet
    proto.handle(_count(3), sent.append)
    proto.handle(_item(0), sent.append)
    for _ in range(8):
        clock.t += 0.26
        proto.tick()
    n = len(sent)
    proto.handle(_count(3), sent.append)
    assert _kinds(sent)[n:] == ["REQ0"]
