"""Benchmark: Swarm stepping against raw JSBSim stepping of the same aircraft, in one process.

For N = 1, 6, 20 and 100 UAVs in a world of 200 obstacles it times
(a) raw ``FGFDMExec.run()`` of N bundled UAVs (the baseline), and
(b) ``Swarm.step`` with held controls: collisions (swept) every physics step, rays and sensors at
    the control rate,
and prints one JSON line per N with both figures, their ratio (b / a) and the real-time factor of
(b). Target: ratio <= 1.5 at N = 20. Then one line of Course3D environment throughput (agent-steps/s
of ``Course3DCore.step`` with random actions, resets included), which Swarm speed bounds.
Usage: ``python bench/flightsim_step.py [--seconds S] [--counts N ...] [--env-steps K] [--interleaved]``;
the smallest run (tests/test_bench.py): ``--seconds 0.25 --counts 1 --env-steps 5``. One JSON object
per line on stdout.

On a loaded machine the two figures of one line may be taken under different loads; with
``--interleaved`` they are taken in alternating control periods (raw JSBSim for one period, then one
``Swarm.step``) and timed in process CPU seconds, so both see the same load.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from _cli import Parser, emit, non_negative_int, positive_float, positive_int

from flightsim.scenario import parse_scenario
from flightsim.swarm import Swarm


def scenario(n: int, n_obstacles: int = 200, seed: int = 0) -> Any:
    """N UAVs in a grid at 150 m, heading north, over 200 random obstacles (all below 120 m)."""
    rng = np.random.default_rng(seed)
    cols = math.ceil(math.sqrt(n))
    starts = [{"pos_ned_m": [-1500.0 + 40.0 * (i // cols), -600.0 + 40.0 * (i % cols), -150.0]} for i in range(n)]
    obstacles = []
    for k in range(n_obstacles):
        c = [float(rng.uniform(-1500, 1500)), float(rng.uniform(-1500, 1500))]
        if k % 3 == 0:
            obstacles.append({"shape": "box", "center_ned_m": [*c, -40.0], "size_m": [30.0, 30.0, 80.0],
                              "rotation_deg": float(rng.uniform(0, 90))})
        elif k % 3 == 1:
            obstacles.append({"shape": "cylinder", "center_ned_m": [*c, -50.0], "radius_m": 10.0, "height_m": 100.0})
        else:
            obstacles.append({"shape": "sphere", "center_ned_m": [*c, -80.0], "radius_m": 20.0})
    return parse_scenario({
        "name": f"bench{n}",
        "origin": {"lat_deg": 47.4, "lon_deg": 8.5, "alt_m": 400.0},
        "world": {"north_m": [-2000.0, 3000.0], "east_m": [-2000.0, 2000.0], "ceiling_m": 500.0},
        "obstacles": obstacles,
        "fleet": {"count": n, "min_separation_m": 5.0, "starts": starts},
        "course": {"goal": {"pos_ned_m": [2500.0, 0.0, -150.0], "radius_m": 30.0}},
    })


def trim_controls(n: int) -> np.ndarray:
    """Roughly level cruise: a little up elevator, cruise throttle (from the trim test)."""
    c = np.zeros((n, 4))
    c[:, 1] = -0.25
    c[:, 3] = 0.73
    return c


def time_raw(scn: Any, seconds: float) -> float:
    """Wall seconds per simulated second for N bare FGFDMExec.run() loops (controls held)."""
    sw = Swarm(scn)
    fdms = [ac.fdm for ac in sw.aircraft]
    for ac, c in zip(sw.aircraft, trim_controls(sw.count), strict=True):
        ac.set_controls(*c)
    steps = int(seconds * sw.physics_hz)
    t0 = time.perf_counter()
    for _ in range(steps):
        for fdm in fdms:
            fdm.run()
    return (time.perf_counter() - t0) / seconds


def time_swarm(scn: Any, seconds: float) -> tuple[float, int]:
    """Wall seconds per simulated second of Swarm.step, and the number of UAVs still flying."""
    sw = Swarm(scn)
    controls = trim_controls(sw.count)
    steps = int(seconds * sw.control_hz)
    t0 = time.perf_counter()
    for _ in range(steps):
        st = sw.step(controls)
    return (time.perf_counter() - t0) / seconds, int(st.truth.alive.sum())


def time_interleaved(scn: Any, seconds: float) -> tuple[float, float, int]:
    """(raw, swarm) CPU seconds per simulated second, measured in alternating control periods, and
    the number of UAVs still flying. Two swarms of the same scenario: one stepped raw, one by Swarm."""
    raw_sw, sw = Swarm(scn), Swarm(scn)
    fdms = [ac.fdm for ac in raw_sw.aircraft]
    for ac, c in zip(raw_sw.aircraft, trim_controls(raw_sw.count), strict=True):
        ac.set_controls(*c)
    controls = trim_controls(sw.count)
    raw_s = swarm_s = 0.0
    clock = time.process_time
    for _ in range(int(seconds * sw.control_hz)):
        t0 = clock()
        for _ in range(sw.substeps):
            for fdm in fdms:
                fdm.run()
        t1 = clock()
        st = sw.step(controls)
        t2 = clock()
        raw_s += t1 - t0
        swarm_s += t2 - t1
    return raw_s / seconds, swarm_s / seconds, int(st.truth.alive.sum())


def time_course3d(count: int, steps: int, seed: int = 0) -> float:
    """Agent-steps per wall second of the Course3D env (shipped scenario, random actions, resets included)."""
    from flightsim.envs.course3d import Course3DCore

    core = Course3DCore(count=count, seed=seed)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.0, 1.0, (steps, core.n, 2))
    t0 = time.perf_counter()
    for a in actions:
        core.step(a)
        if core.done:
            core.reset()
    return steps * core.n / (time.perf_counter() - t0)


def main() -> None:
    parser = Parser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--seconds", type=positive_float, default=10.0, help="simulated seconds per measurement (halved above 20 UAVs)"
    )
    parser.add_argument("--counts", type=positive_int, nargs="+", default=[1, 6, 20, 100], help="fleet sizes")
    parser.add_argument("--env-steps", type=non_negative_int, default=300, help="Course3D decision steps (0: skip)")
    parser.add_argument("--env-count", type=positive_int, default=6, help="Course3D agents")
    parser.add_argument(
        "--interleaved", action="store_true", help="alternate raw and Swarm per control period, CPU time"
    )
    args = parser.parse_args()
    if args.seconds < 0.2:
        parser.error(f"argument --seconds: expected at least 0.2 (halved above 20 UAVs), got {args.seconds:g}")
    for n in args.counts:
        scn = scenario(n)
        secs = args.seconds if n <= 20 else args.seconds / 2
        if args.interleaved:
            raw, swarm, alive = time_interleaved(scn, secs)
        else:
            raw = time_raw(scn, secs)
            swarm, alive = time_swarm(scn, secs)
        clock = "cpu" if args.interleaved else "wall"
        emit({
            "uavs": n, "obstacles": len(scn.obstacles), "sim_seconds": secs, "interleaved": args.interleaved,
            f"raw_jsbsim_{clock}_per_sim_s": round(raw, 5), f"swarm_{clock}_per_sim_s": round(swarm, 5),
            "ratio_swarm_over_raw": round(swarm / raw, 3), "swarm_real_time_factor": round(1.0 / swarm, 2),
            "raw_real_time_factor": round(1.0 / raw, 2), "uavs_alive_at_end": alive,
        })
    if args.env_steps > 0:
        rate = time_course3d(args.env_count, args.env_steps)
        emit({"env": "course3d", "agents": args.env_count, "steps": args.env_steps,
              "agent_steps_per_s": round(rate, 1)})


if __name__ == "__main__":
    main()
