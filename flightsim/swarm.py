"""N JSBSim aircraft stepped in lockstep, with collisions every physics step and sensors per control step.

``Swarm`` holds the parts (one :class:`Aircraft` per UAV, the :class:`World`, the :class:`RaySensor`
and the :class:`SwarmSensors`) and advances them together: each :meth:`Swarm.step` is one control
period of ``physics_hz / control_hz`` physics steps. Collisions are checked after every physics step
(swept, so nothing tunnels); rays and sensor readings are produced once per control step. A UAV
that touches anything is marked crashed and frozen where it hit. Deterministic for a seed.

Per physics step the swarm runs each FDM and reads its six pose properties; the collision and
boundary check runs only when something could have happened since the last one: a check also
takes the fleet's free margin (:meth:`World.free_margin_m` and the distance to the world's bounds),
and a cheap bound on every UAV's motion since then, from its raw geodetic pose, says when that
margin may be used up (see :meth:`Swarm.step`). The results are bit for bit those of a check on
every physics step.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import jsbsim
import numba
import numpy as np
from numpy.typing import NDArray

from flightsim.aircraft import (
    KIN_AIRSPEED_FT_S,
    KIN_BODY_RATES_RAD_S,
    KIN_COLUMNS,
    KIN_FORCE_BODY_LBF,
    KIN_MASS_SLUG,
    KIN_VEL_NED_FT_S,
    POSE_ALT_FT,
    POSE_COLUMNS,
    POSE_EULER_RAD,
    Aircraft,
    AircraftError,
    AircraftState,
)
from flightsim.constants import G_M_S2, KG_PER_SLUG, M_PER_FT, N_PER_LBF
from flightsim.geodesy import GeodeticOrigin
from flightsim.geometry import rotations_ned_from_body
from flightsim.rays import RayHits, RayLayout, RaySensor
from flightsim.scenario import Scenario, start_poses, to3
from flightsim.sensors import SensorReadings, SwarmSensors
from flightsim.world import Contact, World

FloatArray = NDArray[np.float64]
EventKind = Literal["collision", "out_of_bounds"]

Controls = FloatArray
"""(N, 4) normalised commands per UAV: aileron, elevator, rudder in [-1, 1], throttle in [0, 1]."""
Controller = Callable[["Swarm"], Controls]
"""Called before every physics step with the swarm; returns (N, 4) controls (an inner loop)."""


class InnerLoop(Protocol):
    """An inner loop the swarm runs itself before every physics step: cheaper than a :data:`Controller`.

    The swarm reads :attr:`properties` of every aircraft in the same pass as its poses, right after
    each aircraft's physics step (and once before the first), and calls :meth:`commands` with them.
    E.g. :class:`flightsim.hold_bank.AttitudeSpeedHolds`.
    """

    properties: tuple[str, ...]
    """JSBSim properties read of each aircraft (JSBSim units)."""

    def commands(self, values: FloatArray, flying: NDArray[np.bool_]) -> Controls:
        """values (N, K) of :attr:`properties` now; flying (N,) the UAVs about to be stepped (do not
        keep it: the swarm changes it in place). Returns (N, 4) controls; only flying rows are sent,
        checked and clipped as :meth:`Swarm.set_controls` would have them."""
        ...

_HUGE = 1e300  # |sum of a UAV's four commands| below this: all four are finite (the common, fast case)
_N_MAX_M = 6399593.7  # WGS-84 a^2 / b (6399593.626 m), rounded up: the largest radius of curvature
_RAD_PER_DEG = math.pi / 180.0
_BOUND_SLACK_M = 1e-3  # kept from the world bounds' margin: float rounding of the NED conversion is ~1e-8 m
_FREE_MIN_RUN = 8  # a free margin that lasted fewer physics steps than this makes the next one wait
_FREE_MAX_WAIT = 64  # the longest wait, physics steps, before another free margin is taken


@numba.njit(cache=True, nogil=True)
def _clip_commands(c: FloatArray, flying: NDArray[np.bool_], out: FloatArray) -> bool:
    """Swarm._commands' test and clipping of the flying rows of c (N, 4) into out, bit for bit; False
    (out partly written) if a flying row fails the test (a non-finite or huge command)."""
    for i in range(c.shape[0]):
        if not flying[i]:
            continue
        a, e, r, t = c[i, 0], c[i, 1], c[i, 2], c[i, 3]
        s = ((a + e) + r) + t
        if not -_HUGE < s < _HUGE:
            return False
        out[i, 0] = a if -1.0 < a < 1.0 else (1.0 if a >= 1.0 else -1.0)
        out[i, 1] = e if -1.0 < e < 1.0 else (1.0 if e >= 1.0 else -1.0)
        out[i, 2] = r if -1.0 < r < 1.0 else (1.0 if r >= 1.0 else -1.0)
        out[i, 3] = t if 0.0 < t < 1.0 else (1.0 if t >= 1.0 else 0.0)
    return True


@numba.njit(cache=True, nogil=True)
def _within_margin(raw: FloatArray, ref: FloatArray, h_max_m: float, margin_m: float) -> bool:
    """Swarm._within_free_margin's test of raw poses (N, 6) against the reference ref (N, 6), in one call:
    the per-column maxima of |raw - ref| (a NaN anywhere fails), then the bound, bit for bit as
    ``np.abs(raw - ref).max(axis=0)`` and the float arithmetic of the Python version give it."""
    d = [0.0] * 6
    for j in range(6):
        m = abs(raw[0, j] - ref[0, j])
        for i in range(1, raw.shape[0]):
            v = abs(raw[i, j] - ref[i, j])
            if v > m or v != v:
                m = v
            if m != m:
                return False
        if m != m:
            return False
        d[j] = m
    dh_m = d[2] * M_PER_FT
    h = h_max_m + dh_m
    reach = dh_m + (_N_MAX_M + (h if h > 0.0 else 0.0)) * _RAD_PER_DEG * (d[0] + d[1])
    return reach < margin_m and -_HUGE < d[3] + d[4] + d[5] < _HUGE


def _parked() -> bool:
    """The step function of an aircraft that is not stepped (crashed or parked)."""
    return True


def _checked_advance(ac: Aircraft) -> Callable[[], bool]:
    """The step function of an aircraft whose simulation failed: Aircraft.advance, which raises."""

    def run() -> bool:
        ac.advance()
        return True

    return run


@dataclass(frozen=True)
class SwarmEvent:
    """Something that happened to one UAV."""

    time_s: float
    """Simulation time, seconds."""
    uav: int
    """Index of the UAV."""
    kind: EventKind
    """'collision' (the UAV crashed) or 'out_of_bounds' (it left the world's bounds or ceiling)."""
    detail: str
    """Readable description, e.g. 'obstacle 3 (box)', 'ground', 'UAV 2'."""
    contact: Contact | None = None
    """The contact behind a collision (indices in it are fleet indices)."""


NORTH, EAST, DOWN = 0, 1, 2
"""Columns of SwarmTruth's (N, 3) NED arrays (pos_ned_m, vel_ned_m_s)."""
ROLL, PITCH, YAW = 0, 1, 2
"""Columns of SwarmTruth.euler_rad (N, 3)."""


@dataclass(frozen=True)
class SwarmTruth:
    """True state of every UAV at one instant (N UAVs; crashed ones frozen where they hit)."""

    time_s: float
    pos_ned_m: FloatArray
    """(N, 3) airframe centre, local NED metres."""
    vel_ned_m_s: FloatArray
    """(N, 3) ground velocity, NED m/s (zero once crashed)."""
    euler_rad: FloatArray
    """(N, 3) roll, pitch, yaw, rad."""
    rot_ned_body: FloatArray
    """(N, 3, 3) body-to-NED rotations."""
    body_rates_rad_s: FloatArray
    """(N, 3) p, q, r, rad/s."""
    specific_force_body_m_s2: FloatArray
    """(N, 3) what an ideal accelerometer reads, body axes, m/s^2."""
    airspeed_m_s: FloatArray
    """(N,) true airspeed, m/s."""
    alive: NDArray[np.bool_]
    """(N,) False once a UAV has crashed."""


@dataclass(frozen=True)
class SwarmStep:
    """What one control step produced."""

    truth: SwarmTruth
    """True state at the end of the step."""
    readings: SensorReadings
    """Noisy sensor readings at the end of the step."""
    rays: RayHits
    """Ray hits at the end of the step (crashed UAVs' rays are cast too, from where they lie)."""
    contacts: list[Contact] = field(default_factory=list)
    """Every contact found during the step's physics steps (fleet indices)."""
    events: list[SwarmEvent] = field(default_factory=list)
    """Collisions and boundary exits during the step."""


class Swarm:
    """N aircraft of a scenario stepped in lockstep; see the module docstring."""

    def __init__(self, scenario: Scenario, count: int | None = None, seed: int | None = None) -> None:
        """scenario: a validated scenario (3D); count: fly only the first `count` UAVs of its fleet;
        seed: overrides the scenario's seed (sensor noise, turbulence)."""
        if scenario.dim != 3:
            raise ValueError(f"scenario {scenario.name!r} is 2D; Swarm flies 3D scenarios (use the P2D environment)")
        self.scenario = scenario
        self.count = scenario.fleet.count if count is None else int(count)
        if not 1 <= self.count <= scenario.fleet.count:
            raise ValueError(f"count must be in 1..{scenario.fleet.count}, got {count}")
        self.seed = scenario.seed if seed is None else int(seed)
        t = scenario.timing
        self.physics_hz = t.physics_hz
        self.control_hz = t.control_hz
        self.substeps = int(round(t.physics_hz / t.control_hz))
        self._load(scenario)
        self._bound: list[Aircraft] = []
        self.reset()

    def _load(self, scenario: Scenario) -> None:
        """The scenario's world, ray sensor, bounds and origin (checked against the current fleet size and rates)."""
        if hasattr(self, "world"):
            old = self.scenario
            if scenario.dim != 3 or scenario.fleet.count < self.count:
                raise ValueError(f"scenario {scenario.name!r} must be 3D with at least {self.count} UAVs")
            if scenario.timing.physics_hz != self.physics_hz or scenario.timing.control_hz != self.control_hz:
                raise ValueError(f"scenario {scenario.name!r} must keep physics_hz and control_hz of {old.name!r}")
            if scenario.sensors.rays != old.sensors.rays:
                raise ValueError(f"scenario {scenario.name!r} must keep the ray layout of {old.name!r}")
        self.scenario = scenario
        self.origin = GeodeticOrigin(scenario.origin.lat_deg, scenario.origin.lon_deg, scenario.origin.alt_m)
        self.world = World.from_scenario(scenario)
        self.rays = RaySensor(self.world, RayLayout.from_scenario(scenario))
        w = scenario.world
        # the same bounds on (north, east, down): above the ceiling <=> down < -ceiling
        ceiling = -w.ceiling_m if w.ceiling_m is not None else -np.inf
        self._bounds_lo3 = np.array([w.north_m[0], w.east_m[0], ceiling])
        self._bounds_hi3 = np.array([w.north_m[1], w.east_m[1], np.inf])

    # --- lifecycle ----------------------------------------------------------------------------

    def reset(self, seed: int | None = None, scenario: Scenario | None = None) -> SwarmStep:
        """Rebuild every aircraft at its start pose; returns the initial step (no contacts).

        scenario: fly another scenario from now on (a procedural course): its world, obstacles,
        starts, course and wind replace the current ones; it must keep the fleet size (at least
        ``count`` UAVs), the timing and the ray layout, which the swarm's users have sized arrays for.
        """
        if seed is not None:
            self.seed = int(seed)
        if scenario is not None:
            self._load(scenario)
        scn = self.scenario
        poses = start_poses(scn)[: self.count]
        self.aircraft: list[Aircraft] = []
        for i, pose in enumerate(poses):
            ac = Aircraft(
                name=f"uav{i}",
                origin=self.origin,
                pos_ned_m=to3(pose.pos_ned_m),
                heading_rad=math.radians(pose.heading_deg),
                airspeed_m_s=scn.fleet.airspeed_m_s,
                physics_hz=self.physics_hz,
                model=scn.fleet.aircraft,
            )
            wind = scn.wind
            ac.set_wind(
                wind.mean_ned_m_s,
                turbulence_severity=wind.turbulence_severity,
                turbulence_wind_20ft_m_s=wind.turbulence_wind_20ft_m_s,
                seed=self.seed * 1000 + i,
            )
            self.aircraft.append(ac)
        self.sensors = SwarmSensors(scn.sensors, self.count, self.seed)
        self.time_s = 0.0
        self.steps = 0
        self.alive = np.ones(self.count, dtype=bool)
        self._out = np.zeros(self.count, dtype=bool)
        self.controls = np.zeros((self.count, 4))
        self.controls[:, 3] = 0.5
        self._alive_idx = np.arange(self.count)
        # the free margin (see step): reference raw poses (N, 6) as read, the margin (m), the highest
        # ellipsoidal height then (m), the step it was taken, the alive mask it holds for, and when the
        # next one may be taken (after margins that lasted only a few steps: a doubling wait)
        self._free_ref: FloatArray | None = None
        self._free_m = 0.0
        self._free_h_max_m = 0.0
        self._free_since = 0
        self._free_mask: list[bool] | None = None
        self._free_wait = 0
        self._free_next = 0
        self._watch_ok = True
        self._read_poses()
        self._states: list[AircraftState] | None = None
        return self._finish_step([], [])

    # --- state access -------------------------------------------------------------------------

    def _bind(self) -> None:
        """Bind every aircraft's property readers and command writers (again when one was replaced)."""
        self._bound = list(self.aircraft)
        self._pose_getters = [g for ac in self._bound for g in ac.pose_getters()]
        self._kinematics_getters = [g for ac in self._bound for g in ac.kinematics_getters()]
        self._control_setters = [ac.control_setters() for ac in self._bound]
        self._pose_getters_per = [ac.pose_getters() for ac in self._bound]
        self._kin: FloatArray | None = None  # (N, 11) kinematics read at physics step _kin_step, for truth()
        self._watch_ok = True  # Aircraft.check_finite's values, read with _kin, are all finite
        self._kin_step = -1
        self._items_mask: list[bool] | None = None  # the flying mask _step_items was built for
        self._free_ref = None  # the readers changed: the free-margin reference is void
        self._loop_props: tuple[str, ...] | None = None  # the InnerLoop properties _loop_readers read
        self._loop_readers: list[tuple[Callable[[], float], ...]] | None = None

    def _read_poses(self) -> None:
        """Read every aircraft's position and attitude; a non-finite pose raises, naming the UAV."""
        if self._bound != self.aircraft:  # identity per element: cheap, and catches replaced aircraft
            self._bind()
        n = len(self._bound)
        # one flat pass over bound readers: (N, 6) of lat, lon, alt (ft, scaled below), roll, pitch, yaw
        raw = np.fromiter(map(operator.call, self._pose_getters), dtype=float, count=POSE_COLUMNS * n).reshape(
            n, POSE_COLUMNS
        )
        self._kin = None  # called from outside too (after aircraft were replaced): truth() reads afresh
        self._pending: FloatArray | None = None
        self._free_ref = None  # called from outside after aircraft were moved or replaced
        self._set_poses(raw)

    def _build_step_items(self, flying: list[bool]) -> None:
        """Per aircraft (its step function, its six pose readers) for the physics steps of a mask.

        The step function is the FDM's own ``run`` (what Aircraft.advance calls, without the Python
        method around it); parked or crashed aircraft get one that does nothing, and an aircraft
        whose simulation already failed keeps Aircraft.advance, which raises as before.
        """
        items: list[tuple[Callable[[], Any], ...]] = []
        for ac, fly, getters in zip(self._bound, flying, self._pose_getters_per, strict=True):
            run = (ac.fdm.run if ac.failure is None else _checked_advance(ac)) if fly else _parked
            items.append((run, *getters))
        self._step_items = items
        # the physics steps that send commands: also the four command writers
        self._command_items: list[tuple[Any, ...]] = [
            (*item, *setters) for item, setters in zip(items, self._control_setters, strict=True)
        ]
        # the last physics step of a control step: also truth()'s readers and check_finite's two others
        self._last_items: list[tuple[Any, ...]] = [
            (*item, ac.kinematics_getters(), *ac.watch_getters(), setters)
            for item, ac, setters in zip(items, self._bound, self._control_setters, strict=True)
        ]
        # the physics steps of an InnerLoop (but the last): the command writers, then its readers
        if self._loop_readers is not None:
            self._loop_items: list[tuple[Any, ...]] = [
                (*item, *setters, readers)
                for item, setters, readers in zip(items, self._control_setters, self._loop_readers, strict=True)
            ]
        self._items_mask = flying

    def _bind_loop(self, props: tuple[str, ...]) -> None:
        """Bind every aircraft's readers of an InnerLoop's properties (again when they or the aircraft changed)."""
        if props != self._loop_props or self._loop_readers is None:
            self._loop_readers = [ac.property_getters(props) for ac in self._bound]
            self._loop_flat = [g for readers in self._loop_readers for g in readers]
            self._loop_props = props
            self._items_mask = None  # the step items are rebuilt with the readers

    def _advance_read_loop(
        self, flying: list[bool], commands: list[list[float] | None]
    ) -> tuple[FloatArray, FloatArray]:
        """:meth:`_advance_and_read` with commands, also reading the InnerLoop's properties (N, K) of
        every aircraft right after its step; returns (raw poses (N, 6), values (N, K))."""
        if self._items_mask != flying:
            self._build_step_items(flying)
        poses: list[float] = []
        values: list[float] = []
        read_pose = poses.extend
        read_values = values.extend
        call = operator.call
        try:
            for (run, g0, g1, g2, g3, g4, g5, sa, se, sr, st, readers), cmd in zip(
                self._loop_items, commands, strict=True
            ):
                if cmd is not None:
                    a, e, r, t = cmd
                    sa(a)
                    se(e)
                    sr(r)
                    st(t)
                if not run():
                    self._bound[len(poses) // 6].raise_step_failure(None)
                read_pose((g0(), g1(), g2(), g3(), g4(), g5()))
                read_values(map(call, readers))
        except jsbsim.BaseError as exc:
            self._bound[len(poses) // 6].raise_step_failure(exc)
        self._kin = None
        n = len(self._bound)
        return np.array(poses).reshape(n, POSE_COLUMNS), np.array(values).reshape(n, -1)

    def _advance_and_read(
        self, flying: list[bool], kinematics: bool, commands: list[tuple[float, ...] | None] | None = None
    ) -> FloatArray:
        """Advance the flying aircraft one physics step and read every aircraft's raw pose (N, 6).

        Each aircraft is read right after its own step, while its JSBSim state is still in the CPU
        cache (a large fleet's FDMs do not fit: reading them all afterwards misses on every read).
        With kinematics, the readers of :meth:`truth` (and the NaN watch) are read too and kept.
        commands: per aircraft the four clipped commands to write right before its step (for the
        same reason; the FDMs are independent, so this is writing them all first), or None.
        A failing JSBSim step raises Aircraft.advance's AircraftError, naming the UAV.
        """
        if self._items_mask != flying:
            self._build_step_items(flying)
        poses: list[float] = []
        read_pose = poses.extend
        n = len(self._bound)
        try:
            if kinematics:
                call = operator.call
                kin: list[float] = []
                read_kin = kin.extend
                watch_ok = True
                if commands is None:
                    commands = [None] * n
                for (run, g0, g1, g2, g3, g4, g5, kin_getters, g_udot, g_watch3, setters), cmd in zip(
                    self._last_items, commands, strict=True
                ):
                    if cmd is not None:
                        for write, value in zip(setters, cmd, strict=True):
                            write(value)
                    if not run():
                        self._bound[len(poses) // 6].raise_step_failure(None)
                    lat, alt_ft = g0(), g2()
                    read_pose((lat, g1(), alt_ft, g3(), g4(), g5()))
                    k = list(map(call, kin_getters))
                    read_kin(k)
                    # Aircraft.check_finite's test, in its order: vt + udot + rpm + alt_ft + lat
                    if not -_HUGE < k[9] + g_udot() + g_watch3() + alt_ft + lat < _HUGE:
                        watch_ok = False
                self._watch_ok = watch_ok
                self._kin = np.array(kin).reshape(n, KIN_COLUMNS)
            elif commands is not None:
                for (run, g0, g1, g2, g3, g4, g5, sa, se, sr, st), cmd in zip(
                    self._command_items, commands, strict=True
                ):
                    if cmd is not None:
                        a, e, r, t = cmd
                        sa(a)
                        se(e)
                        sr(r)
                        st(t)
                    if not run():
                        self._bound[len(poses) // 6].raise_step_failure(None)
                    read_pose((g0(), g1(), g2(), g3(), g4(), g5()))
                self._kin = None
            else:
                # the hot loop: six direct reader calls into one tuple are the cheapest read in CPython
                for run, g0, g1, g2, g3, g4, g5 in self._step_items:
                    if not run():
                        self._bound[len(poses) // 6].raise_step_failure(None)
                    read_pose((g0(), g1(), g2(), g3(), g4(), g5()))
                self._kin = None
        except jsbsim.BaseError as exc:
            # the aircraft being stepped is the one after those already read
            self._bound[len(poses) // 6].raise_step_failure(exc)
        return np.array(poses).reshape(n, POSE_COLUMNS)

    def _set_poses(self, raw: FloatArray) -> None:
        """Take raw poses (N, 6) (lat, lon deg, alt ft, roll, pitch, yaw rad): checks and converts them."""
        raw[:, POSE_ALT_FT] *= M_PER_FT
        if not math.isfinite(float(raw.sum())):  # any NaN or inf (or a harmless overflow) -> look closer
            for i in np.flatnonzero(~np.isfinite(raw).all(axis=1)):
                self.aircraft[i].check_finite()
                raise AircraftError(
                    f"UAV {self.aircraft[i].name!r}: non-finite position or attitude at t = {self.time_s:.4f} s"
                )
        self._pos = self.origin.rows_to_ned(raw)
        self._euler = raw[:, POSE_EULER_RAD]
        self._rot: FloatArray | None = None

    def _sync(self) -> None:
        """Convert the raw poses of a physics step that skipped the collision check (see :meth:`step`)."""
        if self._pending is not None:
            raw, self._pending = self._pending, None
            self._set_poses(raw)

    def _rotations(self) -> FloatArray:
        """(N, 3, 3) body-to-NED rotations of the current poses, computed at most once per physics step."""
        self._sync()
        if self._rot is None:
            self._rot = rotations_ned_from_body(self._euler)
        return self._rot

    @property
    def pos_ned_m(self) -> FloatArray:
        """(N, 3) current positions, NED metres."""
        self._sync()
        return self._pos

    def states(self) -> list[AircraftState]:
        """Full per-UAV states now (cached until the next physics step)."""
        if self._states is None:
            self._states = [ac.state(p) for ac, p in zip(self.aircraft, self.pos_ned_m, strict=True)]
        return self._states

    # --- stepping -----------------------------------------------------------------------------

    def set_controls(self, controls: Controls) -> None:
        """Hold (N, 4) controls (aileron, elevator, rudder, throttle) until changed."""
        c = np.asarray(controls, dtype=float)
        if c.shape != (self.count, 4):
            raise ValueError(f"controls must have shape ({self.count}, 4), got {c.shape}")
        self.controls = c.copy()

    def step(self, controls: Controls | Controller | InnerLoop | None = None) -> SwarmStep:
        """Advance one control period.

        controls: (N, 4) held for the period, or a :data:`Controller` called before every physics
        step (for inner loops such as attitude holds), or an :class:`InnerLoop` (the same, with the
        properties it needs read by the swarm in its own pass: far cheaper per physics step), or
        None to keep the last controls.

        Every physics step is checked for contacts and boundary exits, but the check (and the
        conversion of the poses to NED) is skipped on steps where nothing can have happened: after
        a check the fleet's free margin is known (how far every UAV may move, each in any direction,
        before it could touch anything or cross a bound), and while the UAVs' geodetic motion since
        then bounds their NED motion below that margin the check would report nothing. Such a
        step's poses are converted when something asks for them. The results are those of a check
        on every step.
        """
        controller = controls if callable(controls) else None
        loop: InnerLoop | None = controls if controller is None and hasattr(controls, "properties") else None  # type: ignore[assignment]
        if controls is not None and controller is None and loop is None:
            self.set_controls(controls)  # type: ignore[arg-type]
        contacts: list[Contact] = []
        events: list[SwarmEvent] = []
        if self._bound != self.aircraft:
            self._bind()
        if loop is not None:
            self._bind_loop(tuple(loop.properties))
            # the loop's inputs before the first physics step, in one flat pass over bound readers
            n, k = len(self._bound), len(self._loop_props)  # type: ignore[arg-type]
            values = np.fromiter(map(operator.call, self._loop_flat), dtype=float, count=n * k).reshape(n, k)
            clipped = np.zeros((self.count, 4))
        if any(ac.failure is not None for ac in self._bound):
            self._items_mask = None  # an aircraft failed since: its step function is Aircraft.advance again
        # alive may have been changed from outside since the last step (parked / launched aircraft)
        self._alive_idx = np.flatnonzero(self.alive)
        flying_idx = self._alive_idx.tolist()
        flying = [self.aircraft[i] for i in flying_idx]
        flying_mask = self.alive.tolist()
        if flying_mask != self._free_mask:
            self._free_ref = None  # the margin holds for the UAVs that were alive when it was taken
        for sub in range(self.substeps):
            last = sub == self.substeps - 1
            if loop is not None:
                wanted = loop.commands(values, self.alive)
                if wanted.shape != (self.count, 4):
                    raise ValueError(f"an inner loop's commands must have shape ({self.count}, 4), got {wanted.shape}")
                if _clip_commands(wanted, self.alive, clipped):
                    rows = clipped.tolist()
                    loop_commands: list[Any] = [r if fly else None for r, fly in zip(rows, flying_mask, strict=True)]
                else:  # a non-finite or huge command: Aircraft.set_controls raises (or clips) as with controls
                    self.set_controls(wanted)
                    loop_commands = self._commands(flying_idx)
                if last:
                    self.controls = np.array(wanted, dtype=float)  # what set_controls would hold
                    raw = self._advance_and_read(flying_mask, True, loop_commands)
                else:
                    raw, values = self._advance_read_loop(flying_mask, loop_commands)
            else:
                if controller is not None:
                    self.set_controls(controller(self))
                # JSBSim holds a command until it is changed: held controls are sent once per period
                commands = self._commands(flying_idx) if controller is not None or sub == 0 else None
                # crashed aircraft are no longer stepped, so they read back where they hit
                raw = self._advance_and_read(flying_mask, last, commands)
            self.steps += 1
            self.time_s = self.steps / self.physics_hz
            self._kin_step = self.steps
            self._states = None
            if self._free_ref is not None and self._within_free_margin(raw):
                self._pending = raw  # nothing to check; converted when asked for
                if controller is None:
                    continue  # nothing else can have changed alive
            else:
                prev = self.pos_ned_m
                refresh = self._free_ref is not None or self.steps >= self._free_next
                raw_ft = raw.copy() if refresh else raw  # _set_poses scales the altitude in place
                self._set_poses(raw)
                self._check(prev, contacts, events)
                if refresh:
                    self._refresh_free_margin(raw_ft)
            if len(flying) != np.count_nonzero(self.alive):
                self._alive_idx = np.flatnonzero(self.alive)
                flying_idx = self._alive_idx.tolist()
                flying = [self.aircraft[i] for i in flying_idx]
                flying_mask = self.alive.tolist()
                if flying_mask != self._free_mask:
                    self._free_ref = None
        # the cheap per-step test sees poses only; the full watch once per control period (its
        # readers were read with the last physics step: only a non-finite value needs a closer look)
        if not self._watch_ok:
            for ac in flying:
                ac.check_finite()
        return self._finish_step(contacts, events)

    # --- skipping checks where nothing can happen ---------------------------------------------

    def _within_free_margin(self, raw: FloatArray) -> bool:
        """True if every UAV's pose raw (N, 6) (as read: lat, lon deg, alt ft, Euler rad) is finite and
        provably closer to its pose at the free-margin reference than the margin, in NED metres.

        Bound on the NED (= ECEF) distance of two geodetic points: go from one to the other by
        changing h (a straight normal segment, length |dh|), then the longitude (a parallel circle of
        radius (N + h) cos(lat) <= N_max + h) and then the latitude (a meridian of speed M + h <= N_max
        + h per radian): |d| <= |dh| + (N_max + h+) (|dlat| + |dlon|), h+ the larger height, if >= 0.
        Maxima over the fleet bound every UAV's. A NaN or inf anywhere fails the test (the check then
        runs and raises, as on every step).
        """
        assert self._free_ref is not None
        return bool(_within_margin(raw, self._free_ref, self._free_h_max_m, self._free_m))

    def _refresh_free_margin(self, raw_ft: FloatArray) -> None:
        """Take the current poses (just checked; raw_ft (N, 6) as read) as the free-margin reference.

        The margin holds for the UAVs checked now (_alive_idx) and is dropped when that set changes.
        A margin that lasts only a few steps is not worth its cost: then the next reference is taken
        only after a wait that doubles each time.
        """
        if self._free_ref is not None:  # the margin was used up at this step
            lasted = self.steps - self._free_since
            self._free_wait = 0 if lasted >= _FREE_MIN_RUN else min(_FREE_MAX_WAIT, 2 * self._free_wait + 1)
            self._free_next = self.steps + self._free_wait
            self._free_ref = None
        if self.steps < self._free_next:
            return
        pos, idx = self._pos, self._alive_idx
        margin = self.world.free_margin_m(pos[idx]) if len(idx) else math.inf
        # a boundary is crossed only by a UAV that moves farther than its distance to the bound
        to_bound = float(np.minimum(np.abs(pos - self._bounds_lo3), np.abs(self._bounds_hi3 - pos)).min())
        margin = min(margin, to_bound - _BOUND_SLACK_M)
        if margin > 0.0:
            self._free_ref = raw_ft
            self._free_m = margin
            self._free_h_max_m = float(raw_ft[:, POSE_ALT_FT].max()) * M_PER_FT
            self._free_since = self.steps
            mask = np.zeros(self.count, dtype=bool)
            mask[idx] = True
            self._free_mask = mask.tolist()
        else:
            self._free_wait = min(_FREE_MAX_WAIT, 2 * self._free_wait + 1)
            self._free_next = self.steps + self._free_wait

    def _commands(self, idx: list[int]) -> list[tuple[float, ...] | None]:
        """The held controls of UAVs idx, clipped as :meth:`Aircraft.set_controls` clips, per aircraft
        (None: nothing to send), for :meth:`_advance_and_read` to write right before each step.

        A non-finite command (or huge ones) takes Aircraft.set_controls, which raises naming the
        UAV (the UAVs before it in idx get their commands first, as when all were sent at once).
        """
        if self._bound != self.aircraft:
            self._bind()
        rows = self.controls.tolist()
        out: list[tuple[float, ...] | None] = [None] * len(self._bound)
        for i in idx:
            a, e, r, t = rows[i]
            if -_HUGE < a + e + r + t < _HUGE:
                # min(1.0, max(-1.0, x)) (max(0.0, t) for the throttle), bit for bit, without the calls
                out[i] = (
                    a if -1.0 < a < 1.0 else (1.0 if a >= 1.0 else -1.0),
                    e if -1.0 < e < 1.0 else (1.0 if e >= 1.0 else -1.0),
                    r if -1.0 < r < 1.0 else (1.0 if r >= 1.0 else -1.0),
                    t if 0.0 < t < 1.0 else (1.0 if t >= 1.0 else 0.0),
                )
            else:
                for j, cmd in enumerate(out):
                    if cmd is not None:
                        for write, value in zip(self._control_setters[j], cmd, strict=True):
                            write(value)
                        out[j] = None
                self.aircraft[i].set_controls(a, e, r, t)  # raises for a non-finite command; clips huge ones
        return out

    def _check(self, prev: FloatArray, contacts: list[Contact], events: list[SwarmEvent]) -> None:
        idx = self._alive_idx
        if len(idx) == 0:
            return
        if len(idx) == self.count:
            # rotations are computed only if the broadphase finds something near
            found = self.world.check(self._pos, self._rotations, prev)
        else:
            found = self.world.check(self._pos[idx], lambda: self._rotations()[idx], prev[idx])
        for c in found:
            # World indexes the UAVs it was given; map back to fleet indices
            other = int(idx[c.other]) if c.kind == "uav" else c.other
            fc = Contact(c.kind, int(idx[c.uav]), other, c.point_ned_m, c.depth_m, c.swept, c.time_frac)
            contacts.append(fc)
            if self.alive[fc.uav]:
                self.alive[fc.uav] = False
                if c.kind == "obstacle":
                    what = f"obstacle {other} ({self.world.obstacles[other].shape})"
                elif c.kind == "uav":
                    what = f"UAV {other}"
                else:
                    what = "ground"
                events.append(SwarmEvent(self.time_s, fc.uav, "collision", what, fc))
        if found:
            self._alive_idx = np.flatnonzero(self.alive)
        pos = self._pos
        beyond = (pos < self._bounds_lo3) | (pos > self._bounds_hi3)
        out = beyond[:, 0] | beyond[:, 1] | beyond[:, 2]
        if out.any():
            for i in np.flatnonzero(out & ~self._out):
                events.append(SwarmEvent(self.time_s, int(i), "out_of_bounds", f"at {np.round(pos[i], 1).tolist()}"))
        self._out = out

    def _finish_step(self, contacts: list[Contact], events: list[SwarmEvent]) -> SwarmStep:
        truth = self.truth()
        rays = self.rays.cast_from_uavs(truth.pos_ned_m, truth.rot_ned_body)
        readings = self.sensors.sample(
            self.time_s,
            truth.pos_ned_m,
            truth.vel_ned_m_s,
            truth.body_rates_rad_s,
            truth.specific_force_body_m_s2,
            truth.airspeed_m_s,
        )
        return SwarmStep(truth=truth, readings=readings, rays=rays, contacts=contacts, events=events)

    def truth(self) -> SwarmTruth:
        """True state of every UAV now."""
        if self._bound != self.aircraft:
            self._bind()
        self._sync()
        n = len(self._bound)
        # Aircraft.kinematics_raw for the fleet, the same arithmetic: read at the control step's last
        # physics step (right after each aircraft's step), or now in one flat pass over bound readers
        k = self._kin if self._kin is not None and self._kin_step == self.steps else None
        if k is None:
            k = np.fromiter(map(operator.call, self._kinematics_getters), dtype=float, count=KIN_COLUMNS * n).reshape(
                n, KIN_COLUMNS
            )
        f_per_m = N_PER_LBF / (k[:, KIN_MASS_SLUG] * KG_PER_SLUG)
        vel, rates = k[:, KIN_VEL_NED_FT_S] * M_PER_FT, k[:, KIN_BODY_RATES_RAD_S].copy()
        force, airspeed = k[:, KIN_FORCE_BODY_LBF] * f_per_m[:, None], k[:, KIN_AIRSPEED_FT_S] * M_PER_FT
        if not self.alive.all():
            dead = ~self.alive
            vel[dead] = 0.0
            rates[dead] = 0.0
            airspeed[dead] = 0.0
            force[dead] = [0.0, 0.0, -G_M_S2]  # at rest on whatever it hit
        return SwarmTruth(
            time_s=self.time_s,
            pos_ned_m=self._pos.copy(),
            vel_ned_m_s=vel,
            euler_rad=self._euler.copy(),
            rot_ned_body=self._rotations().copy(),
            body_rates_rad_s=rates,
            specific_force_body_m_s2=force,
            airspeed_m_s=airspeed,
            alive=self.alive.copy(),
        )
