"""SITL benchmark: real-time factor (lockstep), real-time pacing jitter and COMMAND_LONG -> ACK latency.

For N in (1, 6, 20) vehicles (default), every telemetry stream at 10 Hz or more on both links:

* lockstep real-time factor: a lockstep client (this script) grants steps in batches of 40 and the
  SITL runs as fast as it can; RTF = simulated seconds / wall seconds (and / CPU seconds of this
  process, "(CPU)": on a shared machine the wall figure moves by +-20 % between runs, the CPU one less);
* real-time jitter: lateness of each control step's start against its schedule (p50, p99), ms;
* command latency: a pymavlink client sends COMMAND_LONG (an unsupported command, so nothing
  changes) and times the COMMAND_ACK (p50, p99), ms, against a real-time SITL subprocess.

The scenario is scenarios/course3d.toml without its obstacles, widened to the largest count; its
altitude layers are narrowed so that they still fit inside the 40 m checkpoint radius at that count
(course.layer_spacing_m: 12 m for 6 UAVs, 3.4 m for 20).

Run: python bench/sitl.py [--counts 1 6 20] [--seconds 10] [--samples 200]. Loopback only.
Prints one JSON line per N on stdout (the table of the same figures goes to stderr); the smallest
run, as tests/test_bench.py makes it: ``--counts 20 --seconds 1 --samples 5``.
"""

from __future__ import annotations

import argparse
import os
import re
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

from _cli import Parser, emit, note, positive_float, positive_int  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from autopilot.sitl import Sitl, SitlConfig  # noqa: E402
from autopilot.telemetry import BUILDERS  # noqa: E402
from autopilot.testing import open_scenario, start_sitl, stop_sitl  # noqa: E402
from flightsim.scenario import load_scenario  # noqa: E402

OFFSET = 5000
LAYER_FILL = 0.8
"""The widened fleet's layers span this fraction of the smallest checkpoint radius (at most)."""


def bench_scenario(path: Path, count: int) -> tuple[Path, float]:
    """Write the open Course3D (no obstacles) for a fleet of ``count`` UAVs to ``path``; returns the
    path and its course.layer_spacing_m, metres.

    The shipped 12 m layers span +-30 m over 6 UAVs, inside the 40 m checkpoint radius; over 20 they
    would span +-114 m, which the scenario check rejects. So the spacing is the shipped one or, where
    that does not fit, the one whose layers span LAYER_FILL of the smallest radius. The file is loaded
    (validated) before it is returned, so a scenario the SITL would refuse fails here, by name.
    """
    src = load_scenario(open_scenario(path, None))
    radii = [cp.radius_m for cp in src.course.checkpoints]
    radii += [g.radius_m for g in ([src.course.goal] if src.course.goal else []) + list(src.course.goals or [])]
    half = (count - 1) / 2.0
    spacing = src.course.layer_spacing_m
    if half > 0 and spacing * half >= min(radii):
        spacing = LAYER_FILL * min(radii) / half
    text = path.read_text()
    for key, value in (("count", str(count)), ("layer_spacing_m", f"{spacing:.3f}")):
        text, hits = re.subn(rf"^{key}\s*=\s*[0-9.]+", f"{key} = {value}", text, count=1, flags=re.MULTILINE)
        if hits != 1:
            raise RuntimeError(f"{path}: no '{key} = ...' line to set for the benchmark")
    path.write_text(text)
    load_scenario(path)
    return path, float(f"{spacing:.3f}")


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
    if not lat:
        raise RuntimeError(f"no COMMAND_ACK in {samples} commands to the SITL of {n} UAVs")
    a = np.array(lat)
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def main() -> int:
    ap = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--counts", type=positive_int, nargs="+", default=[1, 6, 20], help="fleet sizes")
    ap.add_argument(
        "--seconds", type=positive_float, default=10.0, help="simulated seconds per RTF / jitter run (at least 1)"
    )
    ap.add_argument("--samples", type=positive_int, default=200, help="commands per latency run")
    args = ap.parse_args()
    if args.seconds < 1.0:
        ap.error(f"argument --seconds: expected at least 1 (lockstep steps are granted a second at a time), "
                 f"got {args.seconds:g}")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        scn, spacing = bench_scenario(Path(tmp) / "open.toml", max(args.counts))
        note(f"{'N':>3} {'lockstep RTF':>13} {'(CPU)':>7} {'jitter p50 ms':>14} {'p99 ms':>8} {'ack p50 ms':>11}"
             f" {'p99 ms':>8}")  # fmt: skip
        for n in args.counts:
            rtf, rtf_cpu = lockstep_rtf(scn, n, args.seconds)
            jitter_s = min(args.seconds, 10.0)
            j50, j99 = realtime_jitter_ms(scn, n, jitter_s)
            a50, a99 = ack_latency_ms(scn, n, args.samples)
            note(f"{n:>3} {rtf:>12.2f}x {rtf_cpu:>6.2f}x {j50:>14.2f} {j99:>8.2f} {a50:>11.2f} {a99:>8.2f}")
            emit({
                "uavs": n, "fleet_in_scenario": max(args.counts), "layer_spacing_m": spacing,
                "sim_seconds": args.seconds, "jitter_sim_seconds": jitter_s, "ack_samples": args.samples,
                "lockstep_rtf_wall": round(rtf, 3), "lockstep_rtf_cpu": round(rtf_cpu, 3),
                "jitter_p50_ms": round(j50, 4), "jitter_p99_ms": round(j99, 4),
                "ack_p50_ms": round(a50, 4), "ack_p99_ms": round(a99, 4),
            })  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
