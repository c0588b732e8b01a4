"""SITL benchmark: real-time factor (lockstep), real-time pacing jitter and COMMAND_LONG -> ACK latency.

For N in (1, 6, 20) vehicles (default), every telemetry stream at 10 Hz or more on both links:

* lockstep real-time factor: a lockstep client (this script) grants steps in batches of 40 and the
  SITL runs as fast as it can; RTF = simulated seconds / wall seconds (and / CPU seconds of this
  process, "(CPU)": on a shared machine the wall figure moves by +-20 % between runs, the CPU one less);
* real-time jitter: lateness of each control step's start against its schedule (p50, p99), ms;
* command latency: a pymavlink client sends COMMAND_LONG (an unsupported command, so nothing
  changes) and times the COMMAND_ACK (p50, p99), ms, against a real-time SITL subprocess.

Run: python bench/sitl.py [--counts 1 6 20] [--seconds 10]. Loopback only.
"""

from __future__ import annotations

import argparse
import os
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402

from autopilot.sitl import Sitl, SitlConfig  # noqa: E402
from autopilot.telemetry import BUILDERS  # noqa: E402
from autopilot.testing import open_scenario, start_sitl, stop_sitl  # noqa: E402
from flightsim.scenario import load_scenario  # noqa: E402

OFFSET = 5000


def _all_streams_10hz(sitl: Sitl) -> None:
    for node in sitl.nodes:
        for streams in node.streams.values():
            for mid in BUILDERS:
                streams.set_rate(mid, max(10.0, 1.0 / streams.interval_s.get(mid, 1.0)))


def _fly_all(sitl: Sitl) -> None:
    for v in sitl.vehicles:
        v.arm()
        v.takeoff(None)


def lockstep_rtf(scn_path: Path, n: int, seconds: float) -> tuple[float, float]:
    """(wall-clock RTF, CPU-time RTF): the second divides by this process's CPU seconds instead, so
    it shows the SITL's own cost when other work on a shared machine slows the wall clock."""
    sitl = Sitl(load_scenario(scn_path), SitlConfig(count=n, lockstep=True, port_offset=OFFSET))
    _all_streams_10hz(sitl)
    _fly_all(sitl)
    port = 4560 + OFFSET
    th = threading.Thread(target=sitl.run, kwargs={"duration_s": seconds + 1.0}, daemon=True)
    th.start()
    cli = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    cli.settimeout(10)
    cli.sendto(b"ATTACH", ("127.0.0.1", port))
    cli.recvfrom(256)
    steps = int(seconds * sitl.config.control_hz)
    t0 = time.perf_counter()
    c0 = time.process_time()
    done = 0
    while done < steps:
        cli.sendto(b"STEP 40", ("127.0.0.1", port))
        cli.recvfrom(256)
        done += 40
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    cli.sendto(b"STEP 1000000", ("127.0.0.1", port))
    th.join()
    sitl.close()
    sim_s = done / sitl.config.control_hz
    return sim_s / wall, sim_s / cpu


def realtime_jitter_ms(scn_path: Path, n: int, seconds: float) -> tuple[float, float]:
    sitl = Sitl(load_scenario(scn_path), SitlConfig(count=n, port_offset=OFFSET + 100))
    _all_streams_10hz(sitl)
    _fly_all(sitl)
    sitl.run(duration_s=seconds, record_stats=True)
    sitl.close()
    late = np.array(sitl.stats.start_lateness_s[5:]) * 1e3
    return float(np.percentile(late, 50)), float(np.percentile(late, 99))


def ack_latency_ms(scn_path: Path, n: int, samples: int) -> tuple[float, float]:
    proc = start_sitl(scn_path, n, OFFSET + 200)
    try:
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14540 + OFFSET + 200}", source_system=245)
        conn.wait_heartbeat(timeout=30)
        lat = []
        for _ in range(samples):
            t0 = time.perf_counter()
            conn.mav.command_long_send(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)
            m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=2, condition="COMMAND_ACK.command==31999")
            if m is not None:
                lat.append((time.perf_counter() - t0) * 1e3)
            time.sleep(0.01)
        conn.close()
    finally:
        stop_sitl(proc)
    a = np.array(lat)
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--counts", type=int, nargs="+", default=[1, 6, 20])
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per RTF / jitter run")
    ap.add_argument("--samples", type=int, default=200, help="commands per latency run")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        scn = open_scenario(Path(tmp) / "open.toml", None)
        # the open course3d has 6 UAVs: widen the fleet for 20
        text = scn.read_text().replace("count = 6", f"count = {max(args.counts)}")
        scn.write_text(text)
        print(f"{'N':>3} {'lockstep RTF':>13} {'(CPU)':>7} {'jitter p50 ms':>14} {'p99 ms':>8} {'ack p50 ms':>11}"
              f" {'p99 ms':>8}")  # fmt: skip
        for n in args.counts:
            rtf, rtf_cpu = lockstep_rtf(scn, n, args.seconds)
            j50, j99 = realtime_jitter_ms(scn, n, min(args.seconds, 10.0))
            a50, a99 = ack_latency_ms(scn, n, args.samples)
            row = f"{n:>3} {rtf:>12.2f}x {rtf_cpu:>6.2f}x {j50:>14.2f} {j99:>8.2f} {a50:>11.2f} {a99:>8.2f}"
            print(row, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
