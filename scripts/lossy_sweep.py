"""Where each client breaks on a lossy link: sweep LossyProxy's loss and count successes.

Per loss level (default 0, 10, ..., 60 %; bursts 30 %, 10 % duplicates, 10 % reordering, 5-25 ms
delay, both directions, as tests/test_lossy_links.py): N pymavlink mission uploads (each read back),
P parameter downloads (the whole list), N MAVSDK mission uploads (each read back on the vehicle's clean
GCS link; at its first upload_mission call, and within 3 calls) and N MAVSDK mission downloads through
the proxy, against one
``swarm sitl --speedup 2``. Deadlines are simulated time (--deadline, 60 s per transfer). Prints a Markdown table
(docs/sitl.md, Security and failures, has the measured one); ``--json FILE`` writes the numbers.

    ip netns exec NS python scripts/lossy_sweep.py [--levels 0,0.1,...] [--uploads 10] [--params 3]
        [--deadline 60] [--port-offset 2300]

(in a private network namespace: it uses the fixed ports of tests/test_lossy_links.py).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import tests.test_lossy_links as lossy  # noqa: E402
from autopilot.testing import open_scenario, start_sitl, stop_sitl  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--levels", default="0,0.1,0.2,0.3,0.4,0.5,0.6", help="loss fractions, comma-separated")
    ap.add_argument("--uploads", type=int, default=10, help="mission uploads per client and level (default 10)")
    ap.add_argument("--params", type=int, default=3, help="parameter downloads per level (default 3)")
    ap.add_argument("--seed", type=int, default=1, help="the proxy's seed (default 1)")
    ap.add_argument("--deadline", type=float, default=60.0, help="per transfer, simulated s (default 60)")
    ap.add_argument("--port-offset", type=int, default=lossy.OFFSET, help=f"default {lossy.OFFSET}, as the test")
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = ap.parse_args(argv)
    lossy.OFFSET, lossy.DEADLINE_SIM_S = args.port_offset, args.deadline
    levels = [float(x) for x in args.levels.split(",")]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        proc = start_sitl(open_scenario(Path(tmp) / "open.toml"), 1, lossy.OFFSET, "--speedup", "2")
        try:
            for loss in levels:
                t0 = time.monotonic()
                try:
                    py = lossy.pymavlink_run(args.uploads, args.seed, loss, param_runs=args.params)
                except (AssertionError, RuntimeError) as exc:  # e.g. no position through the proxy at all
                    py = {"uploads": 0, "params": 0, "param_counts": [], "failures": [f"no start: {exc}"]}
                try:
                    ms = lossy.mavsdk_run(args.uploads, args.seed + 1, loss)
                except AssertionError as exc:
                    ms = {"uploads": 0, "downloads": 0, "failures": [f"no start: {exc}"]}
                row = {"loss": loss, "pymavlink_uploads": py["uploads"], "params": py["params"],
                       "param_counts": py["param_counts"], "mavsdk_uploads": ms["uploads"],
                       "mavsdk_first_call": ms.get("first_call", 0),
                       "mavsdk_downloads": ms["downloads"], "failures": {"pymavlink": py["failures"],
                       "mavsdk": ms["failures"]},
                       "wall_s": round(time.monotonic() - t0, 1)}  # fmt: skip
                rows.append(row)
                print(json.dumps(row), file=sys.stderr, flush=True)
        finally:
            stop_sitl(proc)
    n, p = args.uploads, args.params
    print("| loss | pymavlink mission upload + read-back | parameter download (whole list) "
          "| MAVSDK mission upload, first call (within 3 calls) | MAVSDK mission download |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['loss']:.0%} | {r['pymavlink_uploads']}/{n} | {r['params']}/{p} | {r['mavsdk_first_call']}/{n} "
              f"({r['mavsdk_uploads']}/{n}) | {r['mavsdk_downloads']}/{n} |")
    if args.json is not None:
        args.json.write_text(json.dumps({"uploads": n, "params": p, "seed": args.seed, "rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
