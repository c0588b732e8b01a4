"""Fixed-wing mission sequencing as PX4 does it, on the in-process SITL (real JSBSim, simulated time).

The MAVSDK mission example (tests/test_sitl_clients.py) failed on a loaded machine with "progress 0/4,
MISSION": how long the client took to upload and start decided where in its post-takeoff loiter the
vehicle was when the mission began. Started 3 s into the loiter, the aircraft was near waypoint 0 and
heading away; it passed the waypoint more than 3 acceptance radii off, and its L1 guidance then flew
the line through the waypoint on for ever (4.6 km out after 200 s). Here the start moment is swept
deterministically, with MAVSDK's default 3 m acceptance radius and the example's 20 m.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from autopilot.mission import MissionItem
from autopilot.modes import FlightMode
from autopilot.sitl import Sitl, SitlConfig
from autopilot.testing import open_scenario
from flightsim.scenario import load_scenario

SQUARE_NE_M = [(300.0, 0.0), (300.0, 300.0), (600.0, 300.0), (600.0, 0.0)]
"""The example's waypoints, metres north / east of home."""
ALT_M = 40.0
PORT_OFFSET = 7400


def _fly_square(tmp_path: Path, delay_s: float, radius_m: float) -> tuple[Sitl, list[tuple[int, float, float]], float]:
    """Take off, loiter delay_s, fly the square; returns (sitl, [(seq, dist_xy_m, alt_err_m) at each
    reach], the farthest distance from home, m). The sitl is closed."""
    scn = load_scenario(open_scenario(tmp_path / "open.toml"))
    sitl = Sitl(scn, SitlConfig(count=1, port_offset=PORT_OFFSET))
    try:
        v = sitl.vehicles[0]
        assert v.params.set("MIS_TAKEOFF_ALT", ALT_M) is None
        assert v.arm() == M.MAV_RESULT_ACCEPTED and v.takeoff() == M.MAV_RESULT_ACCEPTED
        while not (v.mode == FlightMode.LOITER and v.in_air):
            sitl.step()
            assert v.time_s < 120.0, "takeoff did not finish"
        for _ in range(round(delay_s / sitl.dt_s)):
            sitl.step()
        home = v.home_ned_m
        targets = [np.array([home[0] + dn, home[1] + de]) for dn, de in SQUARE_NE_M]
        items = []
        for k, t in enumerate(targets):
            lat, lon, _ = v.ned_to_lla(np.array([t[0], t[1], 0.0]))
            items.append(MissionItem(k, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0,
                                     radius_m, 0.0, math.nan, round(lat * 1e7), round(lon * 1e7), ALT_M))  # fmt: skip
        v.set_mission(items)
        assert v.set_mode(FlightMode.MISSION) == M.MAV_RESULT_ACCEPTED
        start_s, far_m, reaches = v.time_s, 0.0, []
        while v.mode == FlightMode.MISSION and v.time_s - start_s < 200.0:  # simulated seconds
            seq = v.mission_current
            sitl.step()
            pos = v.estimate.pos_ned_m
            far_m = max(far_m, float(np.hypot(*(pos[:2] - home[:2]))))
            if v.mission_current != seq:
                target_alt = v.home_alt_m + ALT_M
                reaches.append((seq, float(np.hypot(*(pos[:2] - targets[seq]))), float(-pos[2]) - target_alt))
        return sitl, reaches, far_m
    finally:
        sitl.close()


@pytest.mark.parametrize(("delay_s", "radius_m"), [(0.0, 3.0), (3.0, 3.0), (9.0, 3.0), (15.0, 3.0), (3.0, 20.0)])
def test_mission_completes_whatever_the_loiter_phase_at_its_start(
    tmp_path: Path, delay_s: float, radius_m: float
) -> None:
    sitl, reaches, far_m = _fly_square(tmp_path, delay_s, radius_m)
    v = sitl.vehicles[0]
    assert [r[0] for r in reaches] == [0, 1, 2, 3], f"reached {reaches}, mode {v.mode.name}"
    assert v.mode == FlightMode.LOITER  # the end of the mission: loiter at the last waypoint (PX4)
    # the square's far corner is 671 m from home: the aircraft never flies a missed waypoint's line away
    assert far_m < 671.0 + 2 * v.params["NAV_LOITER_RAD"]
    acc_m = v.acceptance_radius_m(radius_m, v.params["FW_AIRSPD_TRIM"])
    for seq, dist_m, alt_err_m in reaches:
        # a reach is within the acceptance radius, or an abeam crossing within ABEAM_FACTOR of it (the
        # ground speed differs a little from trim: 10 % margin on the radius), at the waypoint's height
        assert dist_m <= 2.0 * acc_m * 1.1, (seq, dist_m)
        assert abs(alt_err_m) <= v.params["NAV_FW_ALT_RAD"] + 0.5, (seq, alt_err_m)


def test_acceptance_radius_is_the_larger_of_the_item_and_the_l1_distance(tmp_path: Path) -> None:
    scn = load_scenario(open_scenario(tmp_path / "open.toml"))
    sitl = Sitl(scn, SitlConfig(count=1, port_offset=PORT_OFFSET + 20))
    try:
        v = sitl.vehicles[0]
        period, damping = v.params["FW_L1_PERIOD"], v.params["FW_L1_DAMPING"]
        l1_23 = damping * period * 23.0 / math.pi  # L1 = damping * period * V / pi: 82.4 m at 23 m/s
        assert v.acceptance_radius_m(3.0, 23.0) == pytest.approx(l1_23)
        assert v.acceptance_radius_m(150.0, 23.0) == pytest.approx(150.0)
        # param2 of 0 or NaN: NAV_ACC_RAD; at low speed the L1 distance floors at 20 m
        assert v.params.set("NAV_ACC_RAD", 35.0) is None
        assert v.acceptance_radius_m(0.0, 2.0) == pytest.approx(35.0)
        assert v.acceptance_radius_m(math.nan, 2.0) == pytest.approx(35.0)
        assert v.params.set("NAV_ACC_RAD", 5.0) is None
        assert v.acceptance_radius_m(0.0, 2.0) == pytest.approx(20.0)
    finally:
        sitl.close()
