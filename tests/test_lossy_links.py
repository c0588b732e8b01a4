"""Lossy links: pymavlink and MAVSDK through a seeded impairment proxy (autopilot.testing.LossyProxy)
with 20 % loss (bursts), 10 % duplicates, 10 % reordering and 5-25 ms delay in both directions.

* pymavlink: N of N mission uploads succeed (each read back item by item), then the whole parameter
  list downloads (autopilot.testing's lossy_* clients retry as MAVSDK / QGC do);
* MAVSDK (the native ``mavsdk`` binding, its own retries): mission uploads within UPLOAD_CALLS
  upload_mission calls, each read back on the vehicle's clean GCS link: at least 90 % (all 100 in
  the slow tier), at least 80 % at the first call; MAVSDK's own downloads through the proxy are counted
  too. MAVSDK's 5 sends per item bound both, whatever the vehicle does (docs/sitl.md).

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
DEADLINE_SIM_S = 60.0
"""Each transfer (upload, download, parameter list) gives up after this many simulated seconds."""
UPLOAD_CALLS = 3
"""MAVSDK: upload_mission calls per mission at most (the application's retry of a failed transfer)."""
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


def pymavlink_run(uploads: int, seed: int, loss: float = LOSS, param_runs: int = 1) -> dict[str, Any]:
    """pymavlink through the proxy: ``uploads`` missions uploaded and read back, then ``param_runs``
    parameter downloads; {"uploads": ok, "failures": [...], "params": complete downloads,
    "param_counts": [(received, param_count)], "proxy": stats}."""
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
            res = lossy_mission_upload(link, items, DEADLINE_SIM_S)
            if res != "ok":
                failures.append(f"upload {k}: {res}")
                continue
            back = lossy_mission_download(link, DEADLINE_SIM_S)
            if back is None:
                failures.append(f"download {k}: deadline")
            elif [(m.x, m.y, round(m.z, 3)) for m in back] != [(m.x, m.y, round(m.z, 3)) for m in items]:
                failures.append(f"download {k}: other items")
            else:
                ok += 1
        counts = [lossy_param_download(link, DEADLINE_SIM_S) for _ in range(param_runs)]
        complete = sum(total is not None and got == total for got, total in counts)
        return {"uploads": ok, "failures": failures, "params": complete, "param_counts": counts,
                "proxy": dict(proxy.stats)}  # fmt: skip
    finally:
        conn.close()
        proxy.close()


def _same_place(got: list[tuple[int, int]], want: list[tuple[float, float]]) -> bool:
    """degE7 positions equal to (lat, lon) degrees within one unit."""
    if len(got) != len(want):
        return False
    return all(abs(x - round(la * 1e7)) <= 1 and abs(y - round(lo * 1e7)) <= 1
               for (x, y), (la, lo) in zip(got, want, strict=True))  # fmt: skip


async def _mavsdk_uploads(uploads: int, port: int, verify: SimClockLink, failures: list[str]) -> tuple[int, int, int]:
    """(uploads read back right, of them at the first upload_mission call, MAVSDK downloads right). A
    failed upload_mission is called again, at most UPLOAD_CALLS times in all, as a MAVSDK application
    does (MAVSDK gives an item up after 5 sends: a burst of lost items ends its transfer, whatever the
    vehicle does). Each upload is read back on the vehicle's clean GCS link (pymavlink), then
    downloaded by MAVSDK through the proxy (its own 5 tries per item)."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.mission import MissionAsync, MissionError, MissionItem, MissionPlan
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
        ok_up = ok_down = first = 0
        for k in range(uploads):
            want = [(pos.latitude_deg + (s + 1) * 100 * 9e-6, pos.longitude_deg + k * 50 * 1.3e-5) for s in range(6)]
            items = [MissionItem(latitude_deg=la, longitude_deg=lo, relative_altitude_m=50.0 + k, is_fly_through=True,
                                 acceptance_radius_m=20.0) for la, lo in want]  # fmt: skip
            calls = 0
            while calls < UPLOAD_CALLS:
                calls += 1
                try:
                    await mission.upload_mission(MissionPlan(items))
                    break
                except MissionError as exc:
                    failures.append(f"upload {k} call {calls}: {str(exc).split(';')[0]}")
                    await asyncio.sleep(1.0)  # MAVSDK answers BUSY until its transfer is cleaned up
            else:
                continue
            back = lossy_mission_download(verify, DEADLINE_SIM_S)
            if back is not None and _same_place([(m.x, m.y) for m in back], want):
                ok_up += 1
                first += calls == 1
            else:
                failures.append(f"upload {k}: read back {None if back is None else [(m.x, m.y) for m in back[:2]]}")
            try:
                down = await mission.download_mission()
            except Exception as exc:  # noqa: BLE001 - MissionError: counted, reported below
                failures.append(f"download {k}: {str(exc).split(';')[0]}")
                continue
            got = [(round(i.latitude_deg * 1e7), round(i.longitude_deg * 1e7)) for i in down.mission_items]
            if _same_place(got, want):
                ok_down += 1
            else:
                failures.append(f"download {k}: other items {got[:2]}")
        return ok_up, first, ok_down
    finally:
        mavsdk.destroy()


def mavsdk_run(uploads: int, seed: int, loss: float = LOSS) -> dict[str, Any]:
    """MAVSDK through the proxy: {"uploads": read back right, "first_call": of them at the first
    upload_mission call, "downloads": MAVSDK's own downloads right, "failures": [...], "proxy": stats}.
    MAVSDK listens (udpin) on the proxy's client side (the proxy sends the vehicle's datagrams there from
    the first one); the read-back is on the vehicle's GCS link, clean."""
    client_port = 14595 + OFFSET
    proxy = _proxy(seed, client=("127.0.0.1", client_port), loss=loss)
    verify = SimClockLink(mavutil.mavlink_connection(f"udpin:127.0.0.1:{14550 + OFFSET}", source_system=246))
    failures: list[str] = []
    try:
        up, first, down = asyncio.run(_mavsdk_uploads(uploads, client_port, verify, failures))
        return {"uploads": up, "first_call": first, "downloads": down, "failures": failures,
                "proxy": dict(proxy.stats)}  # fmt: skip
    finally:
        verify.conn.close()
        proxy.close()


@pytest.mark.timeout(3600 if SLOW else 600)
def test_pymavlink_missions_and_params_over_a_lossy_link(sitl: Any) -> None:
    r = pymavlink_run(UPLOADS, seed=11)
    stats, (got, total) = r["proxy"], r["param_counts"][0]
    print(f"loss {LOSS:.0%}: {r['uploads']}/{UPLOADS} uploads, {got}/{total} parameters; proxy {stats}")
    assert stats["dropped"] > 0 and stats["duplicated"] > 0 and stats["reordered"] > 0
    assert r["uploads"] == UPLOADS, f"{r['uploads']} of {UPLOADS} mission uploads at {LOSS:.0%} loss: {r['failures']}"
    assert total is not None and got == total, f"{got} of {total} parameters"


@pytest.mark.timeout(3600 if SLOW else 600)
def test_mavsdk_missions_over_a_lossy_link(sitl: Any) -> None:
    r = mavsdk_run(UPLOADS, seed=12)
    up, first, down = r["uploads"], r["first_call"], r["downloads"]
    print(f"loss {LOSS:.0%}: MAVSDK {up}/{UPLOADS} uploads ({first} at the first call), {down}/{UPLOADS} "
          f"downloads; proxy {r['proxy']}; {r['failures']}")
    assert r["proxy"]["dropped"] > 0
    # MAVSDK gives an item up after 5 sends (a 0.5 s wait for a request counts as one), so a burst of losses
    # on one item fails that call whatever the vehicle does (measured at 20 %: 100/100 within 2 calls, 93 at
    # the first, twice); before the vehicle repeated its final ACK to lossy clients, half failed (MAVSDK
    # waits silently for that ACK)
    assert up >= (1.0 if SLOW else 0.9) * UPLOADS, f"{up} of {UPLOADS} MAVSDK uploads at {LOSS:.0%}: {r['failures']}"
    assert first >= 0.8 * UPLOADS, f"{first} of {UPLOADS} at MAVSDK's first call: {r['failures']}"
    # MAVSDK's download is its own (5 tries per item, ~4 % of 7-message downloads fail at 20 % loss each way)
    assert down >= 0.7 * UPLOADS, f"{down} of {UPLOADS} MAVSDK mission downloads: {r['failures']}"
