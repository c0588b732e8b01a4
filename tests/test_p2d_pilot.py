"""The scripted P2D pilot: it follows the shortest path, keeps off the other UAVs, and uses the speed action."""

from __future__ import annotations

import numpy as np
import pytest

from flightsim.envs.p2d import P2DParallelEnv, rollout
from flightsim.envs.p2d_pilot import P2DPilot
from flightsim.metrics import run_metrics
from flightsim.scenario import Scenario, parse_scenario


def open_map(starts: list[tuple[float, float, float]], goals: list[tuple[float, float]], rows: list[str]) -> Scenario:
    return parse_scenario(
        {
            "name": "open",
            "origin": {"lat_deg": 0.0, "lon_deg": 0.0},
            "world": {
                "dimension": 2,
                "north_m": [0.0, float(len(rows))],
                "east_m": [0.0, float(len(rows[0]))],
                "grid": {"cell_m": 1.0, "rows": rows},
            },
            "fleet": {
                "count": len(starts),
                "airspeed_m_s": 0.5,
                "min_separation_m": 1.0,
                "starts": [{"pos_ned_m": [n, e], "heading_deg": h} for n, e, h in starts],
            },
            "course": {"goals": [{"pos_ned_m": [n, e], "radius_m": 1.0} for n, e in goals]},
            "timing": {"physics_hz": 10.0, "control_hz": 1.0, "episode_limit_s": 200.0},
        }
    )


def test_pilot_flies_around_a_wall_along_the_shortest_path() -> None:
    rows = ["." * 20] * 20
    rows = [r if not 5 <= k <= 14 else r[:9] + "##" + r[11:] for k, r in enumerate(rows)]  # a wall, east 9..11
    scn = open_map([(10.5, 3.5, 90.0)], [(10.5, 16.5)], rows)
    env = P2DParallelEnv(scn, start_jitter_m=0.0, heading_jitter_deg=0.0)
    trajs, _ = rollout(env, P2DPilot(env), seed=0)
    u = run_metrics(trajs).uavs[0]
    assert u.outcome == "done" and u.path_over_reference is not None and u.path_over_reference < 1.15
    assert env.map.reference_path(0)[1] > 14.0  # the way round, not the 13 m straight through


def test_pilot_avoids_a_head_on_uav_and_slows_or_turns() -> None:
    rows = ["." * 24] * 15
    scn = open_map([(7.5, 2.5, 90.0), (7.5, 21.5, -90.0)], [(7.5, 21.5), (7.5, 2.5)], rows)
    env = P2DParallelEnv(scn, start_jitter_m=0.0, heading_jitter_deg=0.0)
    trajs, _ = rollout(env, P2DPilot(env), seed=0)
    assert [t.outcome for t in trajs] == ["done", "done"]
    n = min(len(t.pos_m) for t in trajs)
    gap = np.linalg.norm(trajs[0].pos_m[:n] - trajs[1].pos_m[:n], axis=1)
    assert gap.min() > env.params.safe_dist_uav_m
    # without the avoidance they would meet nose to nose on the line north = 7.5 m: they left it
    off = [float(np.abs(t.pos_m[:, 0] - 7.5).max()) for t in trajs]
    assert max(off) > 0.5 * env.params.safe_dist_uav_m


def test_pilot_flies_the_heading_only_form_too() -> None:
    rows = ["." * 12] * 12
    env = P2DParallelEnv(open_map([(2.5, 2.5, 45.0)], [(9.5, 9.5)], rows), speed_action=False)
    pilot = P2DPilot(env)
    obs, _ = env.reset(seed=0)
    assert pilot(obs)["uav_0"].shape == (1,)
    trajs, _ = rollout(env, pilot, seed=0)
    assert trajs[0].outcome == "done" and run_metrics(trajs).uavs[0].av_m_s == pytest.approx(0.5)
    with pytest.raises(ValueError, match="continuous"):
        P2DPilot(P2DParallelEnv(open_map([(2.5, 2.5, 45.0)], [(9.5, 9.5)], rows), discrete=True))
