"""Range rays: the layout, and RaySensor against independent analytic answers (real python-fcl).

The reference distances here are written from scratch (face planes for boxes, the geometric
sphere construction, side roots and caps for cylinders) and do not call flightsim.geometry.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

import flightsim.scenario as scenario_mod
from flightsim.geometry import rotation_ned_from_body
from flightsim.rays import HIT_GROUND, HIT_NONE, HIT_OBSTACLE, HIT_UAV, RayLayout, RaySensor
from flightsim.scenario import Rays, ResolvedObstacle, parse_scenario
from flightsim.world import AirframeShape, World

ROOT = Path(__file__).resolve().parents[1]
TOL_M = 1e-6
AF = AirframeShape()
I3 = np.eye(3)


# --- independent references ----------------------------------------------------------------------


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random proper rotation (QR of a Gaussian matrix)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def local(points: np.ndarray, center: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """NED points (..., 3) into the shape frame: p_local = R^T (p - c)."""
    return np.einsum("ji,...j->...i", rot, points - center)


def ref_box(o: np.ndarray, d: np.ndarray, center: np.ndarray, size: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """First hit t >= 0 of rays (K, 3) with a box, by intersecting each of its 6 face planes."""
    ol, dl = local(o, center, rot), np.einsum("ji,kj->ki", rot, d)
    h = 0.5 * size
    best = np.full(len(o), np.inf)
    for axis in range(3):
        others = [b for b in range(3) if b != axis]
        for sign in (-1.0, 1.0):
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (sign * h[axis] - ol[:, axis]) / dl[:, axis]
            p = ol + t[:, None] * dl
            on_face = np.all(np.abs(p[:, others]) <= h[others] * (1 + 1e-12), axis=1)
            ok = (dl[:, axis] != 0) & (t >= 0) & on_face
            best = np.where(ok & (t < best), t, best)
    inside = np.all(np.abs(ol) <= h, axis=1)
    return np.where(inside, 0.0, best)


def ref_sphere(o: np.ndarray, d: np.ndarray, center: np.ndarray, radius: float) -> np.ndarray:
    """The geometric construction: closest approach tca, half chord thc."""
    to_c = center - o
    tca = np.einsum("kj,kj->k", to_c, d)
    miss2 = np.einsum("kj,kj->k", to_c, to_c) - tca**2
    thc = np.sqrt(np.maximum(radius**2 - miss2, 0.0))
    t_near = tca - thc
    inside = np.linalg.norm(to_c, axis=1) <= radius
    hit = (miss2 <= radius**2) & (t_near >= 0)
    return np.where(inside, 0.0, np.where(hit, t_near, np.inf))


def ref_cylinder(
    o: np.ndarray, d: np.ndarray, center: np.ndarray, radius: float, height: float, rot: np.ndarray
) -> np.ndarray:
    """Smallest t >= 0 among both side roots (within the caps' z range) and both caps (within r)."""
    ol, dl = local(o, center, rot), np.einsum("ji,kj->ki", rot, d)
    h = 0.5 * height
    cands = []
    qa = dl[:, 0] ** 2 + dl[:, 1] ** 2
    qb = 2.0 * (ol[:, 0] * dl[:, 0] + ol[:, 1] * dl[:, 1])
    qc = ol[:, 0] ** 2 + ol[:, 1] ** 2 - radius**2
    disc = qb**2 - 4 * qa * qc
    for sgn in (-1.0, 1.0):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (-qb + sgn * np.sqrt(np.maximum(disc, 0.0))) / (2 * qa)
        z = ol[:, 2] + t * dl[:, 2]
        cands.append(np.where((qa > 0) & (disc >= 0) & (t >= 0) & (np.abs(z) <= h), t, np.inf))
    for zc in (-h, h):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (zc - ol[:, 2]) / dl[:, 2]
        x, y = ol[:, 0] + t * dl[:, 0], ol[:, 1] + t * dl[:, 1]
        cands.append(np.where((dl[:, 2] != 0) & (t >= 0) & (x**2 + y**2 <= radius**2), t, np.inf))
    best = np.min(np.stack(cands), axis=0)
    inside = (ol[:, 0] ** 2 + ol[:, 1] ** 2 <= radius**2) & (np.abs(ol[:, 2]) <= h)
    return np.where(inside, 0.0, best)


def sdf(ob: ResolvedObstacle, p: np.ndarray) -> np.ndarray:
    """Analytic signed distance of points (..., 3) to an obstacle: < 0 inside, 0 on the surface."""
    if ob.shape == "sphere":
        return np.linalg.norm(p - ob.center_ned_m, axis=-1) - ob.radius_m
    q = local(p, ob.center_ned_m, ob.rot_ned_body)
    if ob.shape == "box":
        assert ob.size_m is not None
        e = np.abs(q) - 0.5 * ob.size_m
    else:
        e = np.stack([np.hypot(q[..., 0], q[..., 1]) - ob.radius_m, np.abs(q[..., 2]) - 0.5 * ob.height_m], axis=-1)
    return np.linalg.norm(np.maximum(e, 0.0), axis=-1) + np.minimum(np.max(e, axis=-1), 0.0)


def ref_distance(ob: ResolvedObstacle, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    if ob.shape == "box":
        assert ob.size_m is not None
        return ref_box(o, d, ob.center_ned_m, ob.size_m, ob.rot_ned_body)
    if ob.shape == "sphere":
        return ref_sphere(o, d, ob.center_ned_m, ob.radius_m)
    return ref_cylinder(o, d, ob.center_ned_m, ob.radius_m, ob.height_m, ob.rot_ned_body)


def min_sdf_along(ob: ResolvedObstacle, o: np.ndarray, d: np.ndarray, length: float) -> np.ndarray:
    """Minimum signed distance along each segment o + t d, t in [0, length] (golden section: sdf is convex)."""
    lo, hi = np.zeros(len(o)), np.full(len(o), length)
    g = (np.sqrt(5.0) - 1.0) / 2.0
    for _ in range(90):
        a, b = hi - g * (hi - lo), lo + g * (hi - lo)
        fa = sdf(ob, o + a[:, None] * d)
        fb = sdf(ob, o + b[:, None] * d)
        left = fa < fb
        hi = np.where(left, b, hi)
        lo = np.where(left, lo, a)
    ends = np.minimum(sdf(ob, o), sdf(ob, o + length * d))
    return np.minimum(sdf(ob, o + 0.5 * (lo + hi)[:, None] * d), ends)


def random_obstacle(kind: str, rng: np.random.Generator, center: np.ndarray) -> ResolvedObstacle:
    if kind == "box":
        return ResolvedObstacle("box", center, random_rotation(rng), size_m=rng.uniform(0.2, 20.0, 3))
    if kind == "cylinder":
        r, h = rng.uniform(0.2, 10.0), rng.uniform(0.2, 30.0)
        return ResolvedObstacle("cylinder", center, random_rotation(rng), radius_m=r, height_m=h)
    return ResolvedObstacle("sphere", center, I3, radius_m=rng.uniform(0.2, 12.0))


def aim(rng: np.random.Generator, origin: np.ndarray, target: np.ndarray, spread_rad: float) -> np.ndarray:
    """A body-to-NED rotation whose nose points near target, with a random roll."""
    v = target - origin + rng.normal(size=3) * np.linalg.norm(target - origin) * np.tan(spread_rad)
    yaw = np.arctan2(v[1], v[0])
    pitch = np.arctan2(-v[2], np.hypot(v[0], v[1]))
    return rotation_ned_from_body(rng.uniform(-np.pi, np.pi), pitch, yaw)


# --- layout --------------------------------------------------------------------------------------


def test_default_layout_is_fifteen_rays_over_three_planes() -> None:
    lay = RayLayout.from_config(Rays())
    assert lay.n_rays == 15 and lay.dirs_body.shape == (15, 3)
    assert lay.range_m == 250.0
    np.testing.assert_allclose(np.linalg.norm(lay.dirs_body, axis=1), 1.0, atol=1e-15)
    np.testing.assert_allclose(lay.elevation_deg, [0.0] * 5 + [30.0] * 5 + [-30.0] * 5)
    np.testing.assert_allclose(lay.azimuth_deg, [-70.0, -35.0, 0.0, 35.0, 70.0] * 3)
    np.testing.assert_allclose(lay.dirs_body[2], [1.0, 0.0, 0.0], atol=1e-15)  # centre level ray = nose
    # left to right: body -y to +y; up plane has body z < 0 (z is down), down plane z > 0
    assert lay.dirs_body[0, 1] < 0 < lay.dirs_body[4, 1]
    np.testing.assert_allclose(lay.dirs_body[0], [np.cos(np.radians(70)), -np.sin(np.radians(70)), 0.0], atol=1e-15)
    np.testing.assert_allclose(lay.dirs_body[5:10, 2], -0.5, atol=1e-15)
    np.testing.assert_allclose(lay.dirs_body[10:15, 2], 0.5, atol=1e-15)
    np.testing.assert_allclose(lay.dirs_body[7], [np.cos(np.radians(30)), 0.0, -0.5], atol=1e-15)


def test_layout_from_custom_config() -> None:
    lay = RayLayout.from_config(Rays(planes_deg=[10.0], per_plane=3, half_angle_deg=45.0, range_m=80.0))
    assert lay.n_rays == 3 and lay.range_m == 80.0
    np.testing.assert_allclose(lay.azimuth_deg, [-45.0, 0.0, 45.0])
    one = RayLayout.make(planes_deg=[0.0], per_plane=1)
    np.testing.assert_allclose(one.dirs_body, [[1.0, 0.0, 0.0]])


# --- accuracy against independent answers ----------------------------------------------------------


@pytest.mark.parametrize("kind", ["box", "sphere", "cylinder"])
def test_random_rays_match_independent_answers(kind: str) -> None:
    rng = np.random.default_rng({"box": 11, "sphere": 12, "cylinder": 13}[kind])
    layout = RayLayout.make(range_m=1000.0)
    n_shapes, n_uavs = 40, 17  # 40 * 17 * 15 = 10,200 rays
    dist_all, ref_all, kind_all, sdf_hit, min_sdf_miss, inside = [], [], [], [], [], []
    for _ in range(n_shapes):
        center = rng.uniform(-300.0, 300.0, 3)
        ob = random_obstacle(kind, rng, center)
        sensor = RaySensor(World([ob], ground_alt_m=None), layout)
        scale = float(np.max(ob.size_m)) if ob.size_m is not None else max(ob.radius_m, 0.5 * ob.height_m)
        dirs_rand = rng.normal(size=(n_uavs, 3))
        dirs_rand /= np.linalg.norm(dirs_rand, axis=1, keepdims=True)
        origin = center + dirs_rand * rng.uniform(0.0, 2.5 * scale, (n_uavs, 1))
        rot = np.array([aim(rng, o, center, 0.3) for o in origin])
        hits = sensor.cast(origin, rot)
        d_ned = np.einsum("nij,rj->nri", rot, layout.dirs_body).reshape(-1, 3)
        o_rays = np.repeat(origin, layout.n_rays, axis=0)
        dist = hits.distance_m.reshape(-1)
        ref = ref_distance(ob, o_rays, d_ned)
        np.testing.assert_allclose(hits.hit_vec_ned_m.reshape(-1, 3), dist[:, None] * d_ned, atol=1e-9)
        dist_all.append(dist)
        ref_all.append(ref)
        kind_all.append(hits.hit_kind.reshape(-1))
        assert np.all(hits.hit_index.reshape(-1)[hits.hit_kind.reshape(-1) == HIT_OBSTACLE] == 0)
        hit_pts = o_rays + hits.hit_vec_ned_m.reshape(-1, 3)
        is_hit, is_in = hits.hit_kind.reshape(-1) == HIT_OBSTACLE, sdf(ob, o_rays) < 0
        sdf_hit.append(sdf(ob, hit_pts[is_hit & ~is_in]))
        miss = hits.hit_kind.reshape(-1) == HIT_NONE
        min_sdf_miss.append(min_sdf_along(ob, o_rays[miss], d_ned[miss], layout.range_m))
        inside.append(dist[is_in])
    dist, ref, kinds = np.concatenate(dist_all), np.concatenate(ref_all), np.concatenate(kind_all)
    assert dist.size >= 10_000
    ref_hit = np.isfinite(ref)
    # a meaningful mix of hits, misses and origins inside the shape
    assert 0.15 < ref_hit.mean() < 0.85
    assert np.concatenate(inside).size >= 15
    np.testing.assert_array_equal(kinds == HIT_OBSTACLE, ref_hit)
    assert np.max(np.abs(dist[ref_hit] - ref[ref_hit])) < TOL_M
    np.testing.assert_array_equal(dist[~ref_hit], layout.range_m)
    assert np.max(np.abs(np.concatenate(sdf_hit))) < TOL_M  # hit points are on the surface
    assert np.min(np.concatenate(min_sdf_miss)) > -1e-9  # misses really miss
    np.testing.assert_array_equal(np.concatenate(inside), 0.0)


def test_broadphase_keeps_every_obstacle_a_ray_can_hit() -> None:
    rng = np.random.default_rng(5)
    kinds = ["box", "sphere", "cylinder"]
    obstacles = [
        random_obstacle(kinds[i % 3], rng, rng.uniform([-200, -200, -200], [200, 200, -20])) for i in range(300)
    ]
    world = World(obstacles, ground_alt_m=0.0)
    layout = RayLayout.make(range_m=150.0)
    sensor = RaySensor(world, layout)
    n = 50
    pos = rng.uniform([-200, -200, -200], [200, 200, -20], (n, 3))
    rot = np.array([random_rotation(rng) for _ in range(n)])
    hits = sensor.cast(pos, rot)
    d_ned = np.einsum("nij,rj->nri", rot, layout.dirs_body).reshape(-1, 3)
    o_rays = np.repeat(pos, layout.n_rays, axis=0)
    per_ob = np.stack([ref_distance(ob, o_rays, d_ned) for ob in obstacles])  # brute force, every obstacle
    ref_ob, ref_idx = per_ob.min(axis=0), per_ob.argmin(axis=0)
    with np.errstate(divide="ignore"):
        t_ground = np.where(d_ned[:, 2] > 0, (0.0 - o_rays[:, 2]) / d_ned[:, 2], np.inf)
    ref = np.minimum(ref_ob, t_ground)
    within = ref <= layout.range_m
    dist = hits.distance_m.reshape(-1)
    assert 0.1 < within.mean() < 0.9
    assert np.max(np.abs(dist[within] - ref[within])) < TOL_M
    np.testing.assert_array_equal(dist[~within], layout.range_m)
    kind = hits.hit_kind.reshape(-1)
    ob_hit = within & (ref_ob < t_ground)
    np.testing.assert_array_equal(kind[ob_hit], HIT_OBSTACLE)
    np.testing.assert_array_equal(hits.hit_index.reshape(-1)[ob_hit], ref_idx[ob_hit])
    np.testing.assert_array_equal(kind[within & ~ob_hit], HIT_GROUND)


# --- ground, UAVs, range ---------------------------------------------------------------------------


@pytest.mark.parametrize("ground_alt_m", [0.0, 50.0])
def test_rays_hit_the_ground_at_h_over_sin_depression(ground_alt_m: float) -> None:
    layout = RayLayout.make()
    sensor = RaySensor(World([], ground_alt_m=ground_alt_m), layout)
    h = 60.0
    pos = np.array([[10.0, -5.0, -(ground_alt_m + h)]])
    for yaw_deg in (0.0, 37.0):
        rot = rotation_ned_from_body(0.0, 0.0, np.radians(yaw_deg))[None]
        hits = sensor.cast_from_uavs(pos, rot)
        # down plane: 30 degrees of depression for every azimuth
        np.testing.assert_allclose(hits.distance_m[0, 10:15], h / np.sin(np.radians(30.0)), atol=TOL_M)
        np.testing.assert_array_equal(hits.hit_kind[0, 10:15], HIT_GROUND)
        np.testing.assert_array_equal(hits.hit_index[0, 10:15], -1)
        np.testing.assert_allclose(hits.hit_vec_ned_m[0, 10:15, 2], h, atol=TOL_M)  # ends on the plane
        np.testing.assert_array_equal(hits.distance_m[0, :10], layout.range_m)
        np.testing.assert_array_equal(hits.hit_kind[0, :10], HIT_NONE)
    # pitched 20 degrees nose down: the centre level ray has 20 degrees of depression
    rot = rotation_ned_from_body(0.0, np.radians(-20.0), 0.0)[None]
    hits = sensor.cast_from_uavs(pos, rot)
    nose_h = h - AF.nose_offset_body_m[0] * np.sin(np.radians(20.0))
    np.testing.assert_allclose(hits.distance_m[0, 2], nose_h / np.sin(np.radians(20.0)), atol=TOL_M)
    # 30 + 20 = 50 degrees for the centre ray of the down plane
    np.testing.assert_allclose(hits.distance_m[0, 12], nose_h / np.sin(np.radians(50.0)), atol=TOL_M)


def test_ground_beyond_range_is_a_miss() -> None:
    layout = RayLayout.make(range_m=100.0)
    sensor = RaySensor(World([], ground_alt_m=0.0), layout)
    hits = sensor.cast(np.array([[0.0, 0.0, -60.0]]), I3[None])
    np.testing.assert_array_equal(hits.distance_m[0, 10:15], 100.0)  # 60 / sin 30 = 120 > 100
    np.testing.assert_array_equal(hits.hit_kind[0], HIT_NONE)


def test_rays_hit_other_uavs_with_their_real_size() -> None:
    layout = RayLayout.make()
    sensor = RaySensor(World([], ground_alt_m=None), layout)
    level = rotation_ned_from_body(0.0, 0.0, 0.0)
    east = rotation_ned_from_body(0.0, 0.0, np.radians(90.0))
    banked = rotation_ned_from_body(np.radians(90.0), 0.0, 0.0)
    for rot_b, near_face_m in ((level, 0.85), (east, 1.45), (banked, 0.85)):
        pos = np.array([[0.0, 0.0, -100.0], [60.0, 0.0, -100.0]])
        rot = np.stack([level, rot_b])
        hits = sensor.cast_from_uavs(pos, rot)
        # UAV 0's nose is at 0.85 m; UAV 1's near face at 60 - near_face_m
        np.testing.assert_allclose(hits.distance_m[0, 2], 60.0 - near_face_m - 0.85, atol=TOL_M)
        assert hits.hit_kind[0, 2] == HIT_UAV and hits.hit_index[0, 2] == 1
        # UAV 1 looks away from UAV 0: nothing
        np.testing.assert_array_equal(hits.hit_kind[1], HIT_NONE)
    # an off-centre ray: UAV 1 on the +35 degree level ray of UAV 0
    az = np.radians(35.0)
    nose = np.array([0.85, 0.0, -100.0])
    target = nose + 40.0 * np.array([np.cos(az), np.sin(az), 0.0])
    pos = np.array([[0.0, 0.0, -100.0], target])
    hits = sensor.cast_from_uavs(pos, np.stack([level, level]))
    # slab entries into B's box: its left face y = y_t - 1.45 and its tail x = x_t - 0.85
    t_side = (target[1] - 1.45) / np.sin(az)
    t_tail = (target[0] - 0.85 - nose[0]) / np.cos(az)
    expected = max(t_side, t_tail)  # the box is entered at the later of the two slab entries
    np.testing.assert_allclose(hits.distance_m[0, 3], expected, atol=TOL_M)
    assert hits.hit_kind[0, 3] == HIT_UAV


def test_many_uavs_as_targets_match_brute_force() -> None:
    rng = np.random.default_rng(9)
    layout = RayLayout.make(range_m=60.0)
    sensor = RaySensor(World([], ground_alt_m=None), layout)
    n = 80
    pos = rng.uniform([-20, -20, -110], [20, 20, -90], (n, 3))
    rot = np.array([random_rotation(rng) for _ in range(n)])
    hits = sensor.cast_from_uavs(pos, rot)
    nose = pos + rot @ AF.nose_offset_body_m
    d_ned = np.einsum("nij,rj->nri", rot, layout.dirs_body)
    ref = np.full((n, layout.n_rays), np.inf)
    ref_idx = np.full((n, layout.n_rays), -1)
    for i in range(n):
        for j in range(n):
            if i != j:
                t = ref_box(np.repeat(nose[i : i + 1], layout.n_rays, 0), d_ned[i], pos[j], AF.size_body_m, rot[j])
                closer = t < ref[i]
                ref[i], ref_idx[i] = np.where(closer, t, ref[i]), np.where(closer, j, ref_idx[i])
    within = ref <= layout.range_m
    assert within.sum() > 100
    assert np.max(np.abs(hits.distance_m[within] - ref[within])) < TOL_M
    np.testing.assert_array_equal(hits.hit_kind[within], HIT_UAV)
    np.testing.assert_array_equal(hits.hit_index[within], ref_idx[within])
    np.testing.assert_array_equal(hits.hit_kind[~within], HIT_NONE)


def test_rays_never_hit_the_casting_uav() -> None:
    layout = RayLayout.make()
    sensor = RaySensor(World([], ground_alt_m=None), layout)
    pos = np.array([[0.0, 0.0, -100.0], [0.0, 400.0, -100.0]])  # out of each other's range
    rot = np.stack([rotation_ned_from_body(0.3, -0.2, 1.0), I3])
    # from the nose and even from the centre of the own box (inside it)
    for origin in (AF.nose_ned_m(pos, rot), pos):
        hits = sensor.cast(origin, rot, pos, rot)
        np.testing.assert_array_equal(hits.distance_m, layout.range_m)
        np.testing.assert_array_equal(hits.hit_kind, HIT_NONE)
    # but another UAV's box around the origin is hit at 0: UAV 0 casts from inside UAV 1
    origin = np.stack([pos[1], AF.nose_ned_m(pos[1:], rot[1:])[0]])
    hits = sensor.cast(origin, rot, pos, rot)
    np.testing.assert_array_equal(hits.distance_m[0], 0.0)
    np.testing.assert_array_equal(hits.hit_kind[0], HIT_UAV)
    np.testing.assert_array_equal(hits.hit_index[0], 1)
    np.testing.assert_array_equal(hits.hit_kind[1], HIT_NONE)


def test_max_range_rays_report_range() -> None:
    layout = RayLayout.make(range_m=120.0)
    rot = np.stack([rotation_ned_from_body(0.1, 0.2, 0.3), I3])
    pos = np.array([[0.0, 0.0, -50.0], [500.0, 0.0, -50.0]])
    hits = RaySensor(World([], ground_alt_m=None), layout).cast(pos, rot)
    np.testing.assert_array_equal(hits.distance_m, 120.0)
    np.testing.assert_array_equal(hits.hit_kind, HIT_NONE)
    np.testing.assert_array_equal(hits.hit_index, -1)
    dirs = np.einsum("nij,rj->nri", rot, layout.dirs_body)
    np.testing.assert_allclose(hits.hit_vec_ned_m, 120.0 * dirs, atol=1e-12)
    # a wall just inside range is hit, just outside is not
    for face_m, hit in ((119.5, True), (120.5, False)):
        wall = ResolvedObstacle("box", np.array([face_m + 5.0, 0.0, -50.0]), I3, size_m=np.array([10.0, 400.0, 400.0]))
        h = RaySensor(World([wall], ground_alt_m=None), layout).cast(pos[:1], I3[None])
        assert (h.hit_kind[0, 2] == HIT_OBSTACLE) == hit
        assert h.distance_m[0, 2] == pytest.approx(face_m if hit else 120.0, abs=TOL_M)


def test_sensor_on_course3d(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(scenario_mod, "aircraft_model_names", lambda: ("aerosonde_uav",))
    scn = parse_scenario(tomllib.loads((ROOT / "scenarios" / "course3d.toml").read_text()))
    world = World.from_scenario(scn)
    sensor = RaySensor(world, RayLayout.from_scenario(scn))
    # a UAV 100 m up, 40 m south of the first tower (radius 12, centre 48.8, 59.9), nose north
    tower = scn.obstacles[0]
    pos = np.array([[tower.center_ned_m[0] - 40.0, tower.center_ned_m[1], -100.0]])
    hits = sensor.cast_from_uavs(pos, I3[None])
    assert hits.hit_kind[0, 2] == HIT_OBSTACLE and hits.hit_index[0, 2] == 0
    np.testing.assert_allclose(hits.distance_m[0, 2], 40.0 - 12.0 - 0.85, atol=TOL_M)
    # the outer rays of the down plane reach the ground (the centre one meets the tower first)
    np.testing.assert_allclose(hits.distance_m[0, [10, 14]], 100.0 / np.sin(np.radians(30.0)), atol=TOL_M)
    assert hits.hit_kind[0, 12] == HIT_OBSTACLE


# --- the cached broadphase -----------------------------------------------------------------------


def _random_world(rng: np.random.Generator, n_obstacles: int, extent_m: float) -> World:
    obs = []
    for k in range(n_obstacles):
        c = rng.uniform(-extent_m, extent_m, 3)
        c[2] = rng.uniform(-120.0, -5.0)
        obs.append(random_obstacle(("box", "cylinder", "sphere")[k % 3], rng, c))
    return World(obs, ground_alt_m=0.0)


def _assert_same_hits(a: object, b: object) -> None:
    for name in ("distance_m", "hit_vec_ned_m", "hit_kind", "hit_index"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_cached_candidates_agree_exactly_with_fcl_per_cast_over_random_walks_with_jumps() -> None:
    """The per-UAV candidate cache gives bitwise the hits of querying FCL for every cast."""
    rng = np.random.default_rng(2024)
    world = _random_world(rng, 90, 400.0)
    layout = RayLayout.make(range_m=120.0)
    cached = RaySensor(world, layout, cache_margin_m=15.0)
    uncached = RaySensor(world, layout, cache_margin_m=None)
    n = 7
    pos = rng.uniform([-400, -400, -110], [400, 400, -20], (n, 3))
    euler = rng.uniform(-np.pi, np.pi, (n, 3))
    hit_steps = 0
    for k in range(400):
        if k % 53 == 52:  # a jump (a reset or a teleport) for some UAVs
            jump = rng.random(n) < 0.5
            pos[jump] = rng.uniform([-400, -400, -110], [400, 400, -20], (int(jump.sum()), 3))
        else:
            pos = pos + rng.normal(0.0, 4.0, (n, 3))
        euler = euler + rng.normal(0.0, 0.3, (n, 3))
        rot = np.array([rotation_ned_from_body(*e) for e in euler])
        a = cached.cast_from_uavs(pos, rot)
        b = uncached.cast_from_uavs(pos, rot)
        _assert_same_hits(a, b)
        hit_steps += bool((a.hit_kind == HIT_OBSTACLE).any())
    assert hit_steps > 100  # the walk really saw obstacles


def test_cached_candidates_follow_a_changing_fleet_size() -> None:
    rng = np.random.default_rng(5)
    world = _random_world(rng, 40, 200.0)
    layout = RayLayout.make(range_m=100.0)
    cached, uncached = RaySensor(world, layout), RaySensor(world, layout, cache_margin_m=None)
    for n in (3, 5, 1, 5):
        pos = rng.uniform([-200, -200, -100], [200, 200, -30], (n, 3))
        rot = np.array([random_rotation(rng) for _ in range(n)])
        _assert_same_hits(cached.cast_from_uavs(pos, rot), uncached.cast_from_uavs(pos, rot))


def test_equal_distance_obstacles_go_to_the_lowest_index_on_both_paths() -> None:
    # two identical walls: every ray hits both at the same distance
    wall = ResolvedObstacle("box", np.array([60.0, 0.0, -50.0]), I3, size_m=np.array([10.0, 400.0, 400.0]))
    world = World([wall, wall, wall], ground_alt_m=None)
    layout = RayLayout.make(range_m=120.0)
    pos, rot = np.array([[0.0, 0.0, -50.0]]), I3[None]
    for margin in (None, 30.0):
        hits = RaySensor(world, layout, cache_margin_m=margin).cast(pos, rot)
        hit = hits.hit_kind[0] == HIT_OBSTACLE
        assert hit.sum() >= 9  # all but the outer rays (60 m / cos 70 deg is beyond range)
        np.testing.assert_array_equal(hits.hit_index[0][hit], 0)


def test_cache_margin_must_be_non_negative() -> None:
    with pytest.raises(ValueError, match="cache_margin_m"):
        RaySensor(World([], ground_alt_m=None), RayLayout.make(), cache_margin_m=-1.0)


def test_compiled_item_distances_match_the_public_functions() -> None:
    """The compiled narrowphase's distance of each (origin, ray, obstacle) item agrees with
    geometry.ray_box/cylinder/sphere on the whole fan of that UAV (one pair at a time) to 1e-9 m,
    misses (inf) and origins inside (0) included."""
    from flightsim import geometry
    from flightsim.ray_kernel import _item_distance

    rng = np.random.default_rng(77)
    world = _random_world(rng, 30, 60.0)
    sensor = RaySensor(world, RayLayout.make(range_m=150.0))
    table = sensor._targets(1)
    p, r = 40, sensor.layout.n_rays
    k = rng.integers(0, len(world.obstacles), p)
    origin = np.array([world.obstacles[j].center_ned_m for j in k]) + rng.normal(0.0, 12.0, (p, 3))
    dirs = np.stack([random_rotation(rng) @ sensor.layout.dirs_body.T for _ in range(p)]).transpose(0, 2, 1)
    got = np.array([
        [
            _item_distance(int(table.shape[k[i]]), origin[i], dirs[i, ray], sensor._center[k[i]], sensor._rot[k[i]],
                           table.half[k[i]], float(sensor._radius_sq[k[i]]), float(sensor._half_height[k[i]]))
            for ray in range(r)
        ]
        for i in range(p)
    ])  # fmt: skip
    for i in range(p):
        ob = world.obstacles[k[i]]
        o = np.broadcast_to(origin[i], dirs[i].shape)[None]
        if ob.shape == "box":
            c, size = ob.center_ned_m[None, None], ob.size_m[None, None]
            want = geometry.ray_box(o, dirs[i][None], c, size, ob.rot_ned_body[None])
        elif ob.shape == "cylinder":
            want = geometry.ray_cylinder(
                o, dirs[i][None], ob.center_ned_m[None, None], np.array([[ob.radius_m]]), np.array([[ob.height_m]]),
                ob.rot_ned_body[None],
            )  # fmt: skip
        else:
            want = geometry.ray_sphere(o, dirs[i][None], ob.center_ned_m[None, None], np.array([[ob.radius_m]]))
        np.testing.assert_allclose(got[i], want[0], rtol=0.0, atol=1e-9, err_msg=f"pair {i} ({ob.shape})")
    assert np.isfinite(got).sum() > 50 and (got == 0.0).sum() > 5  # many rays really hit, some from inside


def _brute_force_hits(world: World, layout: RayLayout, pos: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, ...]:
    """cast_from_uavs with no broadphase and no pre-test: every ray against every obstacle (the
    public geometry functions, one pair at a time), the ground and every other UAV; the nearest hit
    wins, exact ties to an obstacle (lowest index), then the ground, then a UAV (highest index)."""
    from flightsim import geometry

    n, r = len(pos), layout.n_rays
    origin = world.airframe.nose_ned_m(pos, rot)
    dirs = np.einsum("nij,rj->nri", rot, layout.dirs_body)
    best = np.full((n, r), layout.range_m)
    kind = np.zeros((n, r), dtype=np.int8)
    index = np.full((n, r), -1, dtype=np.int32)
    for i in range(n):
        o, d = np.broadcast_to(origin[i], (r, 3))[None], dirs[i][None]
        cands: list[tuple[np.ndarray, int, int]] = []  # (distances (R,), kind, index) in tie order
        for k, ob in enumerate(world.obstacles):
            c = ob.center_ned_m[None, None]
            if ob.shape == "box":
                t = geometry.ray_box(o, d, c, ob.size_m[None, None], ob.rot_ned_body[None])
            elif ob.shape == "cylinder":
                t = geometry.ray_cylinder(
                    o, d, c, np.array([[ob.radius_m]]), np.array([[ob.height_m]]), ob.rot_ned_body[None]
                )
            else:
                t = geometry.ray_sphere(o, d, c, np.array([[ob.radius_m]]))
            cands.append((t[0], HIT_OBSTACLE, k))
        g = world.ground_down_m
        if g is not None:
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (g - origin[i, 2]) / dirs[i, :, 2]
            t = np.where(origin[i, 2] > g, 0.0, np.where((dirs[i, :, 2] > 0.0) & (t >= 0.0), t, np.inf))
            cands.append((t, HIT_GROUND, -1))
        for j in range(n - 1, -1, -1):
            if j != i:
                size = world.airframe.size_body_m[None, None]
                t = geometry.ray_box(
                    origin[i][None, None], d.transpose(1, 0, 2), pos[j][None, None], size, rot[j][None]
                )
                cands.append((t[:, 0], HIT_UAV, j))
        for ray in range(r):
            t_best, kk, ii = np.inf, HIT_NONE, -1
            for t, hk, hi in cands:
                if t[ray] < t_best:
                    t_best, kk, ii = t[ray], hk, hi
            if t_best <= layout.range_m:
                best[i, ray], kind[i, ray], index[i, ray] = t_best, kk, ii
    return best, dirs * best[..., None], kind, index


@pytest.mark.parametrize("cache_margin_m", [None, 30.0])
def test_the_pre_tests_drop_no_hit(cache_margin_m: float | None) -> None:
    """The broadphase, the cone test and the per-ray bounding-sphere test only drop rays that
    cannot hit: the hits are those of testing every ray against everything with the public
    functions (the same targets; distances to rounding)."""
    rng = np.random.default_rng(31)
    world = _random_world(rng, 40, 120.0)
    layout = RayLayout.make(range_m=120.0)
    sensor = RaySensor(world, layout, cache_margin_m=cache_margin_m)
    counts = np.zeros(4, dtype=int)
    for _ in range(25):
        n = int(rng.integers(2, 7))
        # a cluster among the obstacles, close enough to see (and sometimes sit inside) each other
        centre = rng.uniform([-100, -100, -110], [100, 100, -15])
        pos = centre + rng.normal(0.0, 6.0, (n, 3))
        # noses at random, or roughly at another UAV of the cluster
        rot = np.array(
            [
                random_rotation(rng) if rng.random() < 0.3 else aim(rng, p, pos[(i + 1) % n], 0.05)
                for i, p in enumerate(pos)
            ]
        )
        got = sensor.cast_from_uavs(pos, rot)
        want = _brute_force_hits(world, layout, pos, rot)
        for name, w in zip(("distance_m", "hit_vec_ned_m", "hit_kind", "hit_index"), want, strict=True):
            if name in ("hit_kind", "hit_index"):
                np.testing.assert_array_equal(getattr(got, name), w, err_msg=name)
            else:
                np.testing.assert_allclose(getattr(got, name), w, rtol=0.0, atol=1e-9, err_msg=name)
        counts += np.bincount(got.hit_kind.ravel(), minlength=4)
    assert counts.min() > 20  # misses, obstacles, the ground and UAVs were all really hit
