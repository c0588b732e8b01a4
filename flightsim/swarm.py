"""N JSBSim aircraft stepped in lockstep, with collisions every physics step and sensors per control step.

``Swarm`` holds the parts (one :class:`Aircraft` per UAV, the :class:`World`, the :class:`RaySensor`
and the :class:`SwarmSensors`) and advances them together: each :meth:`Swarm.step` is one control
period of ``physics_hz / control_hz`` physics steps. Collisions are checked after every physics step
(swept, so nothing tunnels); rays and sensor readings are produced once per control step. A UAV
that touches anything is marked crashed and frozen where it hit. Deterministic for a seed.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from flightsim.aircraft import KG_PER_SLUG, M_PER_FT, N_PER_LBF, Aircraft, AircraftError, AircraftState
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

_HUGE = 1e300  # |sum of a UAV's four commands| below this: all four are finite (the common, fast case)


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
        self.origin = GeodeticOrigin(scenario.origin.lat_deg, scenario.origin.lon_deg, scenario.origin.alt_m)
        self.world = World.from_scenario(scenario)
        self.rays = RaySensor(self.world, RayLayout.from_scenario(scenario))
        w = scenario.world
        # the same bounds on (north, east, down): above the ceiling <=> down < -ceiling
        ceiling = -w.ceiling_m if w.ceiling_m is not None else -np.inf
        self._bounds_lo3 = np.array([w.north_m[0], w.east_m[0], ceiling])
        self._bounds_hi3 = np.array([w.north_m[1], w.east_m[1], np.inf])
        self._bound: list[Aircraft] = []
        self.reset()

    # --- lifecycle ----------------------------------------------------------------------------

    def reset(self, seed: int | None = None) -> SwarmStep:
        """Rebuild every aircraft at its start pose; returns the initial step (no contacts)."""
        if seed is not None:
            self.seed = int(seed)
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
        self._kinematics_getters_per = [ac.kinematics_getters() for ac in self._bound]
        self._kin: FloatArray | None = None  # (N, 11) kinematics read at physics step _kin_step, for truth()
        self._kin_step = -1

    def _read_poses(self) -> None:
        """Read every aircraft's position and attitude; a non-finite pose raises, naming the UAV."""
        if self._bound != self.aircraft:  # identity per element: cheap, and catches replaced aircraft
            self._bind()
        n = len(self._bound)
        # one flat pass over bound readers: (N, 6) of lat, lon, alt (ft, scaled below), roll, pitch, yaw
        raw = np.fromiter(map(operator.call, self._pose_getters), dtype=float, count=6 * n).reshape(n, 6)
        self._kin = None  # called from outside too (after aircraft were replaced): truth() reads afresh
        self._set_poses(raw)

    def _advance_and_read(self, flying: list[bool], kinematics: bool) -> FloatArray:
        """Advance the flying aircraft one physics step and read every aircraft's raw pose (N, 6).

        Each aircraft is read right after its own step, while its JSBSim state is still in the CPU
        cache (a large fleet's FDMs do not fit: reading them all afterwards misses on every read).
        With kinematics, the readers of :meth:`truth` are read too and kept for it.
        """
        call = operator.call
        poses: list[float] = []
        kin: list[float] = []
        read_pose, read_kin = poses.extend, kin.extend
        for ac, fly, pose_getters, kin_getters in zip(
            self._bound, flying, self._pose_getters_per, self._kinematics_getters_per, strict=True
        ):
            if fly:
                ac.advance()
            read_pose(map(call, pose_getters))
            if kinematics:
                read_kin(map(call, kin_getters))
        n = len(self._bound)
        self._kin = np.array(kin).reshape(n, 11) if kinematics else None
        return np.array(poses).reshape(n, 6)

    def _set_poses(self, raw: FloatArray) -> None:
        """Take raw poses (N, 6) (lat, lon deg, alt ft, roll, pitch, yaw rad): checks and converts them."""
        raw[:, 2] *= M_PER_FT
        if not math.isfinite(float(raw.sum())):  # any NaN or inf (or a harmless overflow) -> look closer
            for i in np.flatnonzero(~np.isfinite(raw).all(axis=1)):
                self.aircraft[i].check_finite()
                raise AircraftError(
                    f"UAV {self.aircraft[i].name!r}: non-finite position or attitude at t = {self.time_s:.4f} s"
                )
        self._pos = self.origin.rows_to_ned(raw)
        self._euler = raw[:, 3:]
        self._rot: FloatArray | None = None

    def _rotations(self) -> FloatArray:
        """(N, 3, 3) body-to-NED rotations of the current poses, computed at most once per physics step."""
        if self._rot is None:
            self._rot = rotations_ned_from_body(self._euler)
        return self._rot

    @property
    def pos_ned_m(self) -> FloatArray:
        """(N, 3) current positions, NED metres."""
        return self._pos

    def states(self) -> list[AircraftState]:
        """Full per-UAV states now (cached until the next physics step)."""
        if self._states is None:
            self._states = [ac.state(p) for ac, p in zip(self.aircraft, self._pos, strict=True)]
        return self._states

    # --- stepping -----------------------------------------------------------------------------

    def set_controls(self, controls: Controls) -> None:
        """Hold (N, 4) controls (aileron, elevator, rudder, throttle) until changed."""
        c = np.asarray(controls, dtype=float)
        if c.shape != (self.count, 4):
            raise ValueError(f"controls must have shape ({self.count}, 4), got {c.shape}")
        self.controls = c.copy()

    def step(self, controls: Controls | Controller | None = None) -> SwarmStep:
        """Advance one control period.

        controls: (N, 4) held for the period, or a :data:`Controller` called before every physics
        step (for inner loops such as attitude holds), or None to keep the last controls.
        """
        controller = controls if callable(controls) else None
        if controls is not None and controller is None:
            self.set_controls(controls)  # type: ignore[arg-type]
        contacts: list[Contact] = []
        events: list[SwarmEvent] = []
        if self._bound != self.aircraft:
            self._bind()
        # alive may have been changed from outside since the last step (parked / launched aircraft)
        self._alive_idx = np.flatnonzero(self.alive)
        flying_idx = self._alive_idx.tolist()
        flying = [self.aircraft[i] for i in flying_idx]
        flying_mask = self.alive.tolist()
        for sub in range(self.substeps):
            if controller is not None:
                self.set_controls(controller(self))
            if controller is not None or sub == 0:
                # JSBSim holds a command until it is changed: held controls are sent once per period
                self._send_controls(flying_idx)
            # crashed aircraft are no longer stepped, so they read back where they hit
            raw = self._advance_and_read(flying_mask, kinematics=sub == self.substeps - 1)
            self.steps += 1
            self.time_s = self.steps / self.physics_hz
            self._kin_step = self.steps
            self._states = None
            prev = self._pos
            self._set_poses(raw)
            self._check(prev, contacts, events)
            if len(flying) != np.count_nonzero(self.alive):
                self._alive_idx = np.flatnonzero(self.alive)
                flying_idx = self._alive_idx.tolist()
                flying = [self.aircraft[i] for i in flying_idx]
                flying_mask = self.alive.tolist()
        # the cheap per-step test sees poses only; the full watch once per control period
        for ac in flying:
            ac.check_finite()
        return self._finish_step(contacts, events)

    def _send_controls(self, idx: list[int]) -> None:
        """Send the held controls of UAVs idx to JSBSim, clipped as :meth:`Aircraft.set_controls` clips."""
        if self._bound != self.aircraft:
            self._bind()
        rows = self.controls.tolist()
        setters = self._control_setters
        for i in idx:
            a, e, r, t = rows[i]
            if -_HUGE < a + e + r + t < _HUGE:
                sa, se, sr, st = setters[i]
                sa(min(1.0, max(-1.0, a)))
                se(min(1.0, max(-1.0, e)))
                sr(min(1.0, max(-1.0, r)))
                st(min(1.0, max(0.0, t)))
            else:  # a non-finite command (or huge ones): the checked path raises, naming the UAV
                self.aircraft[i].set_controls(a, e, r, t)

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
        n = len(self._bound)
        # Aircraft.kinematics_raw for the fleet, the same arithmetic: read at the control step's last
        # physics step (right after each aircraft's step), or now in one flat pass over bound readers
        k = self._kin if self._kin is not None and self._kin_step == self.steps else None
        if k is None:
            k = np.fromiter(map(operator.call, self._kinematics_getters), dtype=float, count=11 * n).reshape(n, 11)
        f_per_m = N_PER_LBF / (k[:, 10] * KG_PER_SLUG)
        vel, rates = k[:, 0:3] * M_PER_FT, k[:, 3:6].copy()
        force, airspeed = k[:, 6:9] * f_per_m[:, None], k[:, 9] * M_PER_FT
        dead = ~self.alive
        vel[dead] = 0.0
        rates[dead] = 0.0
        airspeed[dead] = 0.0
        force[dead] = [0.0, 0.0, -9.80665]  # at rest on whatever it hit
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
