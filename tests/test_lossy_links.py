"""Lossy links: pymavlink and MAVSDK through a seeded impairment proxy (autopilot.testing.LossyProxy)
with 20 % loss (bursts), 10 % duplicates, 10 % reordering and 5-25 ms delay in both directions.

* pymavlink: N of N mission uploads succeed (each read back item by item), then the whole parameter
  list downloads (autopilot.testing's lossy_* clients retry as MAVSDK / QGC do);
* MAVSDK (the native ``mavsdk`` binding, its own retries): N of N mission uploads, each read back.

N is 10 here and 100 in the slow tier (``SWARM_SLOW=1``); ``SWARM_LOSSY_UPLOADS`` sets it,
``SWARM_LOSS`` (a fraction) the loss. Every deadline is in the vehicle's simulated time. The vehicle
side (autopilot.mission) behaves as PX4's mission manager on a lossy link; docs/sitl.md (Security and
failures) has the loss level at which each client breaks (scripts/lossy_sweep.py).
"""

from __future__ import annotations

import asyncio
import math
import os
from typing import Any

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

from autopilot.testing import (  # noqa: E402
    LossyProxy,
    SimClockLink,
    lossy_mission_download,
    lossy_mission_upload,
    lossy_param_download,
    open_scenario,
    start_sitl,
    stop_sitl,
    waypoints,
)

pytestmark = pytest.mark.slow
OFFSET = 2300  # API local 16880 -> remote 16840 (the proxy's upstream), client port 16890
SLOW = os.environ.get("SWARM_SLOW") == "1"
LOSS = float(os.environ.get("SWARM_LOSS", "0.2"))
UPLOADS = int(os.environ.get("SWARM_LOSSY_UPLOADS", "100" if SLOW else "10"))
IMPAIR = {"burst": 0.3, "duplicate": 0.1, "reorder": 0.1, "delay_s": 0.005, "jitter_s": 0.02}


@pytest.fixture(scope="module")
def sitl(tmp_path_factory: pytest.TempPathFactory) -> Any:
    scn = open_scenario(tmp_path_factory.mktemp("lossy") / "open.toml")
    proc = start_sitl(scn, 1, OFFSET, "--speedup", "2")
    yield proc
    stop_sitl(proc)


def _proxy(seed: int, client: tuple[str, int] | None = None, loss: float = LOSS) -> LossyProxy:
    return LossyProxy(14590 + OFFSET, ("127.0.0.1", 14580 + OFFSET), 14540 + OFFSET, loss=loss, seed=seed,
                      client=client, **IMPAIR)  # type: ignore[arg-type]  # fmt: skip


def pymavlink_run(uploads: int, seed: int, loss: float = LOSS) -> tuple[int, list[str], int, int | None, Any]:
    """(missions uploaded and read back, failures, parameters received, param_count, proxy stats)."""
    proxy = _proxy(seed, loss=loss)
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{14590 + OFFSET}", source_system=245)
    link = SimClockLink(conn)
    try:
        hb = None
        while hb is None:  # a dead SITL raises (no simulated time)
            conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            hb = link.recv("HEARTBEAT", 1.0)
        pos = link.recv("GLOBAL_POSITION_INT", 60.0)
        assert pos is not None
        ok, failures = 0, []
        for k in range(uploads):
            items = waypoints(pos.lat * 1e-7, pos.lon * 1e-7, 8, k)
            res = lossy_mission_upload(link, items)
            if res != "ok":
                failures.append(f"upload {k}: {res}")
                continue
            back = lossy_mission_download(link)
            if back is None:
                failures.append(f"download {k}: deadline")
            elif [(m.x, m.y, round(m.z, 3)) for m in back] != [(m.x, m.y, round(m.z, 3)) for m in items]:
                failures.append(f"download {k}: other items")
            else:
                ok += 1
        got, total = lossy_param_download(link)
        return ok, failures, got, total, dict(proxy.stats)
    finally:
        conn.close()
        proxy.close()


async def _mavsdk_uploads(uploads: int, port: int, failures: list[str]) -> int:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = None
        for _ in range(600):  # the first heartbeat through the proxy (60 s wall: a hang guard)
            systems = [s for s in await mavsdk.get_systems() if await s.has_autopilot()]
            if systems:
                system = systems[0]
                break
            await asyncio.sleep(0.1)
        assert system is not None, "MAVSDK saw no vehicle through the proxy"
        mission, telemetry = MissionAsync(system), TelemetryAsync(system)
        pos = None
        async for p in telemetry.subscribe_position():
            if math.isfinite(p.latitude_deg):
                pos = p
                break
        assert pos is not None
        ok = 0
        for k in range(uploads):
            want = [(pos.latitude_deg + (s + 1) * 100 * 9e-6, pos.longitude_deg + k * 50 * 1.3e-5) for s in range(6)]
            items = [MissionItem(latitude_deg=la, longitude_deg=lo, relative_altitude_m=50.0 + k, is_fly_through=True,
                                 acceptance_radius_m=20.0) for la, lo in want]  # fmt: skip
            try:
                await mission.upload_mission(MissionPlan(items))
                back = await mission.download_mission()
            except Exception as exc:  # noqa: BLE001 - MissionError: counted, reported below
                failures.append(f"upload {k}: {exc}")
                continue
            got = [(round(i.latitude_deg, 6), round(i.longitude_deg, 6)) for i in back.mission_items]
            if got != [(round(la, 6), round(lo, 6)) for la, lo in want]:
                failures.append(f"download {k}: other items {got[:2]}")
            else:
                ok += 1
        return ok
    finally:
        mavsdk.destroy()


def mavsdk_run(uploads: int, seed: int, loss: float = LOSS) -> tuple[int, list[str], Any]:
    """(MAVSDK missions uploaded and read back, failures, proxy stats): MAVSDK listens (udpin) on the
    proxy's client side; the proxy sends the vehicle's datagrams there from the first one."""
    client_port = 14595 + OFFSET
    proxy = _proxy(seed, client=("127.0.0.1", client_port), loss=loss)
    failures: list[str] = []
    try:
        ok = asyncio.run(_mavsdk_uploads(uploads, client_port, failures))
        return ok, failures, dict(proxy.stats)
    finally:
        proxy.close()


def test_pymavlink_missions_and_params_over_a_lossy_link(sitl: Any) -> None:
    ok, failures, got, total, stats = pymavlink_run(UPLOADS, seed=11)
    print(f"loss {LOSS:.0%}: {ok}/{UPLOADS} uploads, {got}/{total} parameters; proxy {stats}")
    assert stats["dropped"] > 0 and stats["duplicated"] > 0 and stats["reordered"] > 0
    assert ok == UPLOADS, f"{ok} of {UPLOADS} mission uploads at {LOSS:.0%} loss: {failures}"
    assert total is not None and got == total, f"{got} of {total} parameters"


def test_mavsdk_missions_over_a_lossy_link(sitl: Any) -> None:
    ok, failures, stats = mavsdk_run(UPLOADS, seed=12)
    print(f"loss {LOSS:.0%}: MAVSDK {ok}/{UPLOADS} uploads; proxy {stats}")
    assert stats["dropped"] > 0
    assert ok == UPLOADS, f"{ok} of {UPLOADS} MAVSDK mission uploads at {LOSS:.0%} loss: {failures}"
