"""Unit checks of the autopilot pieces: parameter data vs gains, mode encoding, geodesy, mission validation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from autopilot.controller import AttitudeGains, TecsGains, gains_from_params
from autopilot.geo import LocalGeodetic
from autopilot.mission import MissionItem, validate_item
from autopilot.modes import FlightMode, mode_from_custom_mode
from autopilot.params import ParamStore
from flightsim.geodesy import GeodeticOrigin


@pytest.mark.parametrize("cls", [AttitudeGains, TecsGains])
def test_gain_defaults_match_the_parameter_file(cls: type) -> None:
    built = gains_from_params(cls, ParamStore())
    for f in dataclasses.fields(cls):
        assert getattr(built, f.name) == pytest.approx(f.default), f.name


def test_param_set_changes_gains_and_checks_ranges() -> None:
    store = ParamStore()
    assert store.set("FW_R_LIM", 30.0) is None
    assert gains_from_params(AttitudeGains, store).roll_limit_rad == pytest.approx(np.radians(30.0))
    assert store.set("FW_R_LIM", 90.0) is not None and store["FW_R_LIM"] == 30.0
    assert store.set("NAV_DLL_ACT", 1.5) is not None
    assert store.decode("NAV_DLL_ACT", store.encode("NAV_DLL_ACT"), M.MAV_PARAM_TYPE_INT32) == store["NAV_DLL_ACT"]


def test_px4_mode_names_as_pymavlink_reads_them() -> None:
    names = {FlightMode.MISSION: "MISSION", FlightMode.LOITER: "LOITER", FlightMode.RTL: "RTL",
             FlightMode.OFFBOARD: "OFFBOARD", FlightMode.TAKEOFF: "TAKEOFF", FlightMode.MANUAL: "MANUAL",
             FlightMode.STABILIZED: "STABILIZED", FlightMode.LAND: "LAND"}  # fmt: skip
    for mode, name in names.items():
        assert mavutil.interpret_px4_mode(mode.base_mode_flags, mode.custom_mode) == name
        assert mode_from_custom_mode(mode.custom_mode) == mode


def test_local_geodetic_round_trip_and_accuracy() -> None:
    o = GeodeticOrigin(47.397742, 8.545594, 488.0)
    g = LocalGeodetic(o)
    p = np.array([800.0, -600.0, -150.0])
    assert np.allclose(g.lla_to_ned(*g.ned_to_lla(p)), p, atol=1e-6)
    lat, lon, alt = o.ned_to_geodetic(p)
    assert np.allclose(g.lla_to_ned(float(lat), float(lon), float(alt)), p, atol=0.5)


def test_mission_item_validation() -> None:
    ok = MissionItem(0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 10, 0, 0,
                     473977420, 85455940, 50.0)  # fmt: skip
    assert validate_item(ok) == M.MAV_MISSION_ACCEPTED
    assert validate_item(dataclasses.replace(ok, frame=M.MAV_FRAME_BODY_FRD)) == M.MAV_MISSION_UNSUPPORTED_FRAME
    assert validate_item(dataclasses.replace(ok, command=M.MAV_CMD_DO_JUMP)) == M.MAV_MISSION_UNSUPPORTED
    assert validate_item(dataclasses.replace(ok, x=2_000_000_000)) == M.MAV_MISSION_INVALID_PARAM5_X
