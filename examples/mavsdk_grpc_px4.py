"""MAVSDK-Python's gRPC API (``pip install mavsdk-grpc``, imported as ``mavsdk_grpc``; it starts its own
bundled ``mavsdk_server``) against ``swarm sitl``, written as the upstream examples are: one ``System``,
``connect``, wait for the connection and a global position, then the plugin calls.

One scenario per run (``--scenario``), each on its own vehicle (``--vehicle i``: API link
``udpin://0.0.0.0:14540+i+K``), so several can fly in one ``swarm sitl --count N`` at once:

* ``takeoff_land``: arm, take off (MIS_TAKEOFF_ALT 40 m), wait for HOLD, land (AUTO.LAND), wait for
  ON_GROUND and the auto-disarm.
* ``mission``: a 4-waypoint square with MAVSDK's default acceptance radius (NaN: MAVSDK sends its own
  small radius), flown to the last item (mission progress n/n, then HOLD in the air, never crashed).
* ``offboard_position``: offboard position NED 500 m east of the vehicle, 20 m higher; reached and circled
  (a fixed-wing cannot stop on a point); offboard stopped -> HOLD.
* ``orbit``: DO_ORBIT 120 m about a point 300 m north; the aircraft circles it at 120 +- 25 m.
* ``geofence``: an inclusion polygon (600 m square about home) and a rally point uploaded and
  downloaded back (MissionRaw), GF_ACTION = 3 (return); a goto 900 m east breaches the fence ->
  RETURN_TO_LAUNCH with the STATUSTEXT "Geofence breached: ...", back inside the fence.

Prints ``<scenario>: OK`` and exits 0, or prints why and exits 1. Timeouts are simulated seconds,
turned into wall seconds with ``--speedup`` and a generous margin (a loaded machine is slow).
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import time
from collections.abc import AsyncIterator, Callable
from typing import Any, TypeVar

from mavsdk_grpc import System
from mavsdk_grpc.action import OrbitYawBehavior
from mavsdk_grpc.geofence import FenceType, GeofenceData, Point, Polygon
from mavsdk_grpc.mission import MissionItem, MissionPlan
from mavsdk_grpc.mission_raw import MissionItem as RawItem
from mavsdk_grpc.offboard import PositionNedYaw
from mavsdk_grpc.telemetry import FlightMode, LandedState

T = TypeVar("T")
EARTH_RADIUS_M = 6_371_000.0
API_REMOTE_BASE = 14540
SPEEDUP = 1.0


def wall_s(sim_s: float) -> float:
    """A deadline of sim_s simulated seconds as wall seconds (3x margin, plus 30 s for start-up)."""
    return 3.0 * sim_s / SPEEDUP + 30.0


def offset_ll(lat_deg: float, lon_deg: float, north_m: float, east_m: float) -> tuple[float, float]:
    lat = lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon = lon_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(lat_deg))))
    return lat, lon


def dist_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    n = math.radians(lat2 - lat1) * EARTH_RADIUS_M
    e = math.radians(lon2 - lon1) * EARTH_RADIUS_M * math.cos(math.radians(lat1))
    return math.hypot(n, e)


async def until(stream: AsyncIterator[T], pred: Callable[[T], bool], sim_s: float, what: str) -> T:
    """The first item of a subscription satisfying pred, within sim_s simulated seconds."""
    try:
        async with asyncio.timeout(wall_s(sim_s)):
            async for x in stream:
                if pred(x):
                    return x
    except TimeoutError:
        pass
    raise RuntimeError(f"timed out waiting for {what}")


async def connect(vehicle: int, port_offset: int) -> System:
    drone = System(port=50051 + port_offset % 1000 + vehicle)  # each run its own mavsdk_server
    await drone.connect(system_address=f"udpin://0.0.0.0:{API_REMOTE_BASE + vehicle + port_offset}")
    await until(drone.core.connection_state(), lambda s: s.is_connected, 30.0, "the connection")
    await until(drone.telemetry.health(), lambda h: h.is_global_position_ok and h.is_home_position_ok, 30.0,
                "a global position and home")  # fmt: skip
    return drone


async def take_off(drone: System, alt_m: float = 40.0) -> None:
    await drone.action.set_takeoff_altitude(alt_m)
    await drone.action.arm()
    await drone.action.takeoff()
    await until(drone.telemetry.flight_mode(), lambda m: m == FlightMode.TAKEOFF, 10.0, "TAKEOFF")
    await until(drone.telemetry.flight_mode(), lambda m: m == FlightMode.HOLD, 90.0, "HOLD after the takeoff")


async def home_of(drone: System) -> Any:
    return await until(drone.telemetry.home(), lambda _h: True, 10.0, "home")


async def takeoff_land(drone: System) -> None:
    await take_off(drone)
    await drone.action.land()
    await until(drone.telemetry.flight_mode(), lambda m: m == FlightMode.LAND, 10.0, "LAND")
    await until(drone.telemetry.landed_state(), lambda s: s == LandedState.ON_GROUND, 200.0, "ON_GROUND")
    await until(drone.telemetry.armed(), lambda a: not a, 20.0, "the auto-disarm after landing")


async def mission(drone: System) -> None:
    home = await home_of(drone)
    nan = float("nan")
    items = []
    for north, east in ((300.0, 0.0), (300.0, 300.0), (600.0, 300.0), (600.0, 0.0)):
        lat, lon = offset_ll(home.latitude_deg, home.longitude_deg, north, east)
        items.append(MissionItem(lat, lon, 40.0, nan, True, nan, nan, MissionItem.CameraAction.NONE, nan, nan,
                                 nan, nan, nan, MissionItem.VehicleAction.NONE))  # fmt: skip
    await drone.mission.set_return_to_launch_after_mission(False)
    await drone.mission.upload_mission(MissionPlan(items))
    await take_off(drone)
    await drone.mission.start_mission()
    await until(drone.mission.mission_progress(), lambda p: p.total == 4 and p.current == 4, 300.0,
                "mission progress 4/4")  # fmt: skip
    assert await drone.mission.is_mission_finished()
    await until(drone.telemetry.flight_mode(), lambda m: m == FlightMode.HOLD, 30.0, "HOLD after the mission")
    state = await until(drone.telemetry.landed_state(), lambda _s: True, 5.0, "the landed state")
    if state != LandedState.IN_AIR:
        raise RuntimeError(f"after the mission the vehicle is {state}, not in the air")


async def offboard_position(drone: System) -> None:
    await take_off(drone)
    pv = await until(drone.telemetry.position_velocity_ned(), lambda _p: True, 5.0, "the local position")
    north, east = pv.position.north_m, pv.position.east_m + 500.0
    target = PositionNedYaw(north, east, pv.position.down_m - 20.0, 90.0)  # 20 m higher
    await drone.offboard.set_position_ned(target)
    await drone.offboard.start()
    await until(drone.telemetry.flight_mode(), lambda m: m == FlightMode.OFFBOARD, 10.0, "OFFBOARD")

    def near(p: Any) -> bool:
        return math.hypot(p.position.north_m - north, p.position.east_m - east) < 1.5 * 80.0

    await until(drone.telemetry.position_velocity_ned(), near, 90.0, "the offboard position")
    await drone.offboard.stop()
    await until(drone.telemetry.flight_mode(), lambda m: m == FlightMode.HOLD, 10.0, "HOLD after offboard")


async def orbit(drone: System) -> None:
    await take_off(drone)
    home = await home_of(drone)
    lat, lon = offset_ll(home.latitude_deg, home.longitude_deg, 300.0, 0.0)
    await drone.action.do_orbit(120.0, 15.0, OrbitYawBehavior.HOLD_FRONT_TANGENT_TO_CIRCLE, lat, lon,
                                home.absolute_altitude_m + 60.0)  # fmt: skip
    await until(drone.telemetry.flight_mode(), lambda m: m == FlightMode.HOLD, 10.0, "HOLD (a fixed-wing orbit)")
    on_circle = [0]

    def settled(p: Any) -> bool:
        ok = abs(dist_m(lat, lon, p.latitude_deg, p.longitude_deg) - 120.0) < 25.0
        on_circle[0] = on_circle[0] + 1 if ok else 0
        return on_circle[0] >= 40  # 40 position reports in a row on the circle

    await until(drone.telemetry.position(), settled, 120.0, "the orbit circle")


async def geofence(drone: System) -> None:
    home = await home_of(drone)
    corners = [offset_ll(home.latitude_deg, home.longitude_deg, n, e)
               for n, e in ((-300, -300), (-300, 300), (300, 300), (300, -300))]  # fmt: skip
    await drone.geofence.upload_geofence(GeofenceData([Polygon([Point(a, b) for a, b in corners],
                                                               FenceType.INCLUSION)], []))  # fmt: skip
    rlat, rlon = offset_ll(home.latitude_deg, home.longitude_deg, 200.0, 200.0)
    rally = RawItem(0, 6, 5100, 0, 1, 0.0, 0.0, 0.0, 0.0, round(rlat * 1e7), round(rlon * 1e7), 50.0, 2)
    await drone.mission_raw.upload_rally_points([rally])
    fence_back = await drone.mission_raw.download_geofence()
    rally_back = await drone.mission_raw.download_rallypoints()
    if len(fence_back) != 4 or len(rally_back) != 1 or rally_back[0].x != rally.x:
        raise RuntimeError(f"downloaded fence {len(fence_back)} items, rally {rally_back}")
    await drone.param.set_param_int("GF_ACTION", 3)
    await take_off(drone)
    texts: list[str] = []

    async def collect() -> None:
        async for t in drone.telemetry.status_text():
            texts.append(t.text)

    task = asyncio.create_task(collect())
    glat, glon = offset_ll(home.latitude_deg, home.longitude_deg, 0.0, 900.0)
    await drone.action.goto_location(glat, glon, home.absolute_altitude_m + 40.0, float("nan"))
    await until(drone.telemetry.flight_mode(), lambda m: m == FlightMode.RETURN_TO_LAUNCH, 120.0,
                "RETURN_TO_LAUNCH on the breach")  # fmt: skip

    def back_inside(p: Any) -> bool:
        return dist_m(rlat, rlon, p.latitude_deg, p.longitude_deg) < 200.0

    await until(drone.telemetry.position(), back_inside, 120.0, "the return to the rally point")
    task.cancel()
    if not any(t.startswith("Geofence breached") for t in texts):
        raise RuntimeError(f"no 'Geofence breached' STATUSTEXT among {texts}")


SCENARIOS = {"takeoff_land": takeoff_land, "mission": mission, "offboard_position": offboard_position,
             "orbit": orbit, "geofence": geofence}  # fmt: skip


async def run(args: argparse.Namespace) -> int:
    drone = await connect(args.vehicle, args.port_offset)
    t0 = time.monotonic()
    try:
        await SCENARIOS[args.scenario](drone)
    except Exception as exc:  # noqa: BLE001 - one line for the test to show
        print(f"{args.scenario}: FAILED: {type(exc).__name__}: {exc}", flush=True)
        return 1
    print(f"{args.scenario}: OK ({time.monotonic() - t0:.0f} s wall)", flush=True)
    return 0


def main() -> int:
    global SPEEDUP
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", choices=sorted(SCENARIOS), required=True)
    ap.add_argument("--vehicle", type=int, default=0, help="vehicle index (API link 14540 + i + K)")
    ap.add_argument("--port-offset", type=int, default=0)
    ap.add_argument("--speedup", type=float, default=1.0, help="the SITL's --speedup (scales the timeouts)")
    args = ap.parse_args()
    SPEEDUP = args.speedup
    return asyncio.run(run(args))


if __name__ == "__main__":
    sys.exit(main())
