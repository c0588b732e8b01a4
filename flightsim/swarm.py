"""N JSBSim aircraft stepped in lockstep, with collisions every physics step and sensors per control step.

``Swarm`` holds the parts (one :class:`Aircraft` per UAV, the :class:`World`, the :class:`RaySensor`
and the :class:`SwarmSensors`) and advances them together: each :meth:`Swarm.step` is one control
period of ``physics_hz / control_hz`` physics steps. Collisions are checked after every physics step
(swept, so nothing tunnels); rays and sensor readings are produced once per control step. A UAV
that touches anything is marked crashed and frozen where it hit. Deterministic for a seed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from flightsim.aircraft import Aircraft, AircraftError, AircraftState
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
        self._bounds_lo = np.array([w.north_m[0], w.east_m[0]])
        self._bounds_hi = np.array([w.north_m[1], w.east_m[1]])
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
        self._read_poses()
        self._states: list[AircraftState] | None = None
        return self._finish_step([], [])

    # --- state access -------------------------------------------------------------------------

    def _read_poses(self) -> None:
        """Read every aircraft's position and attitude; a non-finite pose raises, naming the UAV."""
        raw = np.array([ac.pose_raw() for ac in self.aircraft])
        if not np.isfinite(raw).all():
            for i in np.flatnonzero(~np.isfinite(raw).all(axis=1)):
                self.aircraft[i].check_finite()
                raise AircraftError(
                    f"UAV {self.aircraft[i].name!r}: non-finite position or attitude at t = {self.time_s:.4f} s"
                )
        self._pos = self.origin.geodetic_to_ned(raw[:, 0], raw[:, 1], raw[:, 2])
        self._euler = raw[:, 3:]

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
        flying = [self.aircraft[i] for i in np.flatnonzero(self.alive)]
        for sub in range(self.substeps):
            if controller is not None:
                self.set_controls(controller(self))
            if controller is not None or sub == 0:
                # JSBSim holds a command until it is changed: held controls are sent once per period
                c = self.controls
                for i in np.flatnonzero(self.alive):
                    self.aircraft[i].set_controls(c[i, 0], c[i, 1], c[i, 2], c[i, 3])
            for ac in flying:
                ac.advance()
            self.steps += 1
            self.time_s = self.steps / self.physics_hz
            self._states = None
            # crashed aircraft are no longer stepped, so they read back where they hit
            prev = self._pos
            self._read_poses()
            self._check(prev, contacts, events)
            if len(flying) != int(self.alive.sum()):
                flying = [self.aircraft[i] for i in np.flatnonzero(self.alive)]
        # the cheap per-step test sees poses only; the full watch once per control period
        for ac in flying:
            ac.check_finite()
        return self._finish_step(contacts, events)

    def _check(self, prev: FloatArray, contacts: list[Contact], events: list[SwarmEvent]) -> None:
        idx = np.flatnonzero(self.alive)
        if len(idx) == 0:
            return
        rot = rotations_ned_from_body(self._euler[idx])
        found = self.world.check(self._pos[idx], rot, prev[idx])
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
        alt = -self._pos[:, 2]
        ceiling = self.scenario.world.ceiling_m
        out = np.any((self._pos[:, :2] < self._bounds_lo) | (self._pos[:, :2] > self._bounds_hi), axis=1)
        if ceiling is not None:
            out |= alt > ceiling
        for i in np.flatnonzero(out & ~self._out):
            events.append(SwarmEvent(self.time_s, int(i), "out_of_bounds", f"at {np.round(self._pos[i], 1).tolist()}"))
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
        k = np.array([ac.kinematics_raw() for ac in self.aircraft])
        vel, rates, force, airspeed = k[:, 0:3], k[:, 3:6], k[:, 6:9], k[:, 9]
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
            rot_ned_body=rotations_ned_from_body(self._euler),
            body_rates_rad_s=rates,
            specific_force_body_m_s2=force,
            airspeed_m_s=airspeed,
            alive=self.alive.copy(),
        )
