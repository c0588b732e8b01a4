"""PX4 v1.15 fixed-wing behaviours flown on the in-process SITL (real JSBSim, simulated time, no sockets
used): loiter items, DO_JUMP, the mission landing, geofence breach -> GF_ACTION, RTL to a rally point,
OFFBOARD position / velocity setpoints and their loss, DO_ORBIT. Deadlines are simulated seconds."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from autopilot.mission import MissionItem
from autopilot.modes import FlightMode
from autopilot.sitl import Sitl, SitlConfig
from autopilot.testing import open_scenario
from autopilot.vehicle import PositionTarget, Vehicle
from flightsim.scenario import load_scenario

ALT_M = 40.0
OFFSETS = itertools.count(7700, 10)
"""Port offsets of this file's SITLs, one per test (7700..7790; the sockets are bound though unused)."""
REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


@pytest.fixture
def flying(tmp_path: Path) -> Iterator[tuple[Sitl, Vehicle]]:
    """One vehicle launched and loitering at ALT_M above home (each test its own ports)."""
    scn = load_scenario(open_scenario(tmp_path / "open.toml"))
    sitl = Sitl(scn, SitlConfig(count=1, port_offset=next(OFFSETS)))
    try:
        v = sitl.vehicles[0]
        assert v.params.set("MIS_TAKEOFF_ALT", ALT_M) is None
        assert v.arm() == M.MAV_RESULT_ACCEPTED and v.takeoff() == M.MAV_RESULT_ACCEPTED
        run_until(sitl, lambda: v.mode == FlightMode.LOITER and v.in_air, 120.0, "takeoff")
        yield sitl, v
    finally:
        sitl.close()


def run_until(sitl: Sitl, done: Callable[[], bool], within_s: float, what: str,
              each: Callable[[], None] | None = None) -> None:  # fmt: skip
    """Step until done() (simulated deadline within_s from now); each() runs after every step."""
    v = sitl.vehicles[0]
    end = v.time_s + within_s
    while not done():
        assert v.time_s < end, f"{what}: not within {within_s} s (mode {v.mode.name}, item {v.mission_current})"
        sitl.step()
        if each is not None:
            each()


def item(v: Vehicle, seq: int, cmd: int, north_m: float, east_m: float, alt_m: float,
         p1: float = 0.0, p2: float = 0.0, p3: float = 0.0, mission_type: int = 0) -> MissionItem:  # fmt: skip
    home = v.home_ned_m
    lat, lon, _ = v.ned_to_lla(np.array([home[0] + north_m, home[1] + east_m, 0.0]))
    return MissionItem(seq, REL, cmd, 0, 1, p1, p2, p3, math.nan, round(lat * 1e7), round(lon * 1e7), alt_m,
                       mission_type)  # fmt: skip


def from_home(v: Vehicle) -> np.ndarray:
    return v.estimate.pos_ned_m - v.home_ned_m


class Recorder:
    """Collects the vehicle's STATUSTEXTs before the node sends (and clears) them."""

    def __init__(self, v: Vehicle) -> None:
        self.texts: list[str] = []
        orig = v.say

        def say(text: str, severity: int = M.MAV_SEVERITY_INFO) -> None:
            self.texts.append(text)
            orig(text, severity)

        v.say = say  # type: ignore[method-assign]


def test_loiter_time_do_jump_and_mission_landing(flying: tuple[Sitl, Vehicle]) -> None:
    """WP, LOITER_TIME 20 s (heading required), DO_JUMP to 0 once, WP, NAV_LAND 1100 m south: the items
    in PX4's order (the jump flies 0-1 twice), the loiter lasts >= 20 s on its circle, the landing
    touches down on the approach line short of (or just past) the land point and disarms."""
    sitl, v = flying
    items = [
        item(v, 0, M.MAV_CMD_NAV_WAYPOINT, 300, 0, ALT_M),
        item(v, 1, M.MAV_CMD_NAV_LOITER_TIME, 300, 300, ALT_M, p1=20.0, p2=1.0, p3=60.0),
        MissionItem(2, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_JUMP, 0, 1, 0.0, 1.0, 0.0, 0.0, 0, 0, 0.0),
        item(v, 3, M.MAV_CMD_NAV_WAYPOINT, 0, 400, ALT_M),
        item(v, 4, M.MAV_CMD_NAV_LAND, -700, 400, 0.0),
    ]
    v.set_mission(items)
    assert v.set_mode(FlightMode.MISSION) == M.MAV_RESULT_ACCEPTED
    rec = Recorder(v)
    sequence, entered, loiter_s = [0], {}, []

    def watch() -> None:
        if v.mission_current != sequence[-1]:
            if sequence[-1] == 1:
                loiter_s.append(v.time_s - entered[1])
            sequence.append(v.mission_current)
            entered[v.mission_current] = v.time_s

    run_until(sitl, lambda: v.landed, 400.0, "the mission and its landing", watch)
    assert sequence == [0, 1, 2, 0, 1, 2, 3, 4, 5]
    reached = [int(t.rsplit(" ", 1)[1]) for t in rec.texts if t.startswith("Reached mission item")]
    assert reached == [0, 1, 0, 1, 3, 4]  # DO items are never "reached"
    assert len(loiter_s) == 2 and all(t >= 20.0 for t in loiter_s), loiter_s
    assert not v.crashed and v.landed
    touch = from_home(v)
    assert abs(touch[1] - 400.0) < 20.0  # on the approach line (north-south through the land point)
    assert -700.0 - 80.0 < touch[0] < -700.0 + 150.0, touch  # at most 150 m short, 80 m long
    run_until(sitl, lambda: not v.armed, v.params["COM_DISARM_LAND"] + 1.0, "disarm after landing")


def test_loiter_turns_and_loiter_to_alt(flying: tuple[Sitl, Vehicle]) -> None:
    """LOITER_TURNS 2 (radius 80 m, counter-clockwise) sweeps two turns about its point; LOITER_TO_ALT
    ends once at its height (climbing 40 m on the circle)."""
    sitl, v = flying
    v.set_mission([
        item(v, 0, M.MAV_CMD_NAV_LOITER_TURNS, 400, 0, ALT_M, p1=2.0, p3=-80.0),
        item(v, 1, M.MAV_CMD_NAV_LOITER_TO_ALT, 400, 0, ALT_M + 40.0, p2=80.0),
        item(v, 2, M.MAV_CMD_NAV_WAYPOINT, 0, 0, ALT_M + 40.0),
    ])  # fmt: skip
    assert v.set_mode(FlightMode.MISSION) == M.MAV_RESULT_ACCEPTED
    centre = v.home_ned_m[:2] + np.array([400.0, 0.0])
    swept, last, ccw = [0.0], [None], []

    def watch() -> None:
        if v.mission_current == 0 and v._item_reached_s is not None:
            rel = v.estimate.pos_ned_m[:2] - centre
            ang = math.atan2(rel[1], rel[0])
            if last[0] is not None:
                swept[0] += (ang - last[0] + math.pi) % (2 * math.pi) - math.pi
            last[0] = ang
            vel = v.estimate.vel_ned_m_s[:2]
            ccw.append(rel[0] * vel[1] - rel[1] * vel[0] < 0)

    run_until(sitl, lambda: v.mission_current >= 1, 200.0, "LOITER_TURNS", watch)
    assert 4 * math.pi - 0.3 <= abs(swept[0]) <= 4 * math.pi + 0.5, swept
    assert np.mean(ccw) > 0.95  # negative radius: counter-clockwise
    run_until(sitl, lambda: v.mission_current >= 2, 200.0, "LOITER_TO_ALT")
    assert float(-v.estimate.pos_ned_m[2]) - v.home_alt_m >= ALT_M + 40.0 - v.params["NAV_FW_ALT_RAD"]


@pytest.mark.parametrize(("action", "mode"), [(2, FlightMode.LOITER), (3, FlightMode.RTL), (4, None)])
def test_fence_breach_takes_gf_action(flying: tuple[Sitl, Vehicle], action: int, mode: FlightMode | None) -> None:
    """A 350 m inclusion circle about home and a waypoint 800 m north: on the breach GF_ACTION 2 holds
    (loiters there), 3 returns, 4 terminates (HEARTBEAT FLIGHT_TERMINATION, throttle off)."""
    sitl, v = flying
    rec = Recorder(v)
    assert v.params.set("GF_ACTION", float(action)) is None
    v.set_fence([item(v, 0, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 0, 0, 0.0, p1=350.0, mission_type=1)])
    v.set_mission([item(v, 0, M.MAV_CMD_NAV_WAYPOINT, 800, 0, ALT_M)])
    assert v.set_mode(FlightMode.MISSION) == M.MAV_RESULT_ACCEPTED
    run_until(sitl, lambda: any(t.startswith("Geofence breached") for t in rec.texts), 120.0, "the breach")
    dist_m = float(np.hypot(*from_home(v)[:2]))
    assert 345.0 < dist_m < 370.0
    if mode is None:
        from autopilot.telemetry import heartbeat

        assert v.terminated and heartbeat(v).system_status == M.MAV_STATE_FLIGHT_TERMINATION
        sitl.step()
        assert v.controls[3] == 0.0
        assert "Geofence breached: outside the inclusion areas, flight termination" in rec.texts
    else:
        assert v.mode == mode
        assert f"Geofence breached: outside the inclusion areas, {mode.px4_name}" in rec.texts
        for _ in range(round(40.0 / sitl.dt_s)):
            sitl.step()
        assert float(np.hypot(*from_home(v)[:2])) < 350.0 + 3 * v.params["NAV_LOITER_RAD"]


def test_rtl_goes_to_the_closest_rally_point(flying: tuple[Sitl, Vehicle]) -> None:
    sitl, v = flying
    v.set_rally([item(v, 0, M.MAV_CMD_NAV_RALLY_POINT, 700, 700, 50.0, mission_type=2),
                 item(v, 1, M.MAV_CMD_NAV_RALLY_POINT, -2000, 0, 50.0, mission_type=2)])  # fmt: skip
    v.set_mission([item(v, 0, M.MAV_CMD_NAV_WAYPOINT, 600, 600, ALT_M)])
    v.set_mode(FlightMode.MISSION)
    run_until(sitl, lambda: v.mission_current >= 1, 120.0, "the waypoint")
    assert v.rtl() == M.MAV_RESULT_ACCEPTED
    assert v.rtl_destination()[1] == "rally point 0"
    for _ in range(round(90.0 / sitl.dt_s)):
        sitl.step()
    rel = from_home(v)[:2] - np.array([700.0, 700.0])
    assert abs(float(np.hypot(*rel)) - v.params["NAV_LOITER_RAD"]) < 30.0  # loitering about the rally point


def test_offboard_position_then_velocity_then_setpoint_loss(flying: tuple[Sitl, Vehicle]) -> None:
    """OFFBOARD on a LOCAL_NED position 600 m east at 70 m: flown to and circled at NAV_LOITER_RAD;
    then a velocity north with a 2 m/s climb: the course turns north and the aircraft climbs; then
    silence: COM_OF_LOSS_T later the failsafe switches to hold."""
    sitl, v = flying
    target = v.home_ned_m + np.array([0.0, 600.0, -70.0])

    def stream_pos() -> None:
        v.set_position_target(PositionTarget(v.time_s, target.copy(), None))

    stream_pos()
    assert v.set_mode(FlightMode.OFFBOARD) == M.MAV_RESULT_ACCEPTED
    r = v.params["NAV_LOITER_RAD"]
    run_until(sitl, lambda: float(np.hypot(*(v.estimate.pos_ned_m[:2] - target[:2]))) < 1.5 * r, 90.0,
              "the position setpoint", stream_pos)  # fmt: skip
    for _ in range(round(40.0 / sitl.dt_s)):
        sitl.step()
        stream_pos()
        assert float(np.hypot(*(v.estimate.pos_ned_m[:2] - target[:2]))) < 2.0 * r + 20.0
    assert abs(float(-v.estimate.pos_ned_m[2]) - 70.0 - v.home_alt_m) < 5.0

    def stream_vel() -> None:
        v.set_position_target(PositionTarget(v.time_s, None, np.array([10.0, 0.0, -2.0])))

    alt0 = float(-v.estimate.pos_ned_m[2])
    for _ in range(round(20.0 / sitl.dt_s)):
        sitl.step()
        stream_vel()
    vel = v.estimate.vel_ned_m_s
    assert abs(math.degrees(math.atan2(vel[1], vel[0]))) < 15.0  # flying north
    assert float(-v.estimate.pos_ned_m[2]) - alt0 > 20.0  # climbed (2 m/s for 20 s, minus the turn)
    t_last = v.time_s
    run_until(sitl, lambda: v.mode != FlightMode.OFFBOARD, 2.0, "the setpoint-loss failsafe")
    assert v.mode == FlightMode.LOITER and v.time_s - t_last >= v.params["COM_OF_LOSS_T"] - 1e-6


def test_orbit_flies_a_counter_clockwise_loiter(flying: tuple[Sitl, Vehicle]) -> None:
    sitl, v = flying
    lat, lon, _ = v.ned_to_lla(v.home_ned_m + np.array([300.0, 300.0, 0.0]))
    alt_amsl = v.origin.alt_m + v.home_alt_m + 60.0
    assert v.orbit(-120.0, lat, lon, alt_amsl) == M.MAV_RESULT_ACCEPTED
    assert v.mode == FlightMode.LOITER and v.loiter_ccw and v.loiter_radius_m == 120.0
    for _ in range(round(60.0 / sitl.dt_s)):
        sitl.step()
    centre = v.home_ned_m[:2] + np.array([300.0, 300.0])
    dists, ccw = [], []
    for _ in range(round(40.0 / sitl.dt_s)):
        sitl.step()
        rel = v.estimate.pos_ned_m[:2] - centre
        vel = v.estimate.vel_ned_m_s[:2]
        dists.append(float(np.hypot(*rel)))
        ccw.append(rel[0] * vel[1] - rel[1] * vel[0] < 0)
    assert min(dists) > 100.0 and max(dists) < 140.0, (min(dists), max(dists))
    assert all(ccw)
    assert abs(float(-v.estimate.pos_ned_m[2]) - v.home_alt_m - 60.0) < 5.0
