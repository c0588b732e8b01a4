"""The collision world: static obstacles, the ground and the UAVs' airframes as python-fcl objects.

Frames and units: local NED (north, east, down), metres. A UAV's pose is its position (the centre
of its airframe box) and ``rot_ned_body`` (3, 3), which maps body vectors (x forward, y right,
z down) to NED: R = Rz(yaw) Ry(pitch) Rx(roll).

Every physics step :meth:`World.check` reports UAV-obstacle, UAV-ground and UAV-UAV contacts.
The obstacles live in a static ``fcl.DynamicAABBTreeCollisionManager``; each UAV is an oriented
box (:class:`AirframeShape`) whose FCL objects are created once and moved with ``setTransform``.
When the previous positions are given the check is continuous for translation: it also reports
obstacles and UAVs crossed between the previous and the current position, however fast the UAV
and however thin the obstacle. The broadphase then uses, per UAV, an oriented box enclosing the
whole step; candidate pairs get an exact test against the swept hull (the convex hull of the
airframe box at both ends of the step, an ``fcl.Convex``), and a bisection on that hull finds
the fraction of the step at which the first contact happened. Rotation during one step is
neglected (the box keeps the current orientation along the step). :meth:`World.free_margin_m` says
how far every UAV may move from given positions before any contact is possible, which lets a swarm
skip checks that cannot find anything.

The ground is the plane down = -ground_alt_m; the solid below it is an ``fcl.Halfspace``
(:attr:`World.ground_object`). The per-step ground checks use the equivalent closed form on all
UAVs at once (the lowest point of an oriented box), which is exact and needs no FCL call: FCL's
halfspace distance is not usable (it crashes python-fcl 0.7 for boxes).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import fcl
import numpy as np
from numpy.typing import ArrayLike, NDArray

from flightsim.scenario import ResolvedObstacle, resolve_obstacles

if TYPE_CHECKING:
    from flightsim.scenario import Scenario

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

ContactKind = Literal["obstacle", "ground", "uav"]

# below this step length (metres) a UAV is treated as not moving: the discrete check is exact
_MIN_SWEEP_M = 1e-9
# bisection steps for the time of first contact: 2^-30 of a step (4 nm for a 4 m step)
_TOI_ITERATIONS = 30
# a swept hull is built only if the gap at the start of the step is within the step plus this much
# (a conservative filter: the hull's exact FCL test runs on everything that could touch)
_SWEEP_GAP_SLACK_M = 1e-6
# what free_margin_m keeps between everything: far above float rounding and FCL's tolerances (~1e-6 m)
_FREE_SLACK_M = 1e-3
# |v|_2 <= sqrt(3) |v|_inf; rounded up so the cheap max-norm pre-tests stay conservative after rounding
_SQRT3_UP = 1.7320600


@dataclass(frozen=True)
class AirframeShape:
    """A UAV's collision volume: a box centred on the UAV position, edges along the body axes.

    Defaults are the Aerosonde UAV (span 2.90 m, length 1.7 m, height 0.35 m).
    """

    length_m: float = 1.7
    """Extent along body x (nose to tail), metres."""
    span_m: float = 2.90
    """Extent along body y (wing tip to wing tip), metres."""
    height_m: float = 0.35
    """Extent along body z, metres."""

    def __post_init__(self) -> None:
        if min(self.length_m, self.span_m, self.height_m) <= 0.0:
            raise ValueError(f"airframe dimensions must be positive, got {self}")

    @property
    def size_body_m(self) -> FloatArray:
        """(3,) full edge lengths along body x, y, z, metres."""
        return np.array([self.length_m, self.span_m, self.height_m])

    @property
    def half_extents_body_m(self) -> FloatArray:
        """(3,) half edge lengths along body x, y, z, metres."""
        return 0.5 * self.size_body_m

    @property
    def bounding_radius_m(self) -> float:
        """Radius of the sphere around the box (half its diagonal), metres."""
        return 0.5 * math.sqrt(self.length_m**2 + self.span_m**2 + self.height_m**2)

    @property
    def nose_offset_body_m(self) -> FloatArray:
        """(3,) body-frame offset from the UAV position to the nose (centre of the front face), metres."""
        return np.array([0.5 * self.length_m, 0.0, 0.0])

    def nose_ned_m(self, pos_ned_m: ArrayLike, rot_ned_body: ArrayLike) -> FloatArray:
        """Nose positions (N, 3) NED metres for positions (N, 3) and rotations (N, 3, 3)."""
        pos = np.asarray(pos_ned_m, dtype=float)
        rot = np.asarray(rot_ned_body, dtype=float)
        return np.asarray(pos + rot @ self.nose_offset_body_m)

    def corners_ned_m(self, pos_ned_m: ArrayLike, rot_ned_body: ArrayLike) -> FloatArray:
        """The 8 box corners (..., 8, 3) NED metres for positions (..., 3) and rotations (..., 3, 3)."""
        pos = np.asarray(pos_ned_m, dtype=float)
        rot = np.asarray(rot_ned_body, dtype=float)
        local = _UNIT_CORNERS * self.half_extents_body_m  # (8, 3) body
        return np.asarray(pos[..., None, :] + np.einsum("...ij,kj->...ki", rot, local))


_UNIT_CORNERS = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))


@dataclass(frozen=True, eq=False)
class Contact:
    """One contact found by :meth:`World.check`.

    UAV-UAV contacts are reported once for each of the two UAVs (uav=i, other=j and uav=j,
    other=i), so filtering on ``uav`` gives everything that touched a UAV.
    """

    kind: ContactKind
    """'obstacle', 'ground' or 'uav'."""
    uav: int
    """Index of the UAV in the arrays passed to :meth:`World.check`."""
    other: int
    """Obstacle index (in :attr:`World.obstacles`), the other UAV's index, or -1 for the ground."""
    point_ned_m: FloatArray
    """(3,) contact point, NED metres (for swept contacts: where the first touch happened)."""
    depth_m: float
    """Penetration depth at the current pose, metres (0 for swept contacts: they touch in passing)."""
    swept: bool = False
    """True where the UAV is clear at its current pose but hit something during the step."""
    time_frac: float = 1.0
    """Fraction of the step (0 = previous, 1 = current position) at the first touch; 1 unless swept."""


def _obstacle_geometry(ob: ResolvedObstacle) -> fcl.CollisionGeometry:
    if ob.shape == "box":
        assert ob.size_m is not None
        sx, sy, sz = (float(v) for v in ob.size_m)
        return fcl.Box(sx, sy, sz)
    if ob.shape == "cylinder":
        # FCL's cylinder axis is its local z, centred on the origin: the same as ResolvedObstacle
        return fcl.Cylinder(float(ob.radius_m), float(ob.height_m))
    if ob.shape == "sphere":
        return fcl.Sphere(float(ob.radius_m))
    raise ValueError(f"unknown obstacle shape {ob.shape!r}")


def _half_extent_ned(ob: ResolvedObstacle) -> FloatArray:
    """(3,) half-size of the axis-aligned box around an obstacle, NED metres: |R| @ local half-size."""
    if ob.shape == "sphere":
        return np.full(3, ob.radius_m)
    local = (
        0.5 * np.asarray(ob.size_m) if ob.shape == "box" else np.array([ob.radius_m, ob.radius_m, 0.5 * ob.height_m])
    )
    return np.asarray(np.abs(ob.rot_ned_body) @ local)


def _transform(rot: ArrayLike, pos: ArrayLike) -> fcl.Transform:
    return fcl.Transform(np.asarray(rot, dtype=float), np.asarray(pos, dtype=float))


# --- convex hull of a swept box ------------------------------------------------------------------

_TRIPLES = np.array(list(itertools.combinations(range(16), 3)))


def _hull_faces(points: FloatArray) -> tuple[int, list[int]]:
    """Faces of the convex hull of a few points (V, 3), in fcl.Convex's format (count, flat list).

    Brute force over all triples (V = 16 here): a triple spans a face plane when every point lies
    on one side of it; coplanar points are merged into one polygon ordered around its centroid.
    """
    v = len(points)
    triples = _TRIPLES if v == 16 else np.array(list(itertools.combinations(range(v), 3)))
    scale = float(np.max(np.ptp(points, axis=0)))
    eps = 1e-9 * max(scale, 1.0)
    a, b, c = points[triples[:, 0]], points[triples[:, 1]], points[triples[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    keep = norm > 1e-12 * max(scale, 1.0) ** 2
    n, a = n[keep] / norm[keep, None], a[keep]
    side = np.einsum("tvk,tk->tv", points[None, :, :] - a[:, None, :], n)
    above = np.any(side > eps, axis=1)
    below = np.any(side < -eps, axis=1)
    face = above != below
    # outward normal: away from the points
    n = np.where(above[:, None], -n, n)[face]
    offset = np.einsum("tk,tk->t", n, a[face])
    faces: list[int] = []
    count = 0
    seen: list[tuple[FloatArray, float]] = []
    for normal, off in zip(n, offset, strict=True):
        if any(float(normal @ m) > 1.0 - 1e-9 and abs(off - o) <= eps for m, o in seen):
            continue
        seen.append((normal, float(off)))
        members = np.nonzero(np.abs(points @ normal - off) <= eps)[0]
        # drop coincident points, then order the polygon counter-clockwise seen from outside
        uniq: list[int] = []
        for m in members:
            if all(np.linalg.norm(points[m] - points[u]) > eps for u in uniq):
                uniq.append(int(m))
        centroid = points[uniq].mean(axis=0)
        u_axis = points[uniq[0]] - centroid
        u_axis /= np.linalg.norm(u_axis)
        v_axis = np.cross(normal, u_axis)
        rel = points[uniq] - centroid
        order = np.argsort(np.arctan2(rel @ v_axis, rel @ u_axis))
        faces += [len(uniq), *(uniq[i] for i in order)]
        count += 1
    return count, faces


class _SweptBox:
    """The convex hull of a box translated along a step, as fcl.Convex objects for 0 < s <= 1 of the step."""

    def __init__(self, corners0_ned_m: FloatArray, step_ned_m: FloatArray) -> None:
        self.corners0 = corners0_ned_m
        self.step = step_ned_m
        # the hull's face structure is the same for every s > 0: compute it once at s = 1
        self.num_faces, self.faces = _hull_faces(self._vertices(1.0))

    def _vertices(self, s: float) -> FloatArray:
        return np.vstack([self.corners0, self.corners0 + s * self.step])

    def object(self, s: float) -> fcl.CollisionObject:
        verts = self._vertices(s)
        centre = verts.mean(axis=0)
        # vertices relative to their centroid keep FCL's GJK well conditioned far from the origin
        geom = fcl.Convex(verts - centre, self.num_faces, self.faces)
        return fcl.CollisionObject(geom, _transform(np.eye(3), centre))


def _first_touch(
    swept: _SweptBox, other: fcl.CollisionObject, request: fcl.CollisionRequest
) -> tuple[float, FloatArray] | None:
    """(fraction of the step, contact point) of the first touch of a swept box with ``other``, or None.

    "The hull of the box over [0, s] touches other" is monotone in s, so bisection finds the first s.
    """
    hit, point = _touch(swept.object(1.0), other, request)
    if not hit:
        return None
    lo, hi = 0.0, 1.0
    for _ in range(_TOI_ITERATIONS):
        mid = 0.5 * (lo + hi)
        hit_mid, point_mid = _touch(swept.object(mid), other, request)
        if hit_mid:
            hi, point = mid, point_mid
        else:
            lo = mid
    return hi, point


def _touch(a: fcl.CollisionObject, b: fcl.CollisionObject, request: fcl.CollisionRequest) -> tuple[bool, FloatArray]:
    res = fcl.CollisionResult()
    if fcl.collide(a, b, request, res) and res.contacts:
        return True, np.asarray(res.contacts[0].pos, dtype=float)
    return False, np.zeros(3)


# --- the world -----------------------------------------------------------------------------------


class World:
    """Obstacles, ground and UAV airframes for contact, clearance and ray-candidate queries.

    Build it with :meth:`from_scenario` or directly from resolved obstacles (3D NED) and the
    ground altitude (None for no ground, e.g. a 2D map).
    """

    def __init__(
        self,
        obstacles: Sequence[ResolvedObstacle],
        ground_alt_m: float | None = 0.0,
        airframe: AirframeShape | None = None,
    ) -> None:
        self.obstacles: tuple[ResolvedObstacle, ...] = tuple(obstacles)
        """The static obstacles, 3D NED; contact ``other`` indexes this."""
        self.ground_alt_m: float | None = None if ground_alt_m is None else float(ground_alt_m)
        """Ground altitude above the origin, metres (the plane is at down = -ground_alt_m), or None."""
        self.airframe: AirframeShape = airframe if airframe is not None else AirframeShape()
        """Every UAV's collision box."""

        self._obstacle_geoms = [_obstacle_geometry(ob) for ob in self.obstacles]
        self.obstacle_objects: tuple[fcl.CollisionObject, ...] = tuple(
            fcl.CollisionObject(g, _transform(ob.rot_ned_body, ob.center_ned_m))
            for g, ob in zip(self._obstacle_geoms, self.obstacles, strict=True)
        )
        """One FCL object per obstacle, same order as :attr:`obstacles`."""
        # FCL hands the callbacks fresh wrappers; the geometry (which the contacts carry) identifies them
        self._obstacle_index = {id(g): k for k, g in enumerate(self._obstacle_geoms)}
        self.obstacle_manager = fcl.DynamicAABBTreeCollisionManager()
        """Static broadphase over :attr:`obstacle_objects`."""
        if self.obstacle_objects:
            self.obstacle_manager.registerObjects(list(self.obstacle_objects))
        self.obstacle_manager.setup()
        ext = np.array([_half_extent_ned(ob) for ob in self.obstacles]).reshape(-1, 3)
        centres = np.array([ob.center_ned_m for ob in self.obstacles], dtype=float).reshape(-1, 3)
        self._obstacle_lo: FloatArray = centres - ext
        """(M, 3) lower corners of the obstacles' axis-aligned bounding boxes, NED metres."""
        self._obstacle_hi: FloatArray = centres + ext
        """(M, 3) upper corners of the obstacles' axis-aligned bounding boxes, NED metres."""
        # (3,) corners of the box around all of them (inf, -inf without obstacles)
        self._obstacles_lo = self._obstacle_lo.min(axis=0, initial=np.inf)
        self._obstacles_hi = self._obstacle_hi.max(axis=0, initial=-np.inf)

        self.ground_object: fcl.CollisionObject | None = None
        """The solid below the ground (down >= -ground_alt_m) as an fcl.Halfspace, or None."""
        if self.ground_alt_m is not None:
            # fcl.Halfspace(n, d) is {x : n.x <= d}; n = -down: -z <= alt  <=>  z >= -alt
            self.ground_object = fcl.CollisionObject(
                fcl.Halfspace(np.array([0.0, 0.0, -1.0]), self.ground_alt_m), fcl.Transform()
            )

        self._req_test = fcl.CollisionRequest()  # yes/no, still records the pair's geometries
        self._req_contact = fcl.CollisionRequest(num_max_contacts=1, enable_contact=True)
        self._n_uavs = -1
        self._alloc_uavs(0)
        # a scratch box for one-off tests (the previous pose, the other UAV in a relative sweep)
        self._scratch = fcl.CollisionObject(fcl.Box(*self.airframe.size_body_m), fcl.Transform())
        self._point_probe = fcl.CollisionObject(fcl.Sphere(0.0), fcl.Transform())

    @classmethod
    def from_scenario(cls, scn: Scenario, airframe: AirframeShape | None = None) -> World:
        """The world of a scenario: every obstacle (2D ones as tall prisms), and the ground in 3D worlds."""
        ground = scn.ground.alt_m if (scn.dim == 3 and scn.ground.enabled) else None
        return cls(resolve_obstacles(scn), ground_alt_m=ground, airframe=airframe)

    @property
    def ground_down_m(self) -> float | None:
        """Down coordinate of the ground plane (= -ground_alt_m), metres, or None without ground."""
        return None if self.ground_alt_m is None else -self.ground_alt_m

    # --- UAV objects -----------------------------------------------------------------------------

    def _alloc_uavs(self, n: int) -> None:
        """Create the per-UAV FCL objects once for a fleet of n (again only if n changes)."""
        if n == self._n_uavs:
            return
        size = self.airframe.size_body_m
        # broadphase boxes: the airframe, stretched along the step when sweeping
        self._sweep_geoms = [fcl.Box(*size) for _ in range(n)]
        self._sweep_tfs = [fcl.Transform() for _ in range(n)]
        self._sweep_objs = [fcl.CollisionObject(g, t) for g, t in zip(self._sweep_geoms, self._sweep_tfs, strict=True)]
        self._sweep_index = {id(g): i for i, g in enumerate(self._sweep_geoms)}
        self._sweep_sizes = np.tile(size, (n, 1))
        # exact airframe boxes at the current pose, moved only for candidate pairs
        self._box_tfs = [fcl.Transform() for _ in range(n)]
        self._box_objs = [fcl.CollisionObject(fcl.Box(*size), t) for t in self._box_tfs]
        self.uav_manager = fcl.DynamicAABBTreeCollisionManager()
        """Broadphase over the UAVs' (swept) boxes, refitted every :meth:`check`."""
        if n:
            self.uav_manager.registerObjects(self._sweep_objs)
        self.uav_manager.setup()
        self._pairs_iu, self._pairs_ju = np.triu_indices(n, 1)
        self._n_uavs = n
        # conservative-advancement references (see _obstacles_possible); a -inf margin forces a refresh
        self._ob_ref_pos = np.zeros((n, 3))
        self._ob_ref_dist = np.full(n, -np.inf)
        self._uav_ref_pos: FloatArray | None = None
        self._uav_ref_sep = 0.0
        self._ob_ref_min = -math.inf  # min(_ob_ref_dist): the fleet's smallest margin, for the pre-test

    def _place_box(self, i: int, pos: FloatArray, rot: FloatArray) -> fcl.CollisionObject:
        tf = self._box_tfs[i]
        tf.setRotation(rot)
        tf.setTranslation(pos)
        obj = self._box_objs[i]
        obj.setTransform(tf)
        return obj

    def _place_scratch(self, pos: FloatArray, rot: FloatArray) -> fcl.CollisionObject:
        self._scratch.setTransform(_transform(rot, pos))
        return self._scratch

    # --- broadphase --------------------------------------------------------------------------------

    def obstacle_pairs(
        self, query_manager: fcl.DynamicAABBTreeCollisionManager, query_index: Mapping[int, int]
    ) -> tuple[IntArray, IntArray]:
        """Pairs (query index (P,), obstacle index (P,)) whose FCL objects intersect.

        ``query_index`` maps ``id(geometry)`` of each query object to its index: FCL's callback
        only gives the geometries back. The FCL trees prune by AABB, then an exact FCL test
        (boolean, no contact data) runs on the surviving pairs.
        """
        q_out: list[int] = []
        k_out: list[int] = []
        if not self.obstacle_objects or query_manager.size() == 0:
            return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
        obstacle_index = self._obstacle_index
        req = self._req_test

        def callback(o1: fcl.CollisionObject, o2: fcl.CollisionObject, _: Any) -> bool:
            res = fcl.CollisionResult()
            if fcl.collide(o1, o2, req, res) and res.contacts:
                c = res.contacts[0]
                g1, g2 = id(c.o1), id(c.o2)
                if g1 in obstacle_index:
                    k_out.append(obstacle_index[g1])
                    q_out.append(query_index[g2])
                else:
                    k_out.append(obstacle_index[g2])
                    q_out.append(query_index[g1])
            return False

        self.obstacle_manager.collide(query_manager, None, callback)
        return np.asarray(q_out, dtype=np.intp), np.asarray(k_out, dtype=np.intp)

    def obstacles_touching(self, query: fcl.CollisionObject) -> IntArray:
        """Indices (ascending) of the obstacles whose FCL objects intersect one query object.

        The obstacle tree prunes by AABB, then the exact FCL test (boolean) runs on the survivors.
        """
        if not self.obstacle_objects:
            return np.zeros(0, dtype=np.intp)
        obstacle_index = self._obstacle_index
        req = self._req_test
        out: list[int] = []

        def callback(o1: fcl.CollisionObject, o2: fcl.CollisionObject, _: Any) -> bool:
            res = fcl.CollisionResult()
            if fcl.collide(o1, o2, req, res) and res.contacts:
                c = res.contacts[0]
                g1 = id(c.o1)
                out.append(obstacle_index[g1] if g1 in obstacle_index else obstacle_index[id(c.o2)])
            return False

        self.obstacle_manager.collide(query, None, callback)
        return np.asarray(sorted(out), dtype=np.intp)

    # --- the per-step check ------------------------------------------------------------------------

    def check(
        self,
        pos_ned_m: ArrayLike,
        rot_ned_body: ArrayLike | Callable[[], ArrayLike],
        prev_pos_ned_m: ArrayLike | None = None,
    ) -> list[Contact]:
        """Every contact of N UAVs at their current poses, and along the last step if prev is given.

        pos_ned_m: (N, 3) UAV positions (airframe box centres), NED metres.
        rot_ned_body: (N, 3, 3) body-to-NED rotations, or a function of no arguments returning them:
            it is called only when the broadphase finds that some contact is possible, which saves
            computing the rotations on the (usual) steps where every UAV is clear of everything.
        prev_pos_ned_m: (N, 3) positions at the previous step, or None for a discrete check.

        Returns obstacle contacts (sorted by UAV, then obstacle), then ground contacts, then UAV-UAV
        contacts (both UAVs of a pair). A UAV touching something at its current pose gives a
        contact with its penetration depth; one that is clear now but crossed something during the
        step gives a ``swept`` contact at the first touch. The step is the closed segment, so a
        contact at the previous pose that has been left since is reported again (time_frac 0).
        UAV-UAV sweeps use the relative motion of the pair, both moving linearly.
        """
        pos = np.asarray(pos_ned_m, dtype=float).reshape(-1, 3)
        n = len(pos)
        rot: FloatArray | None = None
        if not callable(rot_ned_body):
            rot = self._rotations(rot_ned_body, n)
        if prev_pos_ned_m is None:
            step = np.zeros_like(pos)
        else:
            prev = np.asarray(prev_pos_ned_m, dtype=float).reshape(-1, 3)
            if prev.shape != pos.shape:
                raise ValueError(f"expected prev_pos_ned_m of shape {pos.shape}, got {prev.shape}")
            step = pos - prev
        start = pos - step
        self._alloc_uavs(n)
        if not n:
            return []
        obstacles = bool(self.obstacle_objects) and self._obstacles_possible(pos, start)
        # the lowest point of a box is at most its bounding radius below the centre (rows of R are unit)
        ground = self.ground_alt_m is not None and (
            float(pos[:, 2].max()) + self.airframe.bounding_radius_m + 1e-6 >= -self.ground_alt_m
        )
        uavs = n > 1 and self._uavs_possible(pos, start, step)
        if not (obstacles or ground or uavs):
            return []
        if rot is None:
            rot = self._rotations(rot_ned_body() if callable(rot_ned_body) else rot_ned_body, n)
        contacts: list[Contact] = []
        if obstacles:
            contacts += self._obstacle_contacts(pos, rot, step)
        if ground:
            contacts += self._ground_contacts(pos, rot)
        if uavs:
            contacts += self._uav_contacts(pos, rot, start, step)
        return contacts

    @staticmethod
    def _rotations(rot_ned_body: ArrayLike, n: int) -> FloatArray:
        rot = np.asarray(rot_ned_body, dtype=float).reshape(-1, 3, 3)
        if rot.shape[0] != n:
            raise ValueError(f"expected {n} rotations, got {rot.shape[0]}")
        return rot

    # Conservative advancement as the broadphase of the per-step check: at a reference position
    # each UAV's distance to the nearest obstacle bounding box (and the fleet's smallest
    # separation) is known; by the triangle inequality no contact is possible while the UAVs have
    # moved less than that margin from their references, whatever the call sequence. Most steps
    # then cost two vector norms; the FCL tests run only when a margin is used up.

    def _obstacles_possible(self, pos: FloatArray, start: FloatArray) -> bool:
        """True if some UAV's swept bounding sphere may touch an obstacle's bounding box."""
        reach = self.airframe.bounding_radius_m * (1.0 + 1e-9) + 1e-9
        ref = self._ob_ref_pos
        # cheap pre-test on the fleet's smallest margin and largest max-norm move: when it passes,
        # the per-UAV test below would find no UAV out of margin (and refresh nothing) either
        if self._ob_ref_min > reach:
            moved_inf = max(float(np.abs(pos - ref).max()), float(np.abs(start - ref).max()))
            if self._ob_ref_min - _SQRT3_UP * moved_inf > reach:
                return False
        moved = np.maximum(_norm3(pos - self._ob_ref_pos), _norm3(start - self._ob_ref_pos))
        low = self._ob_ref_dist - moved
        need = low <= reach
        if not need.any():
            return False
        # refresh the references of the UAVs that used up their margin, at their current position
        self._ob_ref_pos[need] = pos[need]
        self._ob_ref_dist[need] = self._aabb_distance(pos[need])
        self._ob_ref_min = float(self._ob_ref_dist.min())
        low[need] = self._ob_ref_dist[need] - _norm3(pos[need] - start[need])
        return bool((low <= reach).any())

    def _aabb_distance(self, points: FloatArray) -> FloatArray:
        """(K,) distance from points (K, 3) to the nearest obstacle bounding box, metres (0 inside)."""
        gap = np.maximum(self._obstacle_lo[None] - points[:, None, :], points[:, None, :] - self._obstacle_hi[None])
        return np.asarray(_norm3(np.maximum(gap, 0.0)).min(axis=1))

    def _uavs_possible(self, pos: FloatArray, start: FloatArray, step: FloatArray) -> bool:
        """True if two UAVs' swept bounding spheres may touch."""
        reach = 2.0 * self.airframe.bounding_radius_m * (1.0 + 1e-9) + 1e-9
        ref = self._uav_ref_pos
        if ref is not None:
            # max-norm pre-test first: it implies the Euclidean test below, without the norms
            moved_inf = max(float(np.abs(pos - ref).max()), float(np.abs(start - ref).max()))
            if self._uav_ref_sep - 2.0 * _SQRT3_UP * moved_inf > reach:
                return False
            moved = max(float(_norm3(pos - ref).max()), float(_norm3(start - ref).max()))
            if self._uav_ref_sep - 2.0 * moved > reach:
                return False
        self._uav_ref_pos = pos.copy()
        d = _norm3(pos[self._pairs_iu] - pos[self._pairs_ju])
        self._uav_ref_sep = float(d.min())
        return self._uav_ref_sep - 2.0 * float(_norm3(step).max()) <= reach

    def _obstacle_contacts(self, pos: FloatArray, rot: FloatArray, step: FloatArray) -> list[Contact]:
        half = self.airframe.half_extents_body_m
        step_body = np.einsum("nji,nj->ni", rot, step)  # R^T step
        # a box in the body frame that holds the airframe over the whole step
        sizes = 2.0 * half + np.abs(step_body)
        centres = pos - 0.5 * step
        resized = np.any(sizes != self._sweep_sizes, axis=1)
        for i in range(len(pos)):
            if resized[i]:
                geom = self._sweep_geoms[i]
                geom.side = sizes[i]
                geom.computeLocalAABB()
            tf = self._sweep_tfs[i]
            tf.setRotation(rot[i])
            tf.setTranslation(centres[i])
            self._sweep_objs[i].setTransform(tf)
        self._sweep_sizes = sizes
        self.uav_manager.update()
        q, k = self.obstacle_pairs(self.uav_manager, self._sweep_index)
        contacts: list[Contact] = []
        for i, j in sorted(zip(q.tolist(), k.tolist(), strict=True)):
            other = self.obstacle_objects[j]
            res = fcl.CollisionResult()
            if fcl.collide(self._place_box(i, pos[i], rot[i]), other, self._req_contact, res) and res.contacts:
                c = res.contacts[0]
                contacts.append(Contact("obstacle", i, j, _frozen(c.pos), float(max(c.penetration_depth, 0.0))))
                continue
            if np.linalg.norm(step[i]) <= _MIN_SWEEP_M:
                continue
            start = pos[i] - step[i]
            hit0, point0 = _touch(self._place_scratch(start, rot[i]), other, self._req_contact)
            if hit0:
                t, point = 0.0, point0
            else:
                # a box translated by s cannot touch what is farther than |s| away: skip the hull
                gap0 = self._obstacle_gap(j, start, rot[i])
                if gap0 is not None and gap0 > float(np.linalg.norm(step[i])) + _SWEEP_GAP_SLACK_M:
                    continue
                swept = _SweptBox(self.airframe.corners_ned_m(start, rot[i]), step[i])
                found = _first_touch(swept, other, self._req_contact)
                if found is None:
                    continue
                t, point = found
            contacts.append(Contact("obstacle", i, j, _frozen(point), 0.0, swept=True, time_frac=t))
        return contacts

    def _obstacle_gap(self, j: int, pos: FloatArray, rot: FloatArray) -> float | None:
        """Distance between the airframe box at (pos (3,), rot (3, 3)) and obstacle j, metres, when it
        has a closed form (boxes, spheres; the box must not overlap it); None for cylinders."""
        ob = self.obstacles[j]
        half = self.airframe.half_extents_body_m
        if ob.shape == "box":
            assert ob.size_m is not None
            return float(box_box_gap(pos, rot, half, ob.center_ned_m, ob.rot_ned_body, 0.5 * np.asarray(ob.size_m)))
        if ob.shape == "sphere":
            q = rot.T @ (np.asarray(ob.center_ned_m, dtype=float) - pos)  # the centre in the body frame
            return float(np.linalg.norm(q - np.clip(q, -half, half))) - float(ob.radius_m)
        return None

    def _ground_contacts(self, pos: FloatArray, rot: FloatArray) -> list[Contact]:
        assert self.ground_alt_m is not None
        ground_down = -self.ground_alt_m
        half = self.airframe.half_extents_body_m
        # the lowest point of an oriented box: centre + sum_k sign(R[2,k]) h_k R[:,k]
        low = pos[:, 2] + np.abs(rot[:, 2, :]) @ half
        hit = np.nonzero(low >= ground_down)[0]
        contacts: list[Contact] = []
        for i in hit.tolist():
            # the deepest point (the centre of the lowest face or edge when one is level)
            r2 = rot[i, 2, :]
            point = pos[i] + rot[i] @ (np.where(np.abs(r2) > 1e-9, np.sign(r2), 0.0) * half)
            point[2] = ground_down + 0.0  # on the plane, under the deepest point
            contacts.append(Contact("ground", i, -1, _frozen(point), float(low[i] - ground_down)))
        # the lowest point moves linearly along a step, so the current pose decides ground contact
        return contacts

    def _uav_contacts(self, pos: FloatArray, rot: FloatArray, start: FloatArray, step: FloatArray) -> list[Contact]:
        iu, ju = self._pairs_iu, self._pairs_ju
        # pre-filter on the bounding spheres: closest approach of the centres during the step
        rel0 = start[iu] - start[ju]
        relv = step[iu] - step[ju]
        vv = np.einsum("pk,pk->p", relv, relv)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(vv > 0.0, -np.einsum("pk,pk->p", rel0, relv) / vv, 0.0)
        t = np.clip(t, 0.0, 1.0)
        closest = _norm3(rel0 + t[:, None] * relv)
        near = np.nonzero(closest <= 2.0 * self.airframe.bounding_radius_m * (1.0 + 1e-9))[0]
        contacts: list[Contact] = []
        for p in near.tolist():
            i, j = int(iu[p]), int(ju[p])
            res = fcl.CollisionResult()
            a = self._place_box(i, pos[i], rot[i])
            b = self._place_box(j, pos[j], rot[j])
            if fcl.collide(a, b, self._req_contact, res) and res.contacts:
                c = res.contacts[0]
                point, depth = _frozen(c.pos), float(max(c.penetration_depth, 0.0))
                contacts += [Contact("uav", i, j, point, depth), Contact("uav", j, i, point, depth)]
                continue
            if np.linalg.norm(relv[p]) <= _MIN_SWEEP_M:
                continue
            # relative motion: UAV j held at its start, UAV i moving by step_i - step_j
            other = self._place_scratch(start[j], rot[j])
            start_i = fcl.CollisionObject(fcl.Box(*self.airframe.size_body_m), _transform(rot[i], start[i]))
            hit0, point0 = _touch(start_i, other, self._req_contact)
            if hit0:
                frac, point_rel = 0.0, point0
            else:
                # the relative sweep cannot reach the other box if their gap exceeds the relative step
                half = self.airframe.half_extents_body_m
                gap0 = float(box_box_gap(start[i], rot[i], half, start[j], rot[j], half))
                if gap0 > float(np.linalg.norm(relv[p])) + _SWEEP_GAP_SLACK_M:
                    continue
                swept = _SweptBox(self.airframe.corners_ned_m(start[i], rot[i]), relv[p])
                found = _first_touch(swept, other, self._req_contact)
                if found is None:
                    continue
                frac, point_rel = found
            point = _frozen(point_rel + frac * step[j])
            contacts += [
                Contact("uav", i, j, point, 0.0, swept=True, time_frac=frac),
                Contact("uav", j, i, point, 0.0, swept=True, time_frac=frac),
            ]
        return contacts

    def free_margin_m(self, pos_ned_m: ArrayLike) -> float:
        """How far every UAV may move from pos_ned_m with no contact possible, metres (<= 0: none).

        pos_ned_m: (N, 3) UAV positions, NED metres. While each UAV stays within this distance of
        its position here (each independently, in any direction, along any path), :meth:`check`
        finds nothing: every airframe box then keeps more than ``_FREE_SLACK_M`` from every
        obstacle's bounding box, from the ground and from every other airframe. A conservative
        lower bound from the airframes' bounding spheres (the same bounds as check's broadphase).
        """
        pos = np.asarray(pos_ned_m, dtype=float).reshape(-1, 3)
        n = len(pos)
        r = self.airframe.bounding_radius_m
        margin = math.inf
        if not n:
            return margin
        if self.ground_alt_m is not None:
            margin = min(margin, -self.ground_alt_m - float(pos[:, 2].max()) - r)
        if n > 1:
            iu, ju = self._pairs_iu, self._pairs_ju
            if n != self._n_uavs:
                iu, ju = np.triu_indices(n, 1)
            # two UAVs that each moved less than the margin have centres at least 2 r + slack apart
            margin = min(margin, 0.5 * float(_norm3(pos[iu] - pos[ju]).min()) - r)
        if self.obstacle_objects:
            # the box around every obstacle box is nearer than any of them: the exact distances are
            # needed only for the UAVs it does not already keep beyond the other margins
            gap = np.maximum(np.maximum(self._obstacles_lo - pos, pos - self._obstacles_hi), 0.0)
            near = np.flatnonzero(_norm3(gap) - r < margin)
            if len(near):
                margin = min(margin, float(self._aabb_distance(pos[near]).min()) - r)
        return margin - _FREE_SLACK_M

    # --- distances ---------------------------------------------------------------------------------

    def clearance(self, pos_ned_m: ArrayLike, rot_ned_body: ArrayLike | None = None) -> FloatArray:
        """Distance (N,) from each UAV to the nearest obstacle or the ground, metres (0 in contact).

        pos_ned_m: (N, 3) NED metres. Without rot_ned_body the UAVs are points (exact: FCL's
        sphere-shape distances are closed forms). With (N, 3, 3) rotations they are their airframe
        boxes: box obstacles then use an exact closed form (FCL's GJK box-box distance is wrong
        for parallel faces, fcl issue #508), spheres FCL's closed form, cylinders FCL's GJK
        (within about 1e-5 m). The obstacle tree prunes by AABB; the ground is the closed form.
        inf where there is nothing at all.
        """
        pos = np.asarray(pos_ned_m, dtype=float).reshape(-1, 3)
        rot = None if rot_ned_body is None else np.asarray(rot_ned_body, dtype=float).reshape(-1, 3, 3)
        out = np.full(len(pos), np.inf)
        if self.obstacle_objects:
            for i in range(len(pos)):
                if rot is None:
                    self._point_probe.setTranslation(pos[i])
                    out[i] = self._nearest_obstacle(self._point_probe, None)
                else:
                    out[i] = self._nearest_obstacle(self._place_scratch(pos[i], rot[i]), (pos[i], rot[i]))
        if self.ground_alt_m is not None:
            low = pos[:, 2] if rot is None else pos[:, 2] + np.abs(rot[:, 2, :]) @ self.airframe.half_extents_body_m
            out = np.minimum(out, np.maximum(-self.ground_alt_m - low, 0.0))
        return out

    def _nearest_obstacle(self, probe: fcl.CollisionObject, pose: tuple[FloatArray, FloatArray] | None) -> float:
        """Distance from probe (a point, or the airframe box at pose) to the nearest obstacle, >= 0."""
        obstacles, index = self.obstacles, self._obstacle_index
        half = self.airframe.half_extents_body_m
        request = fcl.DistanceRequest()
        best = [math.inf]

        def callback(o1: fcl.CollisionObject, o2: fcl.CollisionObject, _: Any) -> tuple[bool, float]:
            res = fcl.DistanceResult()
            d = float(fcl.distance(o1, o2, request, res))
            k = index.get(id(res.o1), index.get(id(res.o2)))
            if pose is not None and k is not None and obstacles[k].shape == "box":
                ob = obstacles[k]
                assert ob.size_m is not None
                touching = fcl.collide(o1, o2, self._req_test, fcl.CollisionResult()) > 0
                d = (
                    0.0
                    if touching
                    else float(box_box_gap(pose[0], pose[1], half, ob.center_ned_m, ob.rot_ned_body, 0.5 * ob.size_m))
                )
            best[0] = min(best[0], max(d, 0.0))
            return best[0] <= 0.0, best[0]

        self.obstacle_manager.distance(probe, None, callback)
        return best[0]

    def min_separation(self, pos_ned_m: ArrayLike, rot_ned_body: ArrayLike | None = None) -> FloatArray:
        """Distance (N,) from each UAV to the nearest other UAV, metres; inf for a lone UAV.

        Without rot_ned_body: centre-to-centre distances. With (N, 3, 3) rotations: the gap
        between airframe boxes (0 in contact; FCL's exact box-box test for overlap, the closed
        form :func:`box_box_gap` otherwise), computed only for the neighbours that can be nearest.
        """
        pos = np.asarray(pos_ned_m, dtype=float).reshape(-1, 3)
        n = len(pos)
        if n < 2:
            return np.full(n, np.inf)
        centre = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
        np.fill_diagonal(centre, np.inf)
        nearest = centre.min(axis=1)
        if rot_ned_body is None:
            return np.asarray(nearest)
        rot = np.asarray(rot_ned_body, dtype=float).reshape(-1, 3, 3)
        # box gap >= centre distance - 2 r, and <= the gap to the centre-nearest neighbour
        slack = 2.0 * self.airframe.bounding_radius_m
        i, j = np.nonzero((centre <= nearest[:, None] + slack) & (np.arange(n)[:, None] < np.arange(n)[None, :]))
        i2, j2 = np.nonzero((centre <= nearest[None, :] + slack) & (np.arange(n)[:, None] < np.arange(n)[None, :]))
        pairs = np.unique(np.concatenate([np.stack([i, j], 1), np.stack([i2, j2], 1)]), axis=0)
        half = self.airframe.half_extents_body_m
        a, b = pairs[:, 0], pairs[:, 1]
        gap = box_box_gap(pos[a], rot[a], half, pos[b], rot[b], half)
        self._alloc_uavs(n)
        # overlapping boxes have centres within 2 r; FCL's box-box collision test is exact (SAT)
        for p in np.nonzero(centre[a, b] <= slack)[0].tolist():
            oa = self._place_box(int(a[p]), pos[a[p]], rot[a[p]])
            ob = self._place_box(int(b[p]), pos[b[p]], rot[b[p]])
            if fcl.collide(oa, ob, self._req_test, fcl.CollisionResult()):
                gap[p] = 0.0
        out = np.full(n, np.inf)
        np.minimum.at(out, a, gap)
        np.minimum.at(out, b, gap)
        return out


_EDGES = np.array(
    [(u, v) for u in range(8) for v in range(u + 1, 8) if np.sum(_UNIT_CORNERS[u] != _UNIT_CORNERS[v]) == 1]
)


def box_box_gap(
    center_a: ArrayLike,
    rot_a: ArrayLike,
    half_a: ArrayLike,
    center_b: ArrayLike,
    rot_b: ArrayLike,
    half_b: ArrayLike,
) -> FloatArray:
    """Euclidean distance between two separated oriented boxes (closed form), metres; vectorised.

    centre (..., 3) NED, rot (..., 3, 3) box-to-NED, half (..., 3) half edge lengths. The closest
    points of two disjoint convex polyhedra are a vertex and the other solid, or two edges: this
    is the minimum over the 16 vertex-box and 144 edge-edge distances. Overlapping boxes give a
    meaningless value >= 0: test overlap first (e.g. fcl.collide, exact for boxes).
    """
    ca, ra, ha = (np.asarray(v, dtype=float) for v in (center_a, rot_a, half_a))
    cb, rb, hb = (np.asarray(v, dtype=float) for v in (center_b, rot_b, half_b))
    va = ca[..., None, :] + np.einsum("...ij,...kj->...ki", ra, _UNIT_CORNERS * ha[..., None, :])  # (..., 8, 3)
    vb = cb[..., None, :] + np.einsum("...ij,...kj->...ki", rb, _UNIT_CORNERS * hb[..., None, :])

    def point_box(v: FloatArray, c: FloatArray, r: FloatArray, h: FloatArray) -> FloatArray:
        q = np.einsum("...ji,...kj->...ki", r, v - c[..., None, :])  # R^T (v - c)
        return np.asarray(np.linalg.norm(q - np.clip(q, -h[..., None, :], h[..., None, :]), axis=-1).min(axis=-1))

    d_vertex = np.minimum(point_box(va, cb, rb, hb), point_box(vb, ca, ra, ha))
    # every edge of A against every edge of B: (..., 12, 1) x (..., 1, 12)
    p1, q1 = va[..., _EDGES[:, 0], None, :], va[..., _EDGES[:, 1], None, :]
    p2, q2 = vb[..., None, _EDGES[:, 0], :], vb[..., None, _EDGES[:, 1], :]
    d_edge = _segment_distance(p1, q1, p2, q2).min(axis=(-1, -2))
    return np.asarray(np.minimum(d_vertex, d_edge))


def _segment_distance(p1: FloatArray, q1: FloatArray, p2: FloatArray, q2: FloatArray) -> FloatArray:
    """Distance between segments p1-q1 and p2-q2 (broadcast, (..., 3)); Ericson's closest-point method."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.einsum("...k,...k->...", d1, d1)
    e = np.einsum("...k,...k->...", d2, d2)
    f = np.einsum("...k,...k->...", d2, r)
    c = np.einsum("...k,...k->...", d1, r)
    b = np.einsum("...k,...k->...", d1, d2)
    denom = a * e - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        # parallel segments: any s works, start from s = 0
        s = np.where(denom > 1e-12 * a * e, np.clip((b * f - c * e) / denom, 0.0, 1.0), 0.0)
        t = (b * s + f) / e
        s = np.where(t < 0.0, np.clip(-c / a, 0.0, 1.0), np.where(t > 1.0, np.clip((b - c) / a, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    diff = (p1 + s[..., None] * d1) - (p2 + t[..., None] * d2)
    return np.asarray(np.linalg.norm(diff, axis=-1))


def _norm3(v: FloatArray) -> FloatArray:
    """np.linalg.norm(v, axis=-1) for a last axis of length 3, bitwise (numpy sums three squares as
    (x0 + x1) + x2), without numpy's slow reduction over a short last axis."""
    sq = v * v
    return np.asarray(np.sqrt((sq[..., 0] + sq[..., 1]) + sq[..., 2]))


def _frozen(v: ArrayLike) -> FloatArray:
    a = np.array(v, dtype=float)
    a.setflags(write=False)
    return a


__all__ = ["AirframeShape", "Contact", "ContactKind", "World", "box_box_gap"]
