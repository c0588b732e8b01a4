"""MAVSDK 4.x (the native binding, ``pip install mavsdk``) against ``swarm sitl``: 3 vehicles, a mission, RTL.

For each of ``--count`` vehicles (API links ``udpin://127.0.0.1:14540+i+K``), concurrently:

1. read position, attitude, flight mode, battery and health (Telemetry);
2. set MIS_TAKEOFF_ALT (Param; 40 m + 15 m per vehicle index, so the aircraft fly at distinct heights),
   arm and take off (Action); wait for AUTO.TAKEOFF to hand over to HOLD (AUTO.LOITER) at that height;
3. upload a 4-waypoint mission (Mission: a 300 m square ahead of the pad) and start it; wait for the
   MISSION_ITEM_REACHED of the last item (seen raw through MavlinkDirect, and as mission progress);
4. set RTL_RETURN_ALT (60 m + 15 m per vehicle index: the loiter circles of neighbouring homes
   overlap), command RTL (Action) and check the vehicle then loiters around home: inside a ring about
   NAV_LOITER_RAD from home, near RTL_RETURN_ALT, for one full turn around home.

Exit status 0 when every vehicle did all of that, 1 otherwise (a line per failure). Run it with::

    python -m swarmcli sitl scenarios/course3d.toml --count 3 --speedup 5     # in one shell
    python examples/mavsdk_mission.py --count 3                                # in another

(course3d has obstacles near the pads; ``autopilot.testing.open_scenario`` writes an obstacle-free
copy, as the tests use.) Timeouts are wall-clock seconds at real time; ``--speedup X`` divides them.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import sys
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any, TypeVar

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, System
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

EARTH_RADIUS_M = 6_371_000.0
API_REMOTE_BASE = 14540
SQUARE_NE_M = [(300.0, 0.0), (300.0, 300.0), (600.0, 300.0), (600.0, 0.0)]
"""The mission's waypoints, metres north / east of home (the last one is 600 m from home, so RTL flies back)."""
RING_TOL_M = 30.0
"""Loiter check: distance from home within NAV_LOITER_RAD +- this (L1 settles within ~10 m; margin for wind)."""
ALT_TOL_M = 15.0
"""Loiter check: height above home within RTL_RETURN_ALT +- this."""

POLL_S = 0.05
"""Wall seconds between reads of a state being waited for."""

T = TypeVar("T")


def offset_ll(lat_deg: float, lon_deg: float, north_m: float, east_m: float) -> tuple[float, float]:
    """(lat, lon) degrees of a point north_m / east_m metres from (lat_deg, lon_deg) (flat earth, < 1 km)."""
    lat = lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon = lon_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(lat_deg))))
    return lat, lon


def ne_from(lat0_deg: float, lon0_deg: float, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """(north, east) metres of (lat_deg, lon_deg) from (lat0_deg, lon0_deg) (flat earth)."""
    n = math.radians(lat_deg - lat0_deg) * EARTH_RADIUS_M
    e = math.radians(lon_deg - lon0_deg) * EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))
    return n, e


async def first(stream: AsyncIterator[T], pred: Callable[[T], bool], timeout_s: float, what: str) -> T:
    """The first item of a subscription that satisfies pred; TimeoutError(what) after timeout_s (wall)."""
    async with contextlib.aclosing(stream) as s:  # type: ignore[type-var]
        try:
            async with asyncio.timeout(timeout_s):
                async for x in s:
                    if pred(x):
                        return x
        except TimeoutError:
            raise TimeoutError(f"timed out after {timeout_s:.0f} s waiting for {what}") from None
    raise TimeoutError(f"stream ended waiting for {what}")


async def poll(get: Callable[[], Awaitable[T]], pred: Callable[[T], bool], timeout_s: float, what: str) -> T:
    """Read a value (a telemetry getter: the latest value MAVSDK holds) every POLL_S until pred holds.

    For states (flight mode, in air) polling is the robust way: a subscription reports changes, so
    one that starts after the change (the vehicle switched modes before the call that caused it
    returned) never sees it.
    """
    end = time.monotonic() + timeout_s
    while True:
        x = await get()
        if pred(x):
            return x
        if time.monotonic() > end:
            raise TimeoutError(f"timed out after {timeout_s:.0f} s waiting for {what} (last: {x})")
        await asyncio.sleep(POLL_S)


async def connect(count: int, port_offset: int, timeout_s: float) -> tuple[Mavsdk, list[System]]:
    """One Mavsdk instance with a UDP connection per vehicle; returns the systems ordered by sysid."""
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    for i in range(count):
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{API_REMOTE_BASE + port_offset + i}")
    end = time.monotonic() + timeout_s
    while True:
        systems = [s for s in await mavsdk.get_systems() if await s.has_autopilot()]
        if len(systems) >= count:
            break
        if time.monotonic() > end:
            mavsdk.destroy()
            raise TimeoutError(f"only {len(systems)} of {count} vehicles answered in {timeout_s:.0f} s")
        await asyncio.sleep(0.2)
    ids = [await s.get_system_id() for s in systems]
    return mavsdk, [s for _, s in sorted(zip(ids, systems, strict=True), key=lambda p: p[0])]


class Flight:
    """One vehicle's run through the steps of the module docstring."""

    def __init__(self, system: System, index: int, scale: float) -> None:
        self.index = index
        self.name = f"uav{index + 1}"
        self.scale = scale
        self.telemetry = TelemetryAsync(system)
        self.action = ActionAsync(system)
        self.mission = MissionAsync(system)
        self.param = ParamAsync(system)
        self.direct = MavlinkDirectAsync(system)

    def log(self, text: str) -> None:
        print(f"{self.name}: {text}", flush=True)

    async def report(self) -> None:
        t = self.telemetry
        pos = await first(t.subscribe_position(), lambda p: math.isfinite(p.latitude_deg), 10 * self.scale, "position")
        att = await first(t.subscribe_attitude_euler(), lambda _: True, 10 * self.scale, "attitude")
        mode = await t.flight_mode()
        bat = await first(t.subscribe_battery(), lambda _: True, 10 * self.scale, "battery")
        health = await first(
            t.subscribe_health(),
            lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable,
            30 * self.scale,
            "a healthy vehicle (global position, home, armable)",
        )
        self.log(f"position {pos.latitude_deg:.6f} {pos.longitude_deg:.6f} {pos.absolute_altitude_m:.1f} m AMSL")
        self.log(f"attitude roll {att.roll_deg:.1f} pitch {att.pitch_deg:.1f} yaw {att.yaw_deg:.1f} deg")
        self.log(f"flight mode {mode.name}, battery {bat.voltage_v:.2f} V {bat.remaining_percent:.0f} %")
        # no magnetometer is simulated (yaw comes from the GPS course), so MAVSDK's
        # is_magnetometer_calibration_ok (and health_all_ok) is False, as on a PX4 plane without a compass
        self.log(
            f"health gyro {health.is_gyrometer_calibration_ok} accel {health.is_accelerometer_calibration_ok} "
            f"global {health.is_global_position_ok} home {health.is_home_position_ok} armable {health.is_armable}"
        )

    async def take_off(self) -> float:
        """Set MIS_TAKEOFF_ALT, arm, take off; returns the takeoff height above home, m."""
        alt_m = 40.0 + 15.0 * self.index
        await self.param.set_param_float("MIS_TAKEOFF_ALT", alt_m)
        # armed on the pad, PX4 disarms itself after COM_DISARM_PRFLT (10 s) without a takeoff: at
        # --speedup 6 that is 1.7 s of wall time, which a starved client can lose between arm and
        # takeoff; the longest wait PX4 allows
        await self.param.set_param_float("COM_DISARM_PRFLT", 20.0)
        got = await self.param.get_param_float("MIS_TAKEOFF_ALT")
        if abs(got - alt_m) > 1e-3:
            raise RuntimeError(f"MIS_TAKEOFF_ALT reads {got}, set {alt_m}")
        await self.action.arm()
        await self.action.takeoff()
        self.log(f"armed, taking off to {alt_m:.0f} m")
        t = self.telemetry
        await poll(t.in_air, bool, 30 * self.scale, "in air")
        # AUTO.TAKEOFF climbs to MIS_TAKEOFF_ALT, then hands over to HOLD (AUTO.LOITER); HOLD is also
        # the boot mode, so the check is HOLD while in the air and near the takeoff height
        await poll(t.flight_mode, lambda m: m != FlightMode.HOLD, 20 * self.scale, "a mode other than HOLD")
        await poll(t.flight_mode, lambda m: m == FlightMode.HOLD, 120 * self.scale, "the end of the takeoff (HOLD)")
        pos = await poll(t.position, lambda p: p.relative_altitude_m > alt_m - 8.0, 30 * self.scale,
                         f"{alt_m - 8.0:.0f} m above home")  # fmt: skip
        self.log(f"takeoff done, {pos.relative_altitude_m:.1f} m above home")
        return alt_m

    async def fly_mission(self, alt_m: float) -> None:
        home = await first(self.telemetry.subscribe_home(), lambda h: math.isfinite(h.latitude_deg), 10 * self.scale,
                           "home")  # fmt: skip
        items = []
        for dn, de in SQUARE_NE_M:
            lat, lon = offset_ll(home.latitude_deg, home.longitude_deg, dn, de)
            items.append(MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=alt_m,
                                     is_fly_through=True, acceptance_radius_m=20.0))  # fmt: skip
        await self.mission.set_return_to_launch_after_mission(False)
        await self.mission.upload_mission(MissionPlan(items))
        self.log(f"uploaded {len(items)} waypoints")
        last_seq = len(items) - 1
        # MISSION_ITEM_REACHED as the vehicle sends it (MAVSDK's mission items map 1:1 onto MAVLink
        # items here: no speed, gimbal or camera actions are set)
        reached = asyncio.ensure_future(
            first(
                self.direct.subscribe_message("MISSION_ITEM_REACHED"),
                lambda m: json.loads(m.fields_json).get("seq") == last_seq,
                300 * self.scale,
                f"MISSION_ITEM_REACHED {last_seq}",
            )  # fmt: skip
        )
        await asyncio.sleep(0.2)  # the subscription is in place before the mission starts
        await self.mission.start_mission()
        await poll(self.telemetry.flight_mode, lambda m: m == FlightMode.MISSION, 20 * self.scale, "MISSION mode")
        self.log("mission started")
        # MAVSDK's own mission progress (from MISSION_ITEM_REACHED and the periodic MISSION_CURRENT)
        # completes too if the one MISSION_ITEM_REACHED datagram is lost (UDP, a starved client)
        done = asyncio.ensure_future(
            poll(
                self.mission.mission_progress,
                lambda p: p.total > 0 and p.current >= p.total,
                300 * self.scale,
                "mission progress complete",
            )  # fmt: skip
        )
        try:
            await asyncio.wait([reached, done], return_when=asyncio.FIRST_COMPLETED)
            if not reached.done():
                # the progress completed first: the datagram may still be on its way
                await asyncio.wait([reached], timeout=5.0 * self.scale)
            progress = await self.mission.mission_progress()
            if reached.done() and reached.exception() is None:
                self.log(f"MISSION_ITEM_REACHED {last_seq} (progress {progress.current}/{progress.total})")
            elif done.done() and done.exception() is None:
                self.log(f"mission complete (progress {progress.current}/{progress.total}), "
                         f"MISSION_ITEM_REACHED {last_seq} not received")  # fmt: skip
            else:
                mode = await self.telemetry.flight_mode()
                raise TimeoutError(f"mission not finished: progress {progress.current}/{progress.total}, {mode.name}")
        finally:
            for task in (reached, done):
                task.cancel()
            await asyncio.gather(reached, done, return_exceptions=True)

    async def rtl_and_loiter(self) -> None:
        radius_m = await self.param.get_param_float("NAV_LOITER_RAD")
        # the homes are 30 m apart and the loiter circles overlap: each vehicle returns at its own height
        rtl_alt_m = 60.0 + 15.0 * self.index
        await self.param.set_param_float("RTL_RETURN_ALT", rtl_alt_m)
        got = await self.param.get_param_float("RTL_RETURN_ALT")
        if abs(got - rtl_alt_m) > 1e-3:
            raise RuntimeError(f"RTL_RETURN_ALT reads {got}, set {rtl_alt_m}")
        home = await self.telemetry.home()
        await self.action.return_to_launch()
        await poll(self.telemetry.flight_mode, lambda m: m == FlightMode.RETURN_TO_LAUNCH, 20 * self.scale,
                   "RETURN_TO_LAUNCH mode")  # fmt: skip
        self.log(f"RTL: expecting a loiter of {radius_m:.0f} m around home at {rtl_alt_m:.0f} m")
        swept = [0.0]
        last: list[float | None] = [None]

        def loitering(p: Any) -> bool:
            n, e = ne_from(home.latitude_deg, home.longitude_deg, p.latitude_deg, p.longitude_deg)
            ring_ok = abs(math.hypot(n, e) - radius_m) < RING_TOL_M
            in_ring = ring_ok and abs(p.relative_altitude_m - rtl_alt_m) < ALT_TOL_M
            if not in_ring:
                swept[0], last[0] = 0.0, None
                return False
            bearing = math.atan2(e, n)
            if last[0] is not None:
                swept[0] += (bearing - last[0] + math.pi) % (2 * math.pi) - math.pi
            last[0] = bearing
            return abs(swept[0]) >= 2 * math.pi  # a full turn around home inside the ring

        await first(self.telemetry.subscribe_position(), loitering, 300 * self.scale, "a full loiter turn around home")
        mode = await self.telemetry.flight_mode()
        if mode != FlightMode.RETURN_TO_LAUNCH:
            raise RuntimeError(f"expected RETURN_TO_LAUNCH while loitering, got {mode.name}")
        self.log("loitered a full turn around home after RTL")

    async def run(self) -> None:
        await self.report()
        alt = await self.take_off()
        await self.fly_mission(alt)
        await self.rtl_and_loiter()


async def main_async(args: argparse.Namespace) -> int:
    scale = min(1.0, 3.0 / args.speedup)  # slack: a loaded machine may not keep up the speedup
    mavsdk, systems = await connect(args.count, args.port_offset, max(30.0 * scale, 10.0))
    try:
        flights = [Flight(s, i, scale) for i, s in enumerate(systems[: args.count])]
        results = await asyncio.gather(*(f.run() for f in flights), return_exceptions=True)
    finally:
        mavsdk.destroy()
    failed = 0
    for f, r in zip(flights, results, strict=True):
        if isinstance(r, BaseException):
            failed += 1
            print(f"{f.name}: FAILED: {r!r}", flush=True)
    print("all vehicles passed" if not failed else f"{failed} vehicle(s) failed", flush=True)
    return 0 if not failed else 1


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--count", type=int, default=3, help="vehicles to fly (default 3)")
    ap.add_argument("--port-offset", type=int, default=0, help="the SITL's --port-offset")
    ap.add_argument("--speedup", type=float, default=1.0, help="the SITL's --speedup (shortens the timeouts)")
    return asyncio.run(main_async(ap.parse_args()))


if __name__ == "__main__":
    sys.exit(main())
