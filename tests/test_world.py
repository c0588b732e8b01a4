"""The collision world (real python-fcl): contacts with the UAVs' real size and orientation,
continuous (swept) checks against tunnelling, clearance and separation against hand-computed answers.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

import fcl
import numpy as np
import pytest

import flightsim.scenario as scenario_mod
from flightsim.geometry import rotation_ned_from_body
from flightsim.scenario import ResolvedObstacle, parse_scenario, start_poses, to3
from flightsim.world import AirframeShape, Contact, World, box_box_gap

ROOT = Path(__file__).resolve().parents[1]
AF = AirframeShape()
HX, HY, HZ = 0.85, 1.45, 0.175  # Aerosonde half extents: length, span, height
I3 = np.eye(3)
LEVEL = rotation_ned_from_body(0.0, 0.0, 0.0)
BANKED = rotation_ned_from_body(np.radians(90.0), 0.0, 0.0)  # wings vertical
EAST = rotation_ned_from_body(0.0, 0.0, np.radians(90.0))  # nose east, wings along north


def box(center: Any, size: Any, rot: np.ndarray = I3) -> ResolvedObstacle:
    return ResolvedObstacle("box", np.asarray(center, float), rot, size_m=np.asarray(size, float))


def sphere(center: Any, radius: float) -> ResolvedObstacle:
    return ResolvedObstacle("sphere", np.asarray(center, float), I3, radius_m=radius)


def cylinder(center: Any, radius: float, height: float, rot: np.ndarray = I3) -> ResolvedObstacle:
    return ResolvedObstacle("cylinder", np.asarray(center, float), rot, radius_m=radius, height_m=height)


def one(pos: Any, rot: np.ndarray = LEVEL) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(pos, float).reshape(1, 3), rot.reshape(1, 3, 3)


def kinds(contacts: list[Contact]) -> list[tuple[str, int, int]]:
    return [(c.kind, c.uav, c.other) for c in contacts]


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


# --- independent references ------------------------------------------------------------------------


def sat_margin(ca: np.ndarray, ra: np.ndarray, ha: np.ndarray, cb: np.ndarray, rb: np.ndarray, hb: np.ndarray) -> float:
    """Separating-axis test for two oriented boxes: > 0 separated (largest normalised gap), <= 0 overlap."""
    axes = [ra[:, i] for i in range(3)] + [rb[:, i] for i in range(3)]
    axes += [np.cross(ra[:, i], rb[:, j]) for i in range(3) for j in range(3)]
    t = cb - ca
    best = -np.inf
    for axis in axes:
        norm = np.linalg.norm(axis)
        if norm < 1e-9:
            continue
        u = axis / norm
        reach = np.sum(ha * np.abs(ra.T @ u)) + np.sum(hb * np.abs(rb.T @ u))
        best = max(best, abs(t @ u) - reach)
    return float(best)


def box_point_distance(c: np.ndarray, r: np.ndarray, h: np.ndarray, p: np.ndarray) -> float:
    """Euclidean distance from a point to an oriented box (0 inside): clamp in the box frame."""
    q = r.T @ (p - c)
    return float(np.linalg.norm(q - np.clip(q, -h, h)))


# --- construction ----------------------------------------------------------------------------------


def _course3d(monkeypatch: pytest.MonkeyPatch) -> scenario_mod.Scenario:
    monkeypatch.setattr(scenario_mod, "aircraft_model_names", lambda: ("aerosonde_uav",))
    return parse_scenario(tomllib.loads((ROOT / "scenarios" / "course3d.toml").read_text()))


def test_airframe_defaults_are_the_aerosonde() -> None:
    assert (AF.span_m, AF.length_m, AF.height_m) == (2.90, 1.7, 0.35)
    np.testing.assert_allclose(AF.half_extents_body_m, [HX, HY, HZ])
    np.testing.assert_allclose(AF.nose_ned_m(np.array([[1.0, 2.0, -3.0]]), EAST[None]), [[1.0, 2.85, -3.0]])
    with pytest.raises(ValueError):
        AirframeShape(span_m=0.0)


def test_from_scenario_builds_course3d(monkeypatch: pytest.MonkeyPatch) -> None:
    scn = _course3d(monkeypatch)
    world = World.from_scenario(scn)
    assert len(world.obstacles) == len(scn.obstacles) == 21
    assert world.obstacle_manager.size() == 21
    assert world.ground_alt_m == 0.0 and world.ground_down_m == 0.0
    starts = np.array([to3(p.pos_ned_m) for p in start_poses(scn)])
    rots = np.array([rotation_ned_from_body(0.0, 0.0, np.radians(p.heading_deg)) for p in start_poses(scn)])
    assert world.check(starts, rots) == []
    assert np.all(world.clearance(starts, rots) > 20.0)
    # inside the first tower, and clipping the corner of the rotated building (obstacles[1], yaw 21 deg)
    tower = scn.obstacles[0]
    b = world.obstacles[1]
    assert b.size_m is not None
    corner = b.center_ned_m + b.rot_ned_body @ (0.5 * b.size_m * np.array([1.0, 1.0, -1.0]))
    pos = np.array([[tower.center_ned_m[0] + 11.0, tower.center_ned_m[1], -100.0], corner + [0.0, 0.0, 0.1]])
    assert kinds(world.check(pos, np.stack([LEVEL, LEVEL]))) == [("obstacle", 0, 0), ("obstacle", 1, 1)]


def test_from_scenario_2d_map(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(scenario_mod, "aircraft_model_names", lambda: ("aerosonde_uav",))
    rows = ["." * 10] * 4 + ["....#....."] + ["." * 10] * 5
    scn = parse_scenario(
        {
            "name": "map2d",
            "origin": {"lat_deg": 47.0, "lon_deg": 8.0},
            "world": {
                "dimension": 2,
                "north_m": [0.0, 100.0],
                "east_m": [0.0, 100.0],
                "grid": {"cell_m": 10.0, "rows": rows},
            },
            "obstacles": [{"shape": "cylinder", "center_ned_m": [50.0, 20.0], "radius_m": 5.0}],
            "fleet": {"count": 1, "aircraft": "aerosonde_uav", "starts": [{"pos_ned_m": [5.0, 5.0]}]},
            "course": {"goal": {"pos_ned_m": [95.0, 95.0], "radius_m": 5.0}},
        }
    )
    world = World.from_scenario(scn)
    assert world.ground_alt_m is None and world.ground_object is None
    assert len(world.obstacles) == 2  # the cylinder, then the grid cell (centre north 55, east 45)
    pos = np.array([[5.0, 5.0, 0.0], [50.0, 20.0 + 5.0 + HY - 0.01, 0.0], [55.0, 45.0 + 5.0 + HY + 0.01, 0.0]])
    world_contacts = world.check(pos, np.stack([LEVEL] * 3))
    assert kinds(world_contacts) == [("obstacle", 1, 0)]
    np.testing.assert_allclose(world.clearance(pos[2:], LEVEL[None]), [0.01], atol=1e-6)


# --- discrete contacts with the real size and orientation -------------------------------------------


@pytest.mark.parametrize("gap_m", [0.01, -0.01])
def test_box_obstacle_nose_gap(gap_m: float) -> None:
    world = World([box([10.0, 0.0, -50.0], [2.0, 2.0, 2.0])], ground_alt_m=0.0)
    pos, rot = one([9.0 - HX - gap_m, 0.0, -50.0])
    contacts = world.check(pos, rot)
    if gap_m > 0:
        assert contacts == []
    else:
        assert kinds(contacts) == [("obstacle", 0, 0)]
        c = contacts[0]
        assert c.depth_m == pytest.approx(0.01, abs=1e-9)
        assert not c.swept and c.time_frac == 1.0
        assert 9.0 <= c.point_ned_m[0] <= 9.01  # inside the overlap slab (face 9.0, nose 9.01)


def test_banked_uav_is_taller_than_wide() -> None:
    beside = box([0.0, 1.5, -50.0], [2.0, 1.0, 1.0])  # near face at east = 1.0 (< half span 1.45)
    below = box([0.0, 0.0, -50.0 + 1.0 + 0.5], [1.0, 1.0, 1.0])  # top face 1 m below the UAV centre
    world = World([beside, below], ground_alt_m=None)
    pos, _ = one([0.0, 0.0, -50.0])
    assert kinds(world.check(pos, LEVEL[None])) == [("obstacle", 0, 0)]
    assert kinds(world.check(pos, BANKED[None])) == [("obstacle", 0, 1)]
    # yawed 90 degrees the wings point north and south: neither box is touched
    assert world.check(pos, EAST[None]) == []


@pytest.mark.parametrize("gap_m", [0.01, -0.01])
def test_sphere_and_cylinder_gaps(gap_m: float) -> None:
    world = World(
        [
            sphere([10.0, 0.0, -50.0], 5.0),  # ahead of UAV 0's nose
            cylinder([100.0, 10.0, -50.0], 3.0, 100.0),  # vertical tower right of UAV 1's wing tip
            # a horizontal pipe along east (axis = local z rolled 90 deg) above UAV 2
            cylinder([200.0, 0.0, -60.0], 2.0, 50.0, rotation_ned_from_body(np.radians(90.0), 0.0, 0.0)),
        ],
        ground_alt_m=0.0,
    )
    pos = np.array(
        [
            [5.0 - HX - gap_m, 0.0, -50.0],
            [100.0, 10.0 - 3.0 - HY - gap_m, -50.0],
            [200.0, 0.0, -60.0 + 2.0 + HZ + gap_m],
        ]
    )
    contacts = world.check(pos, np.stack([LEVEL] * 3))
    if gap_m > 0:
        assert contacts == []
    else:
        assert kinds(contacts) == [("obstacle", 0, 0), ("obstacle", 1, 1), ("obstacle", 2, 2)]
        for c in contacts:
            assert c.depth_m == pytest.approx(0.01, abs=1e-6)


def test_random_box_and_sphere_contacts_match_independent_tests() -> None:
    rng = np.random.default_rng(3)
    n = 300
    grid = np.array([[100.0 * (i % 20), 100.0 * (i // 20), -200.0] for i in range(n)])
    rot = np.array([random_rotation(rng) for _ in range(n)])
    obstacles, expected = [], set()
    h_uav = AF.half_extents_body_m
    for i in range(n):
        c = grid[i] + rng.uniform(-4.0, 4.0, 3)
        if i % 2 == 0:
            ob = box(c, rng.uniform(0.2, 6.0, 3), random_rotation(rng))
            assert ob.size_m is not None
            margin = sat_margin(grid[i], rot[i], h_uav, c, ob.rot_ned_body, 0.5 * ob.size_m)
        else:
            ob = sphere(c, rng.uniform(0.2, 5.0))
            margin = box_point_distance(grid[i], rot[i], h_uav, c) - ob.radius_m
        if abs(margin) < 1e-4:
            ob = sphere(grid[i] + [50.0, 0.0, 0.0], 1.0)  # too close to call: replace by a clear miss
            margin = 1.0
        obstacles.append(ob)
        if margin <= 0:
            expected.add(i)
    world = World(obstacles, ground_alt_m=None)
    found = world.check(grid, rot)
    assert all(c.kind == "obstacle" and c.uav == c.other for c in found)
    assert {c.uav for c in found} == expected
    assert 0.2 * n < len(expected) < 0.8 * n


def test_uav_uav_contact_and_gap() -> None:
    world = World([], ground_alt_m=0.0)
    # wing tip to wing tip, then a banked UAV above a level one
    for rots, offset, gap_axis in (((LEVEL, LEVEL), 2 * HY, 1), ((LEVEL, BANKED), HZ + HY, 2)):
        for gap_m in (0.01, -0.01):
            pos = np.array([[0.0, 0.0, -50.0], [0.0, 0.0, -50.0]])
            pos[1, gap_axis] -= offset + gap_m  # UAV 1 to the left or above
            contacts = world.check(pos, np.stack(rots))
            if gap_m > 0:
                assert contacts == []
            else:
                assert kinds(contacts) == [("uav", 0, 1), ("uav", 1, 0)]
                assert contacts[0].depth_m == pytest.approx(0.01, abs=1e-9)
                np.testing.assert_array_equal(contacts[0].point_ned_m, contacts[1].point_ned_m)


def test_ground_contact_with_orientation() -> None:
    world = World([], ground_alt_m=20.0)  # the plane is at down = -20
    cases = [(LEVEL, HZ), (BANKED, HY), (rotation_ned_from_body(0.0, np.radians(90.0), 0.0), HX)]
    for rot, half in cases:
        for gap_m in (0.01, -0.01):
            pos, r = one([3.0, 4.0, -20.0 - half - gap_m], rot)
            contacts = world.check(pos, r)
            if gap_m > 0:
                assert contacts == []
            else:
                assert kinds(contacts) == [("ground", 0, -1)]
                assert contacts[0].depth_m == pytest.approx(0.01, abs=1e-9)
                np.testing.assert_allclose(contacts[0].point_ned_m, [3.0, 4.0, -20.0], atol=1e-9)
    # random poses: the closed form agrees with FCL's halfspace
    rng = np.random.default_rng(8)
    assert world.ground_object is not None
    probe = fcl.CollisionObject(fcl.Box(*AF.size_body_m), fcl.Transform())
    agree = 0
    for _ in range(300):
        rot = random_rotation(rng)
        pos = np.array([0.0, 0.0, -20.0 + rng.uniform(-2.0, 2.0)])
        probe.setTransform(fcl.Transform(rot, pos))
        fcl_hit = fcl.collide(probe, world.ground_object, fcl.CollisionRequest(), fcl.CollisionResult()) > 0
        low = pos[2] + np.abs(rot[2]) @ AF.half_extents_body_m
        if abs(low + 20.0) < 1e-6:
            continue
        assert (len(world.check(pos[None], rot[None])) == 1) == fcl_hit
        agree += 1
    assert agree > 250


def test_no_ground_no_obstacles_no_contacts() -> None:
    world = World([], ground_alt_m=None)
    pos = np.array([[0.0, 0.0, 1000.0], [0.0, 100.0, 0.0]])
    assert world.check(pos, np.stack([LEVEL, LEVEL]), pos - 5.0) == []
    np.testing.assert_array_equal(world.clearance(pos), np.inf)
    assert world.check(np.zeros((0, 3)), np.zeros((0, 3, 3))) == []


# --- no tunnelling ---------------------------------------------------------------------------------


def _fly(
    world: World, x0: float, x1: float, speed_m_s: float, rate_hz: float, swept: bool
) -> list[tuple[int, Contact]]:
    """Fly north along x at 50 m altitude; (step, contact) for every contact found."""
    n = int(round((x1 - x0) / speed_m_s * rate_hz))
    xs = x0 + np.arange(n + 1) * speed_m_s / rate_hz
    out = []
    for k in range(1, n + 1):
        pos, rot = one([xs[k], 0.0, -50.0])
        prev = np.array([[xs[k - 1], 0.0, -50.0]]) if swept else None
        out += [(k, c) for c in world.check(pos, rot, prev)]
    return out


def test_thin_wall_is_caught_at_120_hz_and_at_10_hz() -> None:
    world = World([box([0.0, 0.0, -50.0], [0.1, 50.0, 50.0])], ground_alt_m=0.0)
    # 10 Hz at 40 m/s: 4 m steps from -22 m put the UAV at -2 m and +2 m either side of the wall
    assert _fly(world, -22.0, 22.0, 40.0, 10.0, swept=False) == []  # a discrete check tunnels
    hits = _fly(world, -22.0, 22.0, 40.0, 10.0, swept=True)
    assert [(k, c.kind, c.other, c.swept) for k, c in hits] == [(6, "obstacle", 0, True)]  # -2 m to +2 m
    c = hits[0][1]
    # the nose (x + 0.85) touches the wall's near face (-0.05) after 1.1 m of the 4 m step
    assert c.time_frac == pytest.approx(1.1 / 4.0, abs=1e-6)
    assert c.point_ned_m[0] == pytest.approx(-0.05, abs=1e-6)
    assert c.depth_m == 0.0
    # 120 Hz: caught on the step during which the nose reaches the wall, every step after while touching
    hits = _fly(world, -10.0, 10.0, 40.0, 120.0, swept=True)
    steps = sorted({k for k, _ in hits})
    xs = -10.0 + np.arange(601) * 40.0 / 120.0
    first = int(np.nonzero(xs + HX >= -0.05)[0][0])
    last = int(np.nonzero(xs - HX <= 0.05)[0][-1]) + 1  # the step leaving the wall still swept it
    assert steps == list(range(first, last + 1))


def test_swept_contact_time_matches_analytic_for_random_orientations() -> None:
    rng = np.random.default_rng(21)
    w = 0.1
    world = World([box([0.0, 0.0, -100.0], [w, 400.0, 400.0])], ground_alt_m=None)
    for _ in range(25):
        rot = random_rotation(rng)
        reach = float(np.abs(rot[0]) @ AF.half_extents_body_m)  # the box's half extent along north
        a, b = rng.uniform(0.05, 1.0, 2)
        lateral = rng.uniform(-1.0, 1.0, 2)
        prev = np.array([-(0.5 * w + reach + a), 0.0, -100.0])
        step = np.array([2 * reach + w + a + b, lateral[0], lateral[1]])
        pos = prev + step
        assert world.check(pos[None], rot[None]) == []
        assert world.check(prev[None], rot[None]) == []
        contacts = world.check(pos[None], rot[None], prev[None])
        assert kinds(contacts) == [("obstacle", 0, 0)]
        assert contacts[0].swept
        assert contacts[0].time_frac * step[0] == pytest.approx(a, abs=1e-5)
        assert contacts[0].point_ned_m[0] == pytest.approx(-0.5 * w, abs=1e-5)


@pytest.mark.parametrize("gap_m", [0.01, -0.01])
def test_swept_hull_is_exact_not_a_bounding_box(gap_m: float) -> None:
    # crabbing diagonally (level, nose north, moving north-east): the swept volume is a hexagonal prism
    r = 0.2
    edge_point = np.array([2.85, 0.55, -50.0])  # on the hull edge from (0.85, -1.45) to (4.85, 2.55)
    normal = np.array([1.0, -1.0, 0.0]) / np.sqrt(2.0)
    world = World([sphere(edge_point + (r + gap_m) * normal, r)], ground_alt_m=None)
    prev, rot = one([0.0, 0.0, -50.0])
    pos = prev + [4.0, 4.0, 0.0]
    contacts = world.check(pos, rot, prev)
    if gap_m > 0:
        assert contacts == []  # inside the step's bounding box, outside the swept hull
    else:
        assert kinds(contacts) == [("obstacle", 0, 0)] and contacts[0].swept
        # the trailing right corner (0.85, -1.45) reaches the sphere about halfway along the step
        assert 0.4 < contacts[0].time_frac < 0.6


def test_uavs_cannot_pass_through_each_other() -> None:
    world = World([], ground_alt_m=None)
    rot = np.stack([LEVEL, LEVEL])
    # head-on at 40 m/s each, 10 Hz: 8 m apart, then 8 m apart the other way
    prev = np.array([[-4.0, 0.0, -50.0], [4.0, 0.0, -50.0]])
    pos = np.array([[4.0, 0.0, -50.0], [-4.0, 0.0, -50.0]])
    assert world.check(pos, rot) == []
    contacts = world.check(pos, rot, prev)
    assert kinds(contacts) == [("uav", 0, 1), ("uav", 1, 0)]
    # noses meet when the 8 m gap has shrunk to one length (1.7 m) at 16 m per step
    assert contacts[0].time_frac == pytest.approx((8.0 - 1.7) / 16.0, abs=1e-6)
    np.testing.assert_allclose(contacts[0].point_ned_m[0], 0.0, atol=1e-5)
    # passing wing tip to wing tip: 1 cm clear, then 1 cm overlapping
    for gap_m, n_contacts in ((0.01, 0), (-0.01, 2)):
        off = np.array([0.0, 2 * HY + gap_m, 0.0])
        contacts = world.check(pos + [[0, 0, 0], off], rot, prev + [[0, 0, 0], off])
        assert len(contacts) == n_contacts and all(c.swept for c in contacts)


def test_fleet_size_can_change_between_checks() -> None:
    world = World([sphere([0.0, 0.0, -50.0], 5.0)], ground_alt_m=0.0)
    for n in (1, 4, 2):
        pos = np.array([[0.0, 100.0 * i, -50.0] for i in range(n)])
        assert kinds(world.check(pos, np.stack([LEVEL] * n), pos)) == [("obstacle", 0, 0)]


# --- clearance and separation ----------------------------------------------------------------------


def test_clearance_against_hand_computed_distances() -> None:
    yaw30 = rotation_ned_from_body(0.0, 0.0, np.radians(30.0))
    world = World(
        [
            box([0.0, 0.0, -50.0], [10.0, 20.0, 30.0]),
            box([0.0, 1000.0, -50.0], [10.0, 20.0, 30.0], yaw30),
            sphere([1000.0, 0.0, -50.0], 5.0),
            cylinder([1000.0, 1000.0, -100.0], 3.0, 40.0),
        ],
        ground_alt_m=0.0,
    )
    pts = np.array(
        [
            [20.0, 0.0, -50.0],  # 15 m ahead of the box's face
            [20.0, 30.0, -50.0],  # off its vertical edge: hypot(15, 20)
            [1.0, 2.0, -48.0],  # inside
            [0.0, 1000.0, -50.0] + 12.0 * yaw30[:, 0],  # 12 m along the rotated box's x: 12 - 5
            [1000.0, 0.0, -30.0],  # 20 m below the sphere centre: 15 (the ground is 30 m away)
            [1000.0, 1010.0, -100.0],  # beside the cylinder: 10 - 3
            [1000.0, 1000.0, -126.0],  # above its cap (top at -120): 6
            [1000.0, 1006.0, -124.0],  # off its rim: hypot(3, 4)
            [500.0, 500.0, -3.0],  # only the ground is near
        ]
    )
    np.testing.assert_allclose(world.clearance(pts), [15.0, 25.0, 0.0, 7.0, 15.0, 7.0, 6.0, 5.0, 3.0], atol=1e-6)
    # as airframe boxes: subtract the half extent that faces the obstacle
    rots = np.stack([LEVEL, EAST, LEVEL, LEVEL])
    got = world.clearance(pts[[0, 0, 5, 8]], rots)
    # box-box and box-ground are closed forms; box-cylinder is FCL's GJK (about 1e-5 m)
    np.testing.assert_allclose(got[[0, 1, 3]], [15.0 - HX, 15.0 - HY, 3.0 - HZ], atol=1e-9)
    np.testing.assert_allclose(got[2], 7.0 - HY, atol=2e-5)
    # over the roof (top at -65), faces parallel: FCL's GJK box-box distance says 19.62 here (fcl issue #508)
    roof = np.array([[0.0, 0.0, -80.0]])
    np.testing.assert_allclose(world.clearance(roof, LEVEL[None]), [15.0 - HZ], atol=1e-9)
    np.testing.assert_allclose(world.clearance(roof, BANKED[None]), [15.0 - HY], atol=1e-9)
    side = np.array([[2.0, 20.0, -45.0]])  # beside it: 20 - 10 minus the half extent facing east
    np.testing.assert_allclose(world.clearance(side, np.stack([EAST])), [10.0 - HX], atol=1e-9)
    np.testing.assert_allclose(world.clearance(side, np.stack([LEVEL])), [10.0 - HY], atol=1e-9)
    assert world.clearance(pts[[2]], LEVEL[None])[0] == 0.0


def test_min_separation() -> None:
    world = World([], ground_alt_m=0.0)
    pos = np.array([[0.0, 0.0, -50.0], [0.0, 5.0, -50.0], [0.0, 20.0, -50.0]])
    np.testing.assert_allclose(world.min_separation(pos), [5.0, 5.0, 15.0])
    # identical boxes side by side: FCL's GJK box-box distance gives 2.70 for the 2.1 m gap (fcl issue #508)
    np.testing.assert_allclose(world.min_separation(pos, np.stack([LEVEL] * 3)), [2.1, 2.1, 12.1], atol=1e-9)
    # UAV 1 banked is 0.35 m wide: 5 - 1.45 - 0.175 from either neighbour's wing tip
    got = world.min_separation(pos, np.stack([LEVEL, BANKED, LEVEL]))
    np.testing.assert_allclose(got, [3.375, 3.375, 15.0 - HZ - HY], atol=1e-9)
    np.testing.assert_allclose(world.min_separation(pos[:2] + [[0, 0, 0], [0.3, 0, 0.1]], np.stack([LEVEL] * 2)), 2.1)
    touching = pos.copy()
    touching[1, 1] = 2.0
    assert world.min_separation(touching, np.stack([LEVEL] * 3))[0] == 0.0
    np.testing.assert_array_equal(world.min_separation(pos[:1]), [np.inf])


def test_box_box_gap_closed_form() -> None:
    rng = np.random.default_rng(4)
    h = AF.half_extents_body_m
    checked = 0
    for _ in range(200):
        ra, rb = random_rotation(rng), random_rotation(rng)
        hb = rng.uniform(0.1, 3.0, 3)
        cb = rng.normal(size=3) * 4.0
        a = fcl.CollisionObject(fcl.Box(*(2 * h)), fcl.Transform(ra, np.zeros(3)))
        b = fcl.CollisionObject(fcl.Box(*(2 * hb)), fcl.Transform(rb, cb))
        if fcl.collide(a, b, fcl.CollisionRequest(), fcl.CollisionResult()):
            continue
        gap = float(box_box_gap(np.zeros(3), ra, h, cb, rb, hb))
        # a lower bound (SAT: the gap along any axis) and an upper bound (sampled surface points)
        assert gap >= sat_margin(np.zeros(3), ra, h, cb, rb, hb) - 1e-9
        ua = rng.uniform(-1, 1, (4000, 3)) * h
        ub = rng.uniform(-1, 1, (4000, 3)) * hb
        pa, pb = ua @ ra.T, cb + ub @ rb.T
        assert gap <= np.min([box_point_distance(cb, rb, hb, p) for p in pa[:200]]) + 1e-9
        assert gap <= np.min([box_point_distance(np.zeros(3), ra, h, p) for p in pb[:200]]) + 1e-9
        # generic orientations: FCL's GJK agrees
        assert gap == pytest.approx(fcl.distance(a, b, fcl.DistanceRequest(), fcl.DistanceResult()), abs=1e-6)
        checked += 1
    assert checked > 100
    # vectorised over pairs, and exact for axis-aligned boxes (gap 2 along y, 1 along z: sqrt 5)
    got = box_box_gap(
        np.zeros((2, 3)),
        np.stack([I3, I3]),
        [h, h],
        [[0, 2 * h[1] + 2.0, 0], [0, 2 * h[1] + 2, 2 * h[2] + 1]],
        np.stack([I3, I3]),
        [h, h],
    )
    np.testing.assert_allclose(got, [2.0, np.sqrt(5.0)], atol=1e-12)


def test_stateful_broadphase_agrees_with_a_fresh_world_on_random_walks() -> None:
    """The conservative-advancement margins never hide a contact, whatever the call sequence."""
    from flightsim.geometry import rotation_ned_from_body
    from flightsim.scenario import ResolvedObstacle

    rng = np.random.default_rng(42)
    obs = []
    for _ in range(12):
        c = rng.uniform(-60.0, 60.0, 3)
        if rng.random() < 0.5:
            obs.append(
                ResolvedObstacle(
                    "box", c, rotation_ned_from_body(*rng.uniform(-1, 1, 3)), size_m=rng.uniform(2.0, 15.0, 3)
                )
            )
        else:
            obs.append(ResolvedObstacle("sphere", c, np.eye(3), radius_m=float(rng.uniform(1.0, 8.0))))
    kept = World(obs, ground_alt_m=None)
    n = 5
    pos = rng.uniform(-80.0, 80.0, (n, 3))
    rot = np.repeat(np.eye(3)[None], n, axis=0)
    touched = 0
    for k in range(1500):
        # mostly small steps, sometimes a jump (a reset or a teleport)
        step = rng.normal(0.0, 0.6, (n, 3)) if k % 97 else rng.uniform(-80.0, 80.0, (n, 3)) - pos
        prev, pos = pos, pos + step
        got = {(c.kind, c.uav, c.other) for c in kept.check(pos, rot, prev)}
        want = {(c.kind, c.uav, c.other) for c in World(obs, ground_alt_m=None).check(pos, rot, prev)}
        assert got == want, k
        touched += bool(want)
    assert touched > 20  # the walk really met obstacles and other UAVs


def _contact_tuples(contacts: list[Contact]) -> list[tuple[Any, ...]]:
    return [(c.kind, c.uav, c.other, c.point_ned_m.tobytes(), c.depth_m, c.swept, c.time_frac) for c in contacts]


def test_rotations_may_be_a_function_called_only_when_something_is_near() -> None:
    world = World([box([50.0, 0.0, -100.0], [4.0, 4.0, 4.0])], ground_alt_m=0.0)
    rng = np.random.default_rng(8)
    calls = []

    def lazy(rot: np.ndarray) -> Any:
        def f() -> np.ndarray:
            calls.append(1)
            return rot

        return f

    # far from everything: the rotations are never needed
    pos, rot = np.array([[-300.0, 0.0, -100.0], [-300.0, 40.0, -100.0]]), np.stack([LEVEL, EAST])
    assert world.check(pos, lazy(rot), pos - 0.3) == [] and not calls
    # random poses around the box, the ground and each other: the same contacts either way
    for _ in range(300):
        pos = rng.uniform([40.0, -8.0, -110.0], [60.0, 8.0, -90.0], (3, 3))
        if rng.random() < 0.2:
            pos[:, 2] = rng.uniform(-1.5, 0.5, 3)  # near the ground
        rot = np.array([random_rotation(rng) for _ in range(3)])
        prev = pos - rng.normal(0.0, 1.0, (3, 3))
        want = World(world.obstacles, ground_alt_m=0.0).check(pos, rot, prev)
        got = World(world.obstacles, ground_alt_m=0.0).check(pos, lazy(rot), prev)
        assert _contact_tuples(got) == _contact_tuples(want)
    with pytest.raises(ValueError, match="rotations"):
        world.check(np.zeros((2, 3)) + [50.0, 0.0, -100.0], lambda: np.stack([I3]))


def test_the_start_gap_filter_never_drops_a_swept_contact(monkeypatch: pytest.MonkeyPatch) -> None:
    """Sweeps skipped because the start gap exceeds the step give the contacts of the full hull test."""
    import flightsim.world as world_mod

    rng = np.random.default_rng(11)
    obs = [
        box([0.0, 0.0, -50.0], [6.0, 3.0, 4.0], random_rotation(rng)),
        sphere([12.0, 0.0, -50.0], 2.5),
        cylinder([-12.0, 0.0, -50.0], 2.0, 6.0, random_rotation(rng)),
    ]

    def run() -> list[list[tuple[Any, ...]]]:
        r = np.random.default_rng(12)
        out = []
        for _ in range(250):
            centre = np.array([obs[r.integers(3)].center_ned_m])[0]
            pos = centre + r.uniform(-6.0, 6.0, (3, 3))
            rot = np.array([random_rotation(r) for _ in range(3)])
            prev = pos - r.normal(0.0, 1.5, (3, 3))
            out.append(_contact_tuples(World(obs, ground_alt_m=None).check(pos, rot, prev)))
        return out

    filtered = run()
    monkeypatch.setattr(world_mod, "_SWEEP_GAP_SLACK_M", math.inf)  # never skip: always build the hull
    full = run()
    assert filtered == full
    assert sum(any(c[5] for c in step) for step in full) > 10  # swept contacts were really exercised


# --- the free margin (what lets a swarm skip checks where nothing can happen) ---------------------


def test_free_margin_known_answers() -> None:
    r = AF.bounding_radius_m
    world = World([sphere([50.0, 0.0, -100.0], 5.0)], ground_alt_m=0.0)
    # the sphere's bounding box is 45 m ahead; the ground 100 m below; the other UAV 30 m away
    assert world.free_margin_m([[0.0, 0.0, -100.0]]) == pytest.approx(45.0 - r - 1e-3, abs=1e-9)
    assert world.free_margin_m([[0.0, 0.0, -100.0], [0.0, 30.0, -100.0]]) == pytest.approx(15.0 - r - 1e-3, abs=1e-9)
    assert world.free_margin_m([[0.0, 0.0, -3.0]]) == pytest.approx(3.0 - r - 1e-3, abs=1e-9)
    assert World([], ground_alt_m=None).free_margin_m([[0.0, 0.0, -100.0]]) == math.inf
    # in contact (or within the bounding radius of it): no free margin
    assert world.free_margin_m([[45.5, 0.0, -100.0]]) < 0.0
    assert world.free_margin_m([[0.0, 0.0, -100.0], [0.0, 2.0, -100.0]]) < 0.0


def test_within_the_free_margin_check_finds_nothing_on_random_moves() -> None:
    """Every UAV moved anywhere within free_margin_m of its position, along any step: no contact."""
    rng = np.random.default_rng(2024)
    obs = []
    for k in range(15):
        c = rng.uniform([-40.0, -40.0, -60.0], [40.0, 40.0, -5.0])
        if k % 3 == 0:
            obs.append(box(c, rng.uniform(1.0, 12.0, 3), random_rotation(rng)))
        elif k % 3 == 1:
            obs.append(cylinder(c, float(rng.uniform(0.5, 6.0)), float(rng.uniform(2.0, 30.0)), random_rotation(rng)))
        else:
            obs.append(sphere(c, float(rng.uniform(0.5, 6.0))))
    world = World(obs, ground_alt_m=0.0)
    tested = near_miss = 0
    for _ in range(400):
        n = int(rng.integers(1, 5))
        pos = rng.uniform([-50.0, -50.0, -70.0], [50.0, 50.0, -1.0], (n, 3))
        margin = world.free_margin_m(pos)
        if margin <= 0.0:
            continue
        tested += 1
        for _ in range(4):
            # start and end of the step anywhere in the ball (often right at its edge)
            ends = []
            for _ in range(2):
                u = rng.normal(size=(n, 3))
                u /= np.linalg.norm(u, axis=1, keepdims=True)
                ends.append(pos + u * margin * rng.choice([rng.uniform(0.0, 1.0), 0.9999], (n, 1)))
            start, end = ends
            rot = np.array([random_rotation(rng) for _ in range(n)])
            assert World(obs, ground_alt_m=0.0).check(end, rot, start) == []
            # just beyond the margin plus two bounding radii the bound is tight enough to matter
            gap = world.clearance(end, rot).min() if n else math.inf
            near_miss += bool(gap < margin + 2.0 * AF.bounding_radius_m + 1.0)
    assert tested > 150
    assert near_miss > 50  # the moves really came close to something
