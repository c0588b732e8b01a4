"""The ground station on a lossy link (ground_station.sequencer), message by message with a fake link and
the simulated clock: what it sends again when an answer does not come, and that it stops once it came."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ground_station.link import GcsLink, Received
from ground_station.sequencer import GroundStation, M


class FakeLink(GcsLink):
    """GcsLink's helpers (command, set_mode, ...) over lists instead of a socket."""

    def __init__(self) -> None:  # no socket
        self.inbox: list[Received] = []
        self.sent: list[Any] = []
        self.addr_of = {1: ("127.0.0.1", 1)}

    def receive(self) -> list[Received]:
        got, self.inbox = self.inbox, []
        return got

    def send(self, sysid: int, msg: Any) -> bool:
        self.sent.append(msg)
        return True

    def deliver(self, msg: Any) -> None:
        msg._header = M.MAVLink_header(msg.id, srcSystem=1, srcComponent=1)
        self.inbox.append(Received(1, msg))

    def take(self) -> list[str]:
        out = []
        for m in self.sent:
            t = m.get_type()
            if t == "COMMAND_LONG":
                stream = m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL
                out.append(f"CMD{m.command}" + (f":{int(m.param1)}" if stream else ""))
            elif t in ("MISSION_ITEM_INT", "MISSION_SET_CURRENT"):
                out.append(f"{t}{m.seq}")
            elif t != "HEARTBEAT":
                out.append(t)
        self.sent = []
        return out


def _heartbeat(mode: tuple[int, int] = (7, 0), armed: bool = False) -> Any:
    custom = (mode[0] << 16) | (mode[1] << 24)
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_PX4, base, custom, 4, 3)


def _gs(course3d_path: Path) -> tuple[GroundStation, FakeLink]:
    from flightsim.scenario import load_scenario

    link = FakeLink()
    return GroundStation(load_scenario(course3d_path), 1, link), link


def test_stream_requests_go_again_until_each_is_acknowledged(course3d_path: Path) -> None:
    gs, link = _gs(course3d_path)
    link.deliver(_heartbeat())
    gs.poll(10.0)
    streams = [f"CMD{M.MAV_CMD_SET_MESSAGE_INTERVAL}:{mid}" for mid in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
               M.MAVLINK_MSG_ID_DISTANCE_SENSOR, M.MAVLINK_MSG_ID_MISSION_CURRENT)]  # fmt: skip
    assert link.take() == [*streams, "MISSION_COUNT"]  # a clean link: each once
    for _ in range(2):  # one of the three ACKs lost: which is unknown, so all three go again
        link.deliver(M.MAVLink_command_ack_message(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_RESULT_ACCEPTED))
    gs.poll(10.9)
    assert link.take() == []
    gs.poll(11.1)
    assert link.take() == streams
    for _ in range(3):
        link.deliver(M.MAVLink_command_ack_message(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_RESULT_ACCEPTED))
    gs.poll(12.0)
    gs.poll(13.0)
    assert [k for k in link.take() if k.startswith("CMD")] == []


def test_the_upload_sends_the_item_asked_for_last_again_then_stops_at_the_ack(course3d_path: Path) -> None:
    gs, link = _gs(course3d_path)
    link.deliver(_heartbeat())
    gs.poll(10.0)
    assert link.take()[-1] == "MISSION_COUNT"
    gs.poll(12.1)  # no request came: the count again
    assert link.take()[-1] == "MISSION_COUNT"
    link.deliver(M.MAVLink_mission_request_int_message(255, 190, 0, 0))
    gs.poll(12.2)
    assert link.take()[-1] == "MISSION_ITEM_INT0"
    gs.poll(14.3)  # the item (or the next request) was lost: the item again, not the count
    assert link.take()[-1] == "MISSION_ITEM_INT0"
    last = len(gs.uavs[0].items) - 1
    link.deliver(M.MAVLink_mission_request_int_message(255, 190, last, 0))
    gs.poll(14.4)
    assert link.take()[-1] == f"MISSION_ITEM_INT{last}"
    gs.poll(16.5)  # the ACK was lost: the last item again (the vehicle ACKs it again)
    assert link.take()[-1] == f"MISSION_ITEM_INT{last}"
    link.deliver(M.MAVLink_mission_ack_message(255, 190, M.MAV_MISSION_ACCEPTED, 0))
    gs.poll(16.6)
    gs.poll(19.0)
    assert gs.uavs[0].uploaded and not [k for k in link.take() if k.startswith("MISSION")]


def test_the_hold_of_a_uav_that_ended_goes_again_until_its_heartbeat_shows_loiter(course3d_path: Path) -> None:
    gs, link = _gs(course3d_path)
    link.deliver(_heartbeat((6, 0), armed=True))  # OFFBOARD: its episode starts
    gs.poll(10.0)
    u = gs.uavs[0]
    assert u.start_s is not None
    gs.update(10.0)
    gs._end(u, "done")
    hold = f"CMD{M.MAV_CMD_DO_SET_MODE}"
    assert hold in link.take()
    link.deliver(_heartbeat((6, 0), armed=True))  # still OFFBOARD: the hold was lost
    gs.poll(10.5)
    assert hold not in link.take()
    gs.poll(11.1)
    assert hold in link.take()
    link.deliver(_heartbeat((4, 3), armed=True))  # LOITER
    gs.poll(12.2)
    gs.poll(13.3)
    assert hold not in link.take()


def test_a_collision_statustext_counts_and_names_what_was_hit(course3d_path: Path) -> None:
    """The SITL words a crash "Collision with <detail>: crashed" (autopilot/vehicle.py); the ground station's
    trajectory counts it and keeps the first one's kind."""
    gs, link = _gs(course3d_path)
    link.deliver(_heartbeat((6, 0), armed=True))
    gs.poll(10.0)
    for text in ("Collision with UAV 3: crashed", "Collision with obstacle 2 (box): crashed"):
        link.deliver(M.MAVLink_statustext_message(M.MAV_SEVERITY_CRITICAL, text.encode()))
    gs.poll(10.1)
    (traj,) = gs.trajectories()
    assert (traj.collisions, traj.hit) == (2, "uav")
    gs, link = _gs(course3d_path)  # a crash worded otherwise is counted, its kind unknown, and nothing raises
    link.deliver(_heartbeat((6, 0), armed=True))
    gs.poll(10.0)
    link.deliver(M.MAVLink_statustext_message(M.MAV_SEVERITY_CRITICAL, b"Collision with a kite"))
    gs.poll(10.1)
    (traj,) = gs.trajectories()
    assert (traj.collisions, traj.hit) == (1, "")
