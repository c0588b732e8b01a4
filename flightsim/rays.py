"""Range rays: the layout of the rays in the body frame and a sensor that casts them into a World.

Frames and units: body frame x forward, y right, z down; local NED; metres. Elevation is
positive up (towards body -z), azimuth positive to the right (towards body +y).

python-fcl has no ray query, so :class:`RaySensor` uses FCL for the broadphase only: every
UAV's fan of rays is enclosed in an axis-aligned box that is collided with the world's obstacle
tree, and the obstacles that touch it are the candidates. Other UAVs within range (oriented
boxes) are candidates too. Each candidate is then tested ray by ray against its bounding sphere
(after a test against the cone that holds the whole fan), and exact distances come from the
analytic ray-box, ray-cylinder and ray-sphere formulas of :mod:`flightsim.geometry` for the
(UAV, ray, target) items that pass; the ground (a plane) is analytic too. That narrowphase is one
compiled loop, :func:`flightsim.ray_kernel.cast_kernel`.

By default the FCL query is cached per UAV (``cache_margin_m``): FCL finds the obstacles touching
a cube of half-side range + margin around the ray origin, which holds every fan the UAV can cast
until its origin has moved more than the margin (max-norm), whatever its attitude; each cast then
tests every cached obstacle. That is a superset of the uncached candidates with the same exact
distances, so the hits are the same; ties between obstacles at exactly the same distance go to the
lowest obstacle index on both paths (then the ground, then the UAV with the highest index).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import fcl
import numpy as np
from numpy.typing import ArrayLike, NDArray

from flightsim.ray_kernel import SHAPE_BOX, SHAPE_CYLINDER, SHAPE_SPHERE, cast_kernel
from flightsim.world import World

if TYPE_CHECKING:
    from flightsim.scenario import Rays, Scenario

FloatArray = NDArray[np.float64]

HIT_NONE = 0
"""hit_kind: nothing within range."""
HIT_OBSTACLE = 1
"""hit_kind: a static obstacle."""
HIT_GROUND = 2
"""hit_kind: the ground plane."""
HIT_UAV = 3
"""hit_kind: another UAV's airframe box."""

# the candidate boxes are padded by this much so that rays grazing their faces stay candidates
_PAD_M = 1e-3
DEFAULT_CACHE_MARGIN_M = 30.0
"""Default max-norm travel of a UAV's ray origin, metres, before its cached candidates are re-queried."""
# the cached query cube is this much larger again, so every fan box it must hold is strictly inside it
_CUBE_SLACK_M = 1.0


@dataclass(frozen=True, eq=False)
class RayLayout:
    """Unit ray directions in the body frame, plane by plane, each plane left to right."""

    dirs_body: FloatArray
    """(R, 3) unit directions, body frame."""
    elevation_deg: FloatArray
    """(R,) elevation of each ray above the body x-y plane, degrees (positive up)."""
    azimuth_deg: FloatArray
    """(R,) azimuth of each ray, degrees (positive right of the nose)."""
    range_m: float
    """Maximum range, metres; a ray that hits nothing reports this."""

    @classmethod
    def make(
        cls,
        planes_deg: ArrayLike = (0.0, 30.0, -30.0),
        per_plane: int = 5,
        half_angle_deg: float = 70.0,
        range_m: float = 250.0,
    ) -> RayLayout:
        """Rays on planes of the given elevations, per_plane of them evenly over [-half, +half] azimuth.

        One ray per plane points straight ahead in azimuth. The defaults are the paper's 15 rays.
        """
        planes = np.atleast_1d(np.asarray(planes_deg, dtype=float))
        if per_plane < 1 or planes.size == 0:
            raise ValueError("expected at least one ray")
        if range_m <= 0.0:
            raise ValueError(f"expected a positive range, got {range_m}")
        az_one = np.linspace(-half_angle_deg, half_angle_deg, per_plane) if per_plane > 1 else np.zeros(1)
        el = np.repeat(planes, per_plane)
        az = np.tile(az_one, planes.size)
        el_r, az_r = np.radians(el), np.radians(az)
        dirs = np.stack([np.cos(el_r) * np.cos(az_r), np.cos(el_r) * np.sin(az_r), -np.sin(el_r)], axis=-1)
        dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
        return cls(dirs_body=dirs, elevation_deg=el, azimuth_deg=az, range_m=float(range_m))

    @classmethod
    def from_config(cls, rays: Rays) -> RayLayout:
        """The layout of a scenario's ``sensors.rays`` table."""
        return cls.make(rays.planes_deg, rays.per_plane, rays.half_angle_deg, rays.range_m)

    @classmethod
    def from_scenario(cls, scn: Scenario) -> RayLayout:
        """The layout of a scenario's sensors."""
        return cls.from_config(scn.sensors.rays)

    @property
    def n_rays(self) -> int:
        """Number of rays R."""
        return int(self.dirs_body.shape[0])

    def fan_vertices_body_m(self) -> FloatArray:
        """(R + 1, 3) the origin and every ray's end point, body frame: their hull holds every ray."""
        return np.vstack([np.zeros((1, 3)), self.range_m * self.dirs_body])


@dataclass(frozen=True, eq=False)
class RayHits:
    """What N UAVs' R rays hit."""

    distance_m: FloatArray
    """(N, R) distance from the ray origin to the first hit, metres; range_m where nothing is hit."""
    hit_vec_ned_m: FloatArray
    """(N, R, 3) vector from the ray origin to the hit point (or to the ray's end), NED metres."""
    hit_kind: NDArray[np.int8]
    """(N, R) HIT_NONE (0), HIT_OBSTACLE (1), HIT_GROUND (2) or HIT_UAV (3)."""
    hit_index: NDArray[np.int32]
    """(N, R) obstacle index (World.obstacles) or UAV index of the hit; -1 for none and the ground."""


_SHAPE_CODES = {"box": SHAPE_BOX, "cylinder": SHAPE_CYLINDER, "sphere": SHAPE_SPHERE}
_NO_PAIRS = np.zeros(0, dtype=np.intp)


class RaySensor:
    """Casts a :class:`RayLayout` into a :class:`World` for a fleet of N UAVs at once."""

    def __init__(self, world: World, layout: RayLayout, cache_margin_m: float | None = DEFAULT_CACHE_MARGIN_M) -> None:
        """cache_margin_m: max-norm travel (metres) of a ray origin before its cached obstacle
        candidates are queried again from FCL; None queries FCL for every cast (the reference path)."""
        self.world = world
        self.layout = layout
        if cache_margin_m is not None and not (cache_margin_m >= 0.0 and np.isfinite(cache_margin_m)):
            raise ValueError(f"cache_margin_m must be finite and >= 0 (or None), got {cache_margin_m!r}")
        self.cache_margin_m = None if cache_margin_m is None else float(cache_margin_m)
        if self.cache_margin_m is not None:
            side = 2.0 * (layout.range_m + _PAD_M + self.cache_margin_m + _CUBE_SLACK_M)
            # axis-aligned (identity rotation): FCL keeps the cube's own AABB
            self._cube = fcl.CollisionObject(fcl.Box(side, side, side), fcl.Transform())
        obs = world.obstacles
        m = len(obs)
        # obstacle parameters as arrays, gathered per candidate pair
        self._shape = np.array([_SHAPE_CODES[o.shape] for o in obs], dtype=np.int8)
        self._center = np.array([o.center_ned_m for o in obs], dtype=float).reshape(m, 3)
        self._rot = np.array([o.rot_ned_body for o in obs], dtype=float).reshape(m, 3, 3)
        self._size = np.array([o.size_m if o.size_m is not None else np.zeros(3) for o in obs], dtype=float).reshape(
            m, 3
        )
        self._radius = np.array([o.radius_m for o in obs], dtype=float)
        self._height = np.array([o.height_m for o in obs], dtype=float)
        # what the analytic functions derive from those, once (the same operations, so the same bits)
        self._half = 0.5 * self._size
        self._radius_sq = self._radius**2
        self._half_height = 0.5 * self._height
        # bounding-sphere radii of the obstacles (the ray pre-test), padded
        local_half = np.where(
            (self._shape == 0)[:, None],
            self._half,
            np.stack([self._radius, self._radius, self._half_height], axis=-1).reshape(m, 3),
        )
        self._rho = np.where(
            self._shape == 2, _sphere_reach(self._radius), _sphere_reach(np.linalg.norm(local_half, axis=1))
        )
        self._table: _Targets | None = None
        # the cone around the fan's mean direction that holds every ray: axis (3,), cos and sin of its half
        # angle, widened by a hair for rounding (no cone test where the fan is 90 degrees wide or more)
        axis = layout.dirs_body.sum(axis=0)
        norm = float(np.linalg.norm(axis))
        self._axis_body = axis / norm if norm > 1e-9 else np.array([1.0, 0.0, 0.0])
        cos_half = float((layout.dirs_body @ self._axis_body).min()) - 1e-9
        self._cone_cos = cos_half if cos_half > 1e-6 else 0.0
        self._fan_body = layout.fan_vertices_body_m()
        self._fan_body_t = np.ascontiguousarray(self._fan_body.T)  # (3, R + 1)
        self._n = -1
        self._alloc(0)

    def _alloc(self, n: int) -> None:
        """One FCL query box per UAV, created once for a fleet of n."""
        if n == self._n:
            return
        self._query_geoms = [fcl.Box(1.0, 1.0, 1.0) for _ in range(n)]
        self._query_objs = [fcl.CollisionObject(g, fcl.Transform()) for g in self._query_geoms]
        self._query_index = {id(g): i for i, g in enumerate(self._query_geoms)}
        self._query_manager = fcl.DynamicAABBTreeCollisionManager()
        if n:
            self._query_manager.registerObjects(self._query_objs)
        self._query_manager.setup()
        self._n = n
        # per-UAV cache: the origin the cube was centred on (NaN: none yet) and its obstacles (ascending)
        self._cache_ref = np.full((n, 3), np.nan)
        self._cache_lists: list[NDArray[np.intp]] = [np.zeros(0, dtype=np.intp)] * n
        self._cache_q = np.zeros(0, dtype=np.intp)
        self._cache_k = np.zeros(0, dtype=np.intp)

    def cast(
        self,
        origin_ned_m: ArrayLike,
        rot_ned_body: ArrayLike,
        uav_pos_ned_m: ArrayLike | None = None,
        uav_rot_ned_body: ArrayLike | None = None,
    ) -> RayHits:
        """Cast every UAV's rays.

        origin_ned_m: (N, 3) ray origins (the noses), NED metres.
        rot_ned_body: (N, 3, 3) body-to-NED rotations that orient each UAV's rays.
        uav_pos_ned_m, uav_rot_ned_body: (N, 3) and (N, 3, 3) poses of the same N UAVs as
            targets (airframe box centres); None for no UAV targets. UAV i's rays never hit UAV i.

        Rays hit obstacles, the ground and other UAVs; a ray whose origin is inside something
        reports 0. Returns :class:`RayHits`.

        Each (UAV, target) pair the broadphase keeps (obstacles from FCL, other UAVs within range)
        is tested ray by ray against the target's bounding sphere; exact analytic distances are
        computed only for the (UAV, ray, target) items that pass, every shape kind in one batch.
        Each ray takes the nearest hit; exact ties go to an obstacle (the lowest index), then the
        ground, then a UAV (the highest index).
        """
        origin = np.asarray(origin_ned_m, dtype=float).reshape(-1, 3)
        rot = np.asarray(rot_ned_body, dtype=float).reshape(-1, 3, 3)
        n, r = len(origin), self.layout.n_rays
        if rot.shape[0] != n:
            raise ValueError(f"expected {n} rotations, got {rot.shape[0]}")
        range_m = self.layout.range_m
        dirs = np.einsum("nij,rj->nri", rot, self.layout.dirs_body)  # (N, R, 3) NED
        m = len(self.world.obstacles)
        table = self._targets(n)

        # candidate (UAV, obstacle) pairs from FCL; every other UAV is a candidate target (the cone and
        # per-ray sphere tests of the kernel are the filter)
        if m and n:
            q, k = self._candidates(origin, rot) if self.cache_margin_m is None else self._cached_pairs(origin)
        else:
            q = k = _NO_PAIRS
        centers, rots = self._center, self._rot
        uav_targets = uav_pos_ned_m is not None and n > 1
        if uav_targets:
            upos = np.asarray(uav_pos_ned_m, dtype=float).reshape(-1, 3)
            if uav_rot_ned_body is None:
                raise ValueError("uav_rot_ned_body is required with uav_pos_ned_m")
            urot = np.asarray(uav_rot_ned_body, dtype=float).reshape(-1, 3, 3)
            if len(upos) != n or len(urot) != n:
                raise ValueError(f"expected {n} UAV poses, got {len(upos)} and {len(urot)}")
            centers, rots = np.concatenate((self._center, upos)), np.concatenate((self._rot, urot))
        ground_down = self.world.ground_down_m
        best = np.full((n, r), np.inf)
        best_t = np.full((n, r), -1, dtype=np.intp)
        cast_kernel(
            np.ascontiguousarray(origin), np.ascontiguousarray(rot), dirs, self.layout.dirs_body, q, k, uav_targets,
            centers, rots, table.shape, table.half, self._radius_sq, self._half_height, table.rho, table.rho_range,
            table.prio, self._axis_body, self._cone_cos, m, 0.0 if ground_down is None else float(ground_down),
            ground_down is not None, range_m, best, best_t,
        )  # fmt: skip
        # a ray whose nearest hit is beyond range (or that hits nothing) reports range, none, -1: target
        # -1 reads the tables' trailing entry
        return RayHits(
            distance_m=best, hit_vec_ned_m=dirs * best[..., None], hit_kind=table.kind[best_t],
            hit_index=table.index[best_t],
        )  # fmt: skip

    def cast_from_uavs(self, pos_ned_m: ArrayLike, rot_ned_body: ArrayLike) -> RayHits:
        """Cast from each UAV's nose with the UAVs themselves as targets (the usual sensor reading).

        pos_ned_m: (N, 3) airframe box centres, NED metres; rot_ned_body: (N, 3, 3).
        """
        pos = np.asarray(pos_ned_m, dtype=float).reshape(-1, 3)
        rot = np.asarray(rot_ned_body, dtype=float).reshape(-1, 3, 3)
        return self.cast(self.world.airframe.nose_ned_m(pos, rot), rot, pos, rot)

    def _fan_boxes(self, origin: FloatArray, rot: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(N, 3) lower and upper corners of the padded axis-aligned box around each UAV's fan, NED m."""
        # the fan's vertices in NED; their bounding box holds every ray segment
        # (N, 3, V); matmul is ~5x faster than einsum here, and the 1 mm pad dwarfs any rounding
        verts = origin[:, :, None] + rot @ self._fan_body_t
        return verts.min(axis=2) - _PAD_M, verts.max(axis=2) + _PAD_M

    def _candidates(self, origin: FloatArray, rot: FloatArray) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """Pairs (UAV, obstacle) whose FCL objects touch the axis-aligned box around the UAV's fan,
        sorted by UAV, then obstacle. FCL is queried for every UAV (the uncached reference path)."""
        n = len(origin)
        self._alloc(n)
        lo, hi = self._fan_boxes(origin, rot)
        sides, centres = hi - lo, 0.5 * (hi + lo)
        for i in range(n):
            geom = self._query_geoms[i]
            geom.side = sides[i]
            geom.computeLocalAABB()
            # identity rotation: FCL then keeps the box's own AABB (a rotated one gets a loose cube)
            self._query_objs[i].setTranslation(centres[i])
        self._query_manager.update()
        q, k = self.world.obstacle_pairs(self._query_manager, self._query_index)
        order = np.lexsort((k, q))
        return q[order], k[order]

    def _cached_pairs(self, origin: FloatArray) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """Every (UAV, obstacle) pair of the per-UAV caches (refreshed where stale), sorted by UAV, then
        obstacle: each UAV's obstacles that touch its cube, which holds every ray it can cast now."""
        n = len(origin)
        self._alloc(n)
        assert self.cache_margin_m is not None
        # NaN references (no cache yet) compare False, so they are stale too
        fresh = np.abs(origin - self._cache_ref).max(axis=1) <= self.cache_margin_m
        if not fresh.all():
            for i in np.flatnonzero(~fresh).tolist():
                self._cube.setTranslation(origin[i])
                self._cache_lists[i] = self.world.obstacles_touching(self._cube)
                self._cache_ref[i] = origin[i]
            counts = [len(c) for c in self._cache_lists]
            self._cache_q = np.repeat(np.arange(n), counts)
            self._cache_k = np.concatenate(self._cache_lists)
        return self._cache_q, self._cache_k

    def _targets(self, n: int) -> _Targets:
        """The per-target tables for N casting UAVs (M obstacles, then N UAVs, then the ground)."""
        if self._table is not None and self._table.n == n:
            return self._table
        m = len(self.world.obstacles)
        af = self.world.airframe
        rho = np.concatenate((self._rho, np.full(n, _sphere_reach(af.bounding_radius_m))))
        shape = np.concatenate((self._shape, np.zeros(n, dtype=np.int8)))  # a UAV is a box
        # the UAVs' half sizes as geometry.ray_box computes them from their size
        half = np.ascontiguousarray(np.concatenate((self._half, np.broadcast_to(0.5 * af.size_body_m, (n, 3)))))
        # target -1 (no hit) reads the trailing entries: HIT_NONE, index -1
        kinds = np.concatenate(([HIT_OBSTACLE] * m, [HIT_UAV] * n, [HIT_GROUND, HIT_NONE])).astype(np.int8)
        index = np.concatenate((np.arange(m), np.arange(n), [-1, -1])).astype(np.int32)
        # exact ties: obstacles by index first, then the ground, then UAVs from the highest index
        prio = np.concatenate((np.arange(m), m + n - np.arange(n), [m])).astype(np.intp)
        self._table = _Targets(
            n=n, rho=rho, rho_range=rho + self.layout.range_m, shape=shape, half=half, kind=kinds, index=index,
            prio=prio,
        )  # fmt: skip
        return self._table


@dataclass(frozen=True, eq=False)
class _Targets:
    """Per-target tables of a cast with N casting UAVs: M obstacles, then the N UAVs, then the ground."""

    n: int
    rho: FloatArray
    """(M + N,) padded bounding-sphere radii, metres."""
    rho_range: FloatArray
    """(M + N,) range + rho: the farthest a target centre can lie along a ray that may hit it, metres."""
    shape: NDArray[np.int8]
    """(M + N,) 0 box (UAVs too), 1 cylinder, 2 sphere."""
    half: FloatArray
    """(M + N, 3) half sizes of the boxes, metres (zeros for other shapes)."""
    kind: NDArray[np.int8]
    """(M + N + 2,) hit kind of each target, the ground (M + N), then HIT_NONE (read by target -1)."""
    index: NDArray[np.int32]
    """(M + N + 2,) hit index of each target (obstacle or UAV index; -1 for the ground and for none)."""
    prio: NDArray[np.intp]
    """(M + N + 1,) tie-break rank (lower wins) between exactly equal distances."""


def _sphere_reach(radius_m: FloatArray | float) -> FloatArray:
    """A bounding radius padded well beyond float rounding of the ray-sphere pre-test (1 mm)."""
    return np.asarray(np.asarray(radius_m, dtype=float) * (1.0 + 1e-9) + 1e-3)


__all__ = ["HIT_GROUND", "HIT_NONE", "HIT_OBSTACLE", "HIT_UAV", "RayHits", "RayLayout", "RaySensor"]
