"""ADSB_VEHICLE traffic: the vehicle's reports of the other aircraft and the client's table (known answers)."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as M  # noqa: E402

from autopilot.geo import LocalGeodetic  # noqa: E402
from autopilot.telemetry import adsb_vehicles  # noqa: E402
from autopilot.traffic import FLAGS, ICAO_BASE, STALE_S, TrafficReport, TrafficTable  # noqa: E402
from autopilot.vehicle import Vehicle  # noqa: E402
from flightsim.geodesy import GeodeticOrigin  # noqa: E402

ORIGIN = GeodeticOrigin(lat_deg=47.4, lon_deg=8.5, alt_m=400.0)


def _vehicle() -> Vehicle:
    return Vehicle(0, ORIGIN, np.array([0.0, 0.0, -0.5]), 0.0, 0.0)


def test_a_report_carries_the_aircraft_as_its_transponder_would() -> None:
    v = _vehicle()
    # UAV 3, 300 m north, 400 m east, 120 m up, flying north-east at 20 m/s and climbing at 2 m/s
    pos = np.array([300.0, 400.0, -120.0])
    vel = np.array([20.0 * math.cos(math.radians(45.0)), 20.0 * math.sin(math.radians(45.0)), -2.0])
    v.traffic = [TrafficReport(3, pos, vel)]
    (msg,) = adsb_vehicles(v)
    lat, lon, alt = LocalGeodetic(ORIGIN).ned_to_lla(pos)
    assert (msg.ICAO_address, msg.callsign, msg.emitter_type) == (ICAO_BASE + 3, "UAV3", M.ADSB_EMITTER_TYPE_UAV)
    assert (msg.lat, msg.lon, msg.altitude) == (round(lat * 1e7), round(lon * 1e7), round(alt * 1000))
    assert alt == pytest.approx(520.0, abs=0.05)  # geometric, above mean sea level
    assert (msg.heading, msg.hor_velocity, msg.ver_velocity) == (4500, 2000, 200)
    assert msg.altitude_type == M.ADSB_ALTITUDE_TYPE_GEOMETRIC and msg.flags == FLAGS
    assert msg.flags & M.ADSB_FLAGS_SIMULATED and not msg.flags & M.ADSB_FLAGS_VALID_SQUAWK
    # one report per aircraft heard, none without traffic
    v.traffic = []
    assert adsb_vehicles(v) == []


def test_the_table_gives_each_aircraft_in_ned_moved_on_to_the_time_asked() -> None:
    v = _vehicle()
    pos = np.array([300.0, 400.0, -120.0])
    v.traffic = [TrafficReport(3, pos, np.array([0.0, 20.0, -2.0])), TrafficReport(1, pos, np.zeros(3))]
    msgs = adsb_vehicles(v)
    geo = LocalGeodetic(ORIGIN)
    table = TrafficTable(own_icao=ICAO_BASE + 1)  # UAV 1's own report is not traffic
    for m in msgs:
        table.update(m, 10.0)
    assert len(table) == 1
    p, vel = table.states_ned(10.5, geo.lla_to_ned)
    # heard at 10.0 s flying east at 20 m/s, climbing 2 m/s: 0.5 s later 10 m further east, 1 m higher
    np.testing.assert_allclose(vel, [[0.0, 20.0, -2.0]], atol=0.01)
    np.testing.assert_allclose(p, [[300.0, 410.0, -121.0]], atol=0.05)
    # not heard of for longer than STALE_S: gone
    assert table.states_ned(10.0 + STALE_S + 0.1, geo.lla_to_ned)[0].shape == (0, 3)
    # a report without valid coordinates is ignored; a later report replaces the aircraft's entry
    bad = adsb_vehicles(v)[0]
    bad.flags = FLAGS & ~M.ADSB_FLAGS_VALID_COORDS
    bad.lat = 0
    table.update(bad, 11.0)
    np.testing.assert_allclose(table.states_ned(11.0, geo.lla_to_ned)[0], [[300.0, 420.0, -122.0]], atol=0.05)
    table.update(msgs[0], 11.0)
    np.testing.assert_allclose(table.states_ned(11.0, geo.lla_to_ned)[0], [[300.0, 400.0, -120.0]], atol=0.05)
