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
    """

    def __init__(self, client_port: int, target: tuple[str, int], upstream_port: int = 0, *, loss: float = 0.0,
                 burst: float = 0.0, duplicate: float = 0.0, reorder: float = 0.0, delay_s: float = 0.0,
                 jitter_s: float = 0.0, seed: int = 0, host: str = "127.0.0.1") -> None:  # fmt: skip
        import random
        import socket
        import threading

        self.target = target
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
        self.client: tuple[str, int] | None = None
        self.stats = {"forwarded": 0, "dropped": 0, "duplicated": 0, "reordered": 0}
        self._queue: list[tuple[float, int, socket.socket, bytes, tuple[str, int]]] = []
        self._held: dict[int, tuple[bytes, tuple[str, int]] | None] = {0: None, 1: None}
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
        out: list[tuple[bytes, tuple[str, int]]] = []
        if held is None and rng.random() < self.reorder:
            self._held[direction] = (data, dest)  # goes out after the next one
            self.stats["reordered"] += 1
            copies = copies[1:]
        else:
            out = [(c, dest) for c in copies]
            if held is not None:
                out.append(held)
                self._held[direction] = None
            copies = []
        out += [(c, dest) for c in copies]
        for d, a in out:
            self._n += 1
            t = now + self.delay_s + rng.random() * self.jitter_s
            heapq.heappush(self._queue, (t, self._n, sock, d, a))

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
                ready, _, _ = select.select([self.down, self.up], [], [], min(wait, 0.05))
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
                    if s is self.down:
                        self.client = (addr[0], int(addr[1]))
                        self._impair(0, self.up, data, self.target, now)
                    elif self.client is not None:
                        self._impair(1, self.down, data, self.client, now)

    def close(self) -> None:
        self._running = False
        self._thread.join(timeout=2.0)
        self.down.close()
        self.up.close()

    def __enter__(self) -> LossyProxy:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
