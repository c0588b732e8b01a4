"""The scripted Course3D baseline (flightsim.avoidance.AvoidancePilot) on constructed observations and one flight."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightsim.avoidance import AvoidanceConfig, AvoidancePilot
from flightsim.envs.course3d import OUTCOME_NAMES, Course3DCore
from flightsim.policy_io import build_observations, ray_directions_body
from flightsim.scenario import parse_scenario

DIRS = ray_directions_body()  # level plane rays 0-4, up 5-9, down 10-14, each left (-70) to right (+70)
RANGE = 250.0


def observe(
    checkpoint_ned_m: tuple[float, float, float] = (400.0, 0.0, 0.0),
    ray_m: dict[int, float] | None = None,
    euler_deg: tuple[float, float, float] = (0.0, 0.0, 0.0),
    pos_ned_m: tuple[float, float, float] = (0.0, 0.0, -100.0),
    track_deg: float | None = None,
) -> np.ndarray:
    """One (54,) observation of a UAV at pos flying 23 m/s along track_deg (default its yaw); rays free
    except those in ray_m (index -> m)."""
    d = np.full(15, RANGE)
    for k, v in (ray_m or {}).items():
        d[k] = v
    e = np.radians(euler_deg)
    track = e[2] if track_deg is None else math.radians(track_deg)
    vel = 23.0 * np.array([math.cos(track), math.sin(track), 0.0])
    cp = np.asarray(pos_ned_m) + np.asarray(checkpoint_ned_m)
    return build_observations(vel, np.asarray(pos_ned_m), e, cp, d[:, None] * DIRS)


def test_flies_straight_at_a_clear_checkpoint_and_turns_towards_one_on_the_right() -> None:
    pilot = AvoidancePilot()
    ahead = pilot(observe())
    assert ahead[0] == 0.0 and abs(ahead[1]) < 0.05
    right = AvoidancePilot()(observe((300.0, 200.0, 0.0)))  # 34 deg right
    left = AvoidancePilot()(observe((300.0, -200.0, 0.0)))
    assert 0.4 <= right[0] <= 1.0 and left[0] == -right[0]


def test_turns_away_from_a_wall_straight_ahead_to_its_open_side() -> None:
    # a wall 80 m ahead seen by the level centre ray and the one 35 deg left: turn right, hard
    wall = {2: 80.0, 1: 95.0}
    a = AvoidancePilot()(observe(ray_m=wall))
    assert a[0] >= 0.6
    mirrored = AvoidancePilot()(observe(ray_m={2: 80.0, 3: 95.0}))
    assert mirrored[0] <= -0.6
    # the same wall 240 m ahead (past the lookahead) changes nothing
    far = AvoidancePilot()(observe(ray_m={2: 240.0, 1: 240.0}))
    assert far[0] == 0.0


def test_climbs_to_a_checkpoint_above_and_away_from_a_floor_close_below() -> None:
    up = AvoidancePilot()(observe((300.0, 0.0, -40.0)))
    down = AvoidancePilot()(observe((300.0, 0.0, 40.0)))
    assert up[1] > 0.2 and down[1] < -0.2
    # a down ray hitting 30 m out: a floor 15 m below -- climb even though the checkpoint is below
    floor = AvoidancePilot()(observe((300.0, 0.0, 40.0), ray_m={12: 30.0}))
    assert floor[1] > 0.2


def test_reads_roll_and_pitch_from_the_rays() -> None:
    obs = observe(euler_deg=(30.0, 5.0, 0.0))
    roll, pitch = AvoidancePilot().roll_pitch_rad(obs[None].astype(float))
    assert math.degrees(roll[0]) == pytest.approx(30.0, abs=0.05)
    assert math.degrees(pitch[0]) == pytest.approx(5.0, abs=0.05)


def test_remembers_an_obstacle_that_fell_between_the_rays() -> None:
    # step 1: a tower 100 m straight ahead, near the line to the checkpoint 400 m away (3 deg right)
    first = observe((400.0, 20.0, 0.0), ray_m={2: 100.0})
    # step 2, 0.1 s on: the UAV has turned 10 deg right and the tower is between two rays
    turned = observe((400.0 - 2.3, 20.0, 0.0), euler_deg=(0.0, 0.0, 10.0), pos_ned_m=(2.3, 0.0, -100.0))
    pilot = AvoidancePilot()
    assert pilot(first)[0] > 0.0
    with_memory = pilot(turned)[0]
    fresh = AvoidancePilot()(turned)[0]
    assert fresh < 0.0  # without the memory it turns back into the tower
    assert with_memory >= 0.0
    pilot.reset()
    assert pilot(turned)[0] == fresh
    assert pilot.fork()(turned)[0] == fresh  # a fork starts with an empty memory


def test_remembers_a_hit_seen_in_one_decision_between_two_snapshots() -> None:
    # a balloon shows in the second decision only (memory_every = 5: not a snapshot decision), then
    # falls between the rays; the UAV must still steer off the line it lies on
    clear = observe((400.0, 0.0, 0.0))
    seen = observe((400.0 - 2.3, 0.0, 0.0), ray_m={2: 90.0}, pos_ned_m=(2.3, 0.0, -100.0))
    gone = observe((400.0 - 4.6, 0.0, 0.0), pos_ned_m=(4.6, 0.0, -100.0))
    pilot = AvoidancePilot()
    assert pilot(clear)[0] == 0.0
    assert pilot(seen)[0] != 0.0
    assert pilot(gone)[0] != 0.0  # still detouring: the hit of decision 2 is remembered
    assert AvoidancePilot()(gone)[0] == 0.0


def test_headings_are_taken_about_the_ground_track() -> None:
    # the nose swung 10 deg right of the track (a yaw transient); the checkpoint lies on the track:
    # no turn about the track, where a pilot taking headings about the nose turns 10 deg left
    obs = observe((400.0, 0.0, 0.0), euler_deg=(0.0, 0.0, 10.0), track_deg=0.0)
    about_track = AvoidancePilot()(obs)[0]
    about_nose = AvoidancePilot(AvoidanceConfig(track_frame=False))(obs)[0]
    assert about_track == 0.0
    assert about_nose <= -0.2  # 5-10 deg left, back onto the nose's line to the checkpoint


def test_a_hit_above_counts_as_in_the_way_within_the_window_above() -> None:
    # the up plane's centre ray (30 deg up) hits 115 m out: a point 100 m ahead and 57 m up, the side
    # of a tower (or a balloon); the window above is 22 m + above_window_slope per metre ahead
    obs = observe((400.0, 0.0, 0.0), ray_m={7: 115.0})[None].astype(float)
    _, in_way = AvoidancePilot(AvoidanceConfig(above_window_slope=0.1)).obstacle_points(obs)
    assert not in_way[0, 7]  # 57 > 22 + 10
    _, in_way = AvoidancePilot(AvoidanceConfig(above_window_slope=0.5)).obstacle_points(obs)
    assert in_way[0, 7]  # 57 <= 22 + 50
    # below, the narrow window stays (the down rays see the ground)
    _, in_way = AvoidancePilot(AvoidanceConfig(above_window_slope=0.5)).obstacle_points(
        observe((400.0, 0.0, 0.0), ray_m={12: 115.0})[None].astype(float))  # fmt: skip
    assert not in_way[0, 12]


def test_the_scan_swings_the_heading_in_free_flight_only() -> None:
    cfg = AvoidanceConfig(scan_amplitude_deg=20.0, scan_period_s=4.0)
    pilot = AvoidancePilot(cfg)
    clear = observe((400.0, 0.0, 0.0))
    yaw = np.array([pilot(clear)[0] for _ in range(40)])  # one period at 10 Hz
    # yaw_cmd = swing / full_yaw_deg: +-20 / 25 over the period, a sine from 0
    assert yaw[0] == pytest.approx(0.0, abs=1e-6)
    assert yaw.max() == pytest.approx(0.8, abs=0.01) and yaw.min() == pytest.approx(-0.8, abs=0.01)
    assert int(np.argmax(yaw)) == 10 and int(np.argmin(yaw)) == 30  # a quarter and three quarters in
    # each UAV swings at its own phase; a fork for UAV k (the policy autopilot's, one vehicle a call)
    # swings as row k of one batched pilot
    batched, forks = AvoidancePilot(cfg), [AvoidancePilot(cfg).fork(k) for k in range(3)]
    three = np.stack([clear] * 3)
    for _ in range(7):
        rows = batched(three)[:, 0]
        assert len(set(np.round(rows, 6))) == 3  # phases 2.4 rad apart: three different swings
        np.testing.assert_allclose(rows, [f(clear)[0] for f in forks], atol=1e-6)
    # with a wall ahead the pilot avoids it and does not swing: the command is the detour's, unmodulated
    wall = observe(ray_m={2: 80.0, 1: 95.0})
    scanning, plain = AvoidancePilot(cfg), AvoidancePilot()
    for _ in range(12):
        assert scanning(wall)[0] == plain(wall)[0]


def test_spec_and_bad_input() -> None:
    core = Course3DCore(count=1)
    pilot = AvoidancePilot.for_scenario(core.scenario)
    spec = core.spec
    assert (pilot.spec["obs_dim"], pilot.spec["act_dim"], pilot.spec["discrete"]) == (spec.obs_dim, 2, False)
    assert tuple(pilot.spec["obs_names"]) == spec.obs_names
    assert pilot.config.observation == core.preset.observation
    with pytest.raises(ValueError, match="expected observations of 54 values"):
        pilot(np.zeros((2, 50)))
    with pytest.raises(ValueError, match="clearance_m must be > 0"):
        AvoidanceConfig(clearance_m=0.0)


def test_flies_around_a_tower_that_the_blind_guidance_hits() -> None:
    from autopilot.policy_pilot import GuidancePolicy

    scn = parse_scenario(
        {
            "name": "tower",
            "origin": {"lat_deg": 47.4, "lon_deg": 8.5, "alt_m": 400.0},
            "world": {"north_m": [-500.0, 1500.0], "east_m": [-600.0, 600.0], "ceiling_m": 400.0},
            "obstacles": [{"shape": "cylinder", "center_ned_m": [500.0, 3.0, -125.0], "radius_m": 12.0,
                           "height_m": 250.0}],  # fmt: skip
            "fleet": {"count": 1, "starts": [{"pos_ned_m": [0.0, 0.0, -100.0], "heading_deg": 0.0}]},
            "course": {"goal": {"pos_ned_m": [1000.0, 0.0, -100.0], "radius_m": 30.0}},
        }
    )
    outcomes = {}
    for name, policy in (("avoidance", AvoidancePilot.for_scenario(scn)), ("blind", GuidancePolicy())):
        core = Course3DCore(scn, seed=0, episode_limit_s=80.0)
        obs = core.reset(0)
        closest = np.inf
        while not core.done:
            obs, *_ = core.step(policy(obs))
            closest = min(closest, float(np.hypot(*(core.last_step.truth.pos_ned_m[0, :2] - [500.0, 3.0]))))
        outcomes[name] = (OUTCOME_NAMES[int(core.outcome[0])], closest)
    assert outcomes["blind"][0] == "collision"
    assert outcomes["avoidance"][0] == "goal" and outcomes["avoidance"][1] > 12.0 + 4.0  # measured 7 m clear


def test_traffic_is_given_in_each_uavs_heading_frame() -> None:
    from flightsim.policy_io import traffic_in_heading_frame

    # a UAV heading east (yaw 90 deg), banked and pitched (the heading frame ignores both); an aircraft
    # 100 m east of it and 10 m above flying west at 20 m/s: 100 m ahead, 10 m up, coming at it
    own_pos = np.array([[10.0, 20.0, -100.0]])
    own_euler = np.radians([[20.0, 5.0, 90.0]])
    tr = traffic_in_heading_frame(own_pos, own_euler, [[[10.0, 120.0, -110.0], [np.nan] * 3]],
                                  [[[0.0, -20.0, 0.0], [np.nan] * 3]])  # fmt: skip
    assert tr.shape == (1, 2, 6)
    np.testing.assert_allclose(tr[0, 0], [100.0, 0.0, -10.0, -20.0, 0.0, 0.0], atol=1e-9)
    assert np.isnan(tr[0, 1]).all()


def test_traffic_penalty_is_the_closest_approach_of_each_candidate() -> None:
    pilot = AvoidancePilot()
    x = np.atleast_2d(observe()).astype(np.float64)  # heading north at 23 m/s
    cand = pilot.candidates_deg
    # head-on, 100 m ahead at 20 m/s: straight on they meet (d = 0) after 100 / 43 s
    head_on = np.array([[[100.0, 0.0, 0.0, -20.0, 0.0, 0.0]]])
    pen = pilot.traffic_penalty(x, head_on)[0]
    t = 100.0 / 43.0
    assert pen[cand == 0.0][0] == pytest.approx(math.sqrt(1.0 - t / 8.0))
    # turning 90 deg right: closest approach |(100, 0) + (-20, -23) t*| with t* = 2000 / 929
    ts = 2000.0 / (20.0**2 + 23.0**2)
    d = math.hypot(100.0 - 20.0 * ts, -23.0 * ts)
    assert d > 25.0 and pen[cand == 90.0][0] == 0.0
    # the same aircraft 10 m above, an empty row, or one flying away: no conflict
    above = head_on.copy()
    above[0, 0, 2] = -10.0
    away = np.array([[[100.0, 0.0, 0.0, 30.0, 0.0, 0.0]]])
    empty = np.full((1, 1, 6), np.nan)
    for tr in (above, away, empty):
        assert not pilot.traffic_penalty(x, tr).any()


def test_traffic_seen_turning_is_predicted_along_its_turn() -> None:
    pilot = AvoidancePilot()
    x = np.atleast_2d(observe()).astype(np.float64)  # heading north at 23 m/s
    cand = pilot.candidates_deg
    straight_on = int(np.argmin(np.abs(cand))), int(np.argmin(np.abs(cand - 30.0)))
    # 30 m ahead and 30 m right, flying north at 20 m/s: straight on it never comes within 25 m, but
    # turning left at 0.3 rad/s it crosses the UAV's line ahead; passing behind it (30 deg right) is clear
    tr = np.array([[[30.0, 30.0, 0.0, 20.0, 0.0, 0.0]]])
    assert pilot.traffic_penalty(x, tr)[0, straight_on[0]] == 0.0
    turning = pilot.traffic_penalty(x, tr, np.array([[-0.3]]))[0]
    assert turning[straight_on[0]] > 0.3 and turning[straight_on[1]] == 0.0
    # the turn rate is read from two decisions: its velocity turned 0.03 rad left in 0.1 s
    pilot(x, traffic=tr)
    turned = tr.copy()
    turned[0, 0, 3:5] = 20.0 * np.array([math.cos(-0.03), math.sin(-0.03)])
    rate = pilot._traffic_turn_rates(x, turned)
    assert rate is not None and rate[0, 0] == pytest.approx(-0.3, abs=1e-6)


def test_turns_off_the_line_of_an_aircraft_coming_head_on() -> None:
    straight = AvoidancePilot()(observe())
    head_on = AvoidancePilot()(observe(), traffic=[[[150.0, 0.0, 0.0, -23.0, 0.0, 0.0]]])
    assert straight[0] == 0.0 and abs(head_on[0]) >= 0.2
    # the same aircraft passing 60 m to the side changes nothing
    beside = AvoidancePilot()(observe(), traffic=[[[150.0, 60.0, 0.0, -23.0, 0.0, 0.0]]])
    assert beside[0] == 0.0
