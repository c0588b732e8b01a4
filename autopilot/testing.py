"""Helpers for tests, examples and benchmarks: write an open scenario, a lossy link proxy; and the SITL
subprocess launcher (re-exported from the production module :mod:`autopilot.sitl_process`).

Nothing here is used by the SITL itself or by ``swarm fly``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from autopilot.sitl_process import ROOT, start_sitl, stop_sitl

__all__ = ["ROOT", "LossyProxy", "open_scenario", "start_sitl", "stop_sitl", "wait_port_free"]


def open_scenario(path: Path, source: Path | None = None) -> Path:
    """Write a copy of ``source`` (default scenarios/course3d.toml) without its obstacles to ``path``."""
    src = source if source is not None else ROOT / "scenarios" / "course3d.toml"
    text = src.read_text()
    cut = text.find("[[obstacles]]")
    path.write_text(text if cut < 0 else text[:cut])
    return path


def wait_port_free(seconds: float = 0.0) -> None:
    time.sleep(seconds)


class LossyProxy:
    """A seeded UDP impairment proxy for tests: a client talks to ``client_port``, the proxy forwards
    to ``target`` from ``upstream_port`` (bind it to the port the server sends to by default, e.g. a
    vehicle's API remote 14540+K, and the server's own datagrams reach it at once), and answers come
    back. Each direction drops a datagram with probability ``loss`` (and, once one is dropped, the next
    with probability ``burst``: bursts of losses), sends it twice with ``duplicate``, holds it back
    behind the next one with ``reorder``, and delays everything by ``delay_s`` plus up to
    ``jitter_s``. Runs in a thread; :attr:`stats` counts what it did. Nothing here is used by the SITL.

    ``client``: the client's address, for a client that listens (MAVSDK's ``udpin://``, a ground
    station's port): the server's datagrams go there from the first one; default: whoever last sent
    to ``client_port``. Servers other than ``target`` that send to ``upstream_port`` (the other vehicles
    of a swarm, whose GCS links all send to 14550+K) each get a client-side socket of their own (an
    ephemeral port), so the client tells them apart and its answers go back to the right one.
    """

    def __init__(self, client_port: int, target: tuple[str, int], upstream_port: int = 0, *, loss: float = 0.0,
                 burst: float = 0.0, duplicate: float = 0.0, reorder: float = 0.0, delay_s: float = 0.0,
                 jitter_s: float = 0.0, seed: int = 0, host: str = "127.0.0.1",
                 client: tuple[str, int] | None = None) -> None:  # fmt: skip
        import random
        import socket
        import threading

        self.target = target
        self.host = host
        self.loss, self.burst, self.duplicate, self.reorder = loss, burst, duplicate, reorder
        self.delay_s, self.jitter_s = delay_s, jitter_s
        self.rng = random.Random(seed)
        self.down = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.down.bind((host, client_port))
        self.up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.up.bind((host, upstream_port))
        for s in (self.down, self.up):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            s.setblocking(False)
        self.client: tuple[str, int] | None = client
        self._fixed_client = client is not None
        self._down_of: dict[tuple[str, int], Any] = {target: self.down}
        """Server address -> the client-side socket its datagrams leave from (and the client answers to)."""
        self._server_of: dict[Any, tuple[str, int]] = {self.down: target}
        self.stats = {"forwarded": 0, "dropped": 0, "duplicated": 0, "reordered": 0}
        self._queue: list[tuple[float, int, socket.socket, bytes, tuple[str, int]]] = []
        self._held: dict[int, tuple[Any, bytes, tuple[str, int]] | None] = {0: None, 1: None}
        self._dropping = {0: False, 1: False}
        self._n = 0
        self._running = True
        self._thread = threading.Thread(target=self._run, name="lossy-proxy", daemon=True)
        self._thread.start()

    def _impair(self, direction: int, sock: Any, data: bytes, dest: tuple[str, int], now: float) -> None:
        import heapq

        rng = self.rng
        p_loss = self.burst if self._dropping[direction] else self.loss
        if rng.random() < p_loss:
            self._dropping[direction] = True
            self.stats["dropped"] += 1
            return
        self._dropping[direction] = False
        copies = [data, data] if rng.random() < self.duplicate else [data]
        self.stats["duplicated"] += len(copies) - 1
        held = self._held[direction]
        out: list[tuple[Any, bytes, tuple[str, int]]] = []
        if held is None and rng.random() < self.reorder:
            self._held[direction] = (sock, data, dest)  # goes out after the next one
            self.stats["reordered"] += 1
            copies = copies[1:]
        else:
            out = [(sock, c, dest) for c in copies]
            if held is not None:
                out.append(held)
                self._held[direction] = None
            copies = []
        out += [(sock, c, dest) for c in copies]
        for so, d, a in out:
            self._n += 1
            t = now + self.delay_s + rng.random() * self.jitter_s
            heapq.heappush(self._queue, (t, self._n, so, d, a))

    def _client_side(self, server: tuple[str, int]) -> Any:
        """The client-side socket of a server (a new one, on an ephemeral port, for a new server)."""
        import socket

        sock = self._down_of.get(server)
        if sock is None:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind((self.host, 0))
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            sock.setblocking(False)
            self._down_of[server] = sock
            self._server_of[sock] = server
        return sock

    def _run(self) -> None:
        import heapq
        import select

        while self._running:
            now = time.monotonic()
            while self._queue and self._queue[0][0] <= now:
                _, _, sock, data, addr = heapq.heappop(self._queue)
                try:
                    sock.sendto(data, addr)
                    self.stats["forwarded"] += 1
                except OSError:
                    pass
            wait = 0.05 if not self._queue else max(0.0, self._queue[0][0] - now)
            try:
                ready, _, _ = select.select([self.up, *self._server_of], [], [], min(wait, 0.05))
            except (OSError, ValueError):
                return
            now = time.monotonic()
            for s in ready:
                while True:
                    try:
                        data, addr = s.recvfrom(65535)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        break
                    if s is not self.up:
                        if not self._fixed_client:
                            self.client = (addr[0], int(addr[1]))
                        self._impair(0, self.up, data, self._server_of[s], now)
                    elif self.client is not None:
                        server = (addr[0], int(addr[1]))
                        self._impair(1, self._client_side(server), data, self.client, now)

    def close(self) -> None:
        self._running = False
        self._thread.join(timeout=2.0)
        for s in [self.up, *self._server_of]:
            s.close()

    def __enter__(self) -> LossyProxy:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- lossy-link clients (tests/test_lossy_links.py, scripts/lossy_sweep.py) ----------------------------


class SimClockLink:
    """A pymavlink connection whose deadlines are in the vehicle's simulated time.

    :meth:`recv` reads every message and keeps :attr:`sim_s`, the latest time_boot_ms of vehicle
    ``sysid`` (s); the clients below give up after a number of simulated seconds, so a loaded machine
    (a slower simulation) gives them more wall time, never less. Their retry timers are wall time, as
    every MAVLink client's (``retry_s``: MAVSDK's mission transfer retries after 0.25-1.5 s).
    ``stall_s``: wall seconds without simulated time advancing that count as a dead SITL (raised).
    """

    def __init__(self, conn: Any, sysid: int = 1, retry_s: float = 0.5, stall_s: float = 60.0) -> None:
        self.conn = conn
        self.sysid = sysid
        self.retry_s = retry_s
        self.stall_s = stall_s
        self.sim_s = -1.0
        self._advanced_wall_s = time.monotonic()

    def recv(self, kinds: str | list[str], timeout_s: float, cond: Any = None) -> Any:
        """The first message of ``kinds`` (satisfying cond) within timeout_s wall, else None."""
        want = {kinds} if isinstance(kinds, str) else set(kinds)
        end = time.monotonic() + timeout_s
        while True:
            now = time.monotonic()
            m = self.conn.recv_match(blocking=True, timeout=max(0.001, min(end - now, 0.1)))
            if m is not None and m.get_srcSystem() == self.sysid:
                t = getattr(m, "time_boot_ms", None)
                if t is not None and t / 1000.0 > self.sim_s:
                    self.sim_s = t / 1000.0
                    self._advanced_wall_s = time.monotonic()
                if m.get_type() in want and (cond is None or cond(m)):
                    return m
            if time.monotonic() - self._advanced_wall_s > self.stall_s:
                raise RuntimeError(f"no simulated time from vehicle {self.sysid} for {self.stall_s:.0f} s")
            if time.monotonic() >= end:
                return None

    def wait_sim(self) -> float:
        """The simulated time now (reads until a stamped message came)."""
        while self.sim_s < 0:
            self.recv([], 0.1)
        return self.sim_s


def lossy_mission_upload(link: SimClockLink, items: list[Any], deadline_sim_s: float = 60.0) -> str:
    """The mission upload handshake over a lossy link, as a MAVSDK / QGC client does it: MISSION_COUNT,
    then answer every MISSION_REQUEST(_INT) with its item; after ``link.retry_s`` without a request
    send again what was asked last (the count before any request). Success is the MISSION_ACK
    ACCEPTED after the last item went out at least once (an ACCEPTED before that is stale). Returns
    "ok", "ack <MAV_MISSION_RESULT>" (refused) or "deadline"."""
    from pymavlink.dialects.v20 import common as mav

    conn, n = link.conn, len(items)
    sysid = items[0].target_system if items else 1
    start = link.wait_sim()
    conn.mav.mission_count_send(sysid, 1, n, 0)
    asked: Any = None  # the item asked for last (None: the count)
    sent_last = False
    while link.sim_s - start < deadline_sim_s:
        m = link.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], link.retry_s)
        if m is None:
            if asked is None:
                conn.mav.mission_count_send(sysid, 1, n, 0)
            else:
                conn.mav.send(asked)
            continue
        if m.get_type() == "MISSION_ACK":
            if m.type != mav.MAV_MISSION_ACCEPTED:
                return f"ack {m.type}"
            if sent_last:
                return "ok"
            continue
        if 0 <= m.seq < n:
            asked = items[m.seq]
            conn.mav.send(asked)
            sent_last = sent_last or m.seq == n - 1
    return "deadline"


def lossy_mission_download(link: SimClockLink, deadline_sim_s: float = 60.0, sysid: int = 1) -> list[Any] | None:
    """MISSION_REQUEST_LIST (again every retry_s until MISSION_COUNT), then each item in turn (again until it
    comes), then MISSION_ACK; the items, or None at the deadline."""
    from pymavlink.dialects.v20 import common as mav

    conn = link.conn
    start = link.wait_sim()
    cnt = None
    while cnt is None and link.sim_s - start < deadline_sim_s:
        conn.mav.mission_request_list_send(sysid, 1, 0)
        cnt = link.recv("MISSION_COUNT", link.retry_s)
    if cnt is None:
        return None
    got: dict[int, Any] = {}
    while len(got) < cnt.count and link.sim_s - start < deadline_sim_s:
        seq = min(set(range(cnt.count)) - set(got))
        conn.mav.mission_request_int_send(sysid, 1, seq, 0)
        m = link.recv("MISSION_ITEM_INT", link.retry_s, lambda m, s=seq: m.seq == s)
        if m is not None:
            got[seq] = m
    conn.mav.mission_ack_send(sysid, 1, mav.MAV_MISSION_ACCEPTED, 0)
    return [got[k] for k in range(cnt.count)] if len(got) == cnt.count else None


def lossy_param_download(link: SimClockLink, deadline_sim_s: float = 60.0, sysid: int = 1) -> tuple[int, int | None]:
    """PARAM_REQUEST_LIST, then the missing indices by PARAM_REQUEST_READ (10 at a time, after retry_s of
    quiet), as QGC / MAVSDK complete a list; (parameters received, param_count or None)."""
    conn = link.conn
    start = link.wait_sim()
    conn.mav.param_request_list_send(sysid, 1)
    params: set[int] = set()
    total = None
    quiet_since = time.monotonic()
    while link.sim_s - start < deadline_sim_s:
        m = link.recv("PARAM_VALUE", 0.1)
        if m is not None:
            total = m.param_count
            if 0 <= m.param_index < total:
                params.add(m.param_index)
            quiet_since = time.monotonic()
        if total is not None and len(params) >= total:
            break
        if time.monotonic() - quiet_since > link.retry_s:
            if total is None:
                conn.mav.param_request_list_send(sysid, 1)
            else:
                for i in sorted(set(range(total)) - params)[:10]:
                    conn.mav.param_request_read_send(sysid, 1, b"", i)
            quiet_since = time.monotonic()
    return len(params), total


def waypoints(lat0_deg: float, lon0_deg: float, n: int, k: int, sysid: int = 1) -> list[Any]:
    """n MISSION_ITEM_INT waypoints north of (lat0, lon0), shifted east and up by k (each upload differs)."""
    from pymavlink.dialects.v20 import common as mav

    return [mav.MAVLink_mission_item_int_message(
        sysid, 1, s, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_WAYPOINT, int(s == 0), 1, 0, 20.0, 0,
        0, int((lat0_deg + (s + 1) * 100 * 9e-6) * 1e7), int((lon0_deg + k * 50 * 1.3e-5) * 1e7), 50.0 + k, 0)
        for s in range(n)]  # fmt: skip
