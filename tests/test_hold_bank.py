"""AttitudeSpeedHolds (one compiled call for N holds) against N AttitudeSpeedHold, and the swarm's InnerLoop path
against the same holds run as a Controller: bit for bit."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from flightsim import properties as P
from flightsim.aircraft import AircraftError
from flightsim.constants import M_PER_FT
from flightsim.control import AttitudeSpeedGains, AttitudeSpeedHold
from flightsim.hold_bank import HOLD_PROPERTIES, AttitudeSpeedHolds
from flightsim.swarm import Swarm
from tests.test_swarm import _dense_scenario, _record


def _pid_state(hold: AttitudeSpeedHold) -> list[tuple[float, float | None]]:
    return [(pid.integral, pid._prev_error) for pid in (hold.roll_pid, hold.pitch_pid, hold.beta_pid, hold.speed_pid)]


@pytest.mark.parametrize(
    "gains", [AttitudeSpeedGains(), AttitudeSpeedGains(yaw_damper_kd=0.3, roll_kp=4.0, speed_kp=2.0)]
)
def test_holds_are_bitwise_attitude_speed_holds(gains: AttitudeSpeedGains) -> None:
    n, dt = 7, 1.0 / 120.0
    rng = np.random.default_rng(0)
    bank = AttitudeSpeedHolds(n, gains, dt)
    ref = [AttitudeSpeedHold(gains) for _ in range(n)]
    for k in range(2000):
        # wide ranges so that every loop saturates and winds up in both directions; airspeed in ft/s
        x = rng.normal(0.0, [0.6, 0.3, 1.0, 1.0, 1.0, 0.2, 8.0], (n, 7)) + [0, 0, 0, 0, 0, 0, 23.0]
        x[:, 6] /= M_PER_FT
        if k % 97 == 0:
            # non-finite inputs stay bitwise too (an infinite roll or pitch never gets here: the swarm
            # raises for a non-finite pose first, and math.cos(inf) would raise)
            col = k % 7
            x[k % n, col] = math.nan if col < 2 or k % 2 else math.inf
        sp = rng.normal(0.0, [0.8, 0.5, 6.0], (n, 3)) + [0.0, 0.0, 23.0]
        flying = rng.random(n) < 0.8
        if k % 400 == 0:
            bank.reset()
            for h in ref:
                h.reset()
        bank.set_setpoints(sp[:, 0], sp[:, 1], sp[:, 2])
        before = bank.out.copy()
        got = bank.commands(x, flying)
        for i in range(n):
            if not flying[i]:
                assert got[i].tobytes() == before[i].tobytes()  # left as they were
                continue
            v = x[i].tolist()
            want = ref[i].update_values(*v[:6], v[6] * M_PER_FT, *sp[i].tolist(), dt)
            assert np.array(want).tobytes() == got[i].tobytes(), (k, i)
            assert bank.hold_state(i) == _pid_state(ref[i]) or _nan_equal(bank.hold_state(i), _pid_state(ref[i]))


def _nan_equal(a: list[tuple[float, float | None]], b: list[tuple[float, float | None]]) -> bool:
    return all(
        (x == y or (x is not None and y is not None and math.isnan(x) and math.isnan(y)))
        for pa, pb in zip(a, b, strict=True)
        for x, y in zip(pa, pb, strict=True)
    )


def test_holds_with_zero_dt_do_not_integrate() -> None:
    bank = AttitudeSpeedHolds(2, dt_s=0.0)
    ref = AttitudeSpeedHold()
    x = np.array([[0.1, 0.05, 0.2, -0.1, 0.3, 0.02, 70.0]] * 2)
    bank.set_setpoints([0.3, 0.3], [0.1, 0.1], [23.0, 23.0])
    for _ in range(3):
        got = bank.commands(x, np.ones(2, dtype=bool))
        want = ref.update_values(*x[0, :6].tolist(), 70.0 * M_PER_FT, 0.3, 0.1, 23.0, 0.0)
        assert got[0].tolist() == list(want) == got[1].tolist()
    assert bank.hold_state(0) == _pid_state(ref)


class _HoldsController:
    """The same holds as a Controller: the properties read through Aircraft.property_getters every call."""

    def __init__(self, n: int, setpoints: np.ndarray) -> None:
        self.holds = [AttitudeSpeedHold() for _ in range(n)]
        self.setpoints = setpoints
        self.out = np.zeros((n, 4))

    def __call__(self, swarm: Swarm) -> np.ndarray:
        for i in np.flatnonzero(swarm.alive):
            v = [g() for g in swarm.aircraft[i].property_getters(HOLD_PROPERTIES)]
            sp = self.setpoints[i].tolist()
            self.out[i] = self.holds[i].update_values(*v[:6], v[6] * M_PER_FT, *sp, 1.0 / swarm.physics_hz)
        return self.out


def test_inner_loop_steps_are_bitwise_the_controller_steps() -> None:
    """Swarm.step(InnerLoop) gives the steps (poses, rays, contacts, events) of Swarm.step(Controller)
    of the same holds, crashes and boundary exits included."""

    def run(inner: bool) -> list[list[Any]]:
        sw = Swarm(_dense_scenario())
        n = sw.count
        rng = np.random.default_rng(2)
        bank = AttitudeSpeedHolds(n, dt_s=1.0 / sw.physics_hz)
        ctl = _HoldsController(n, bank.setpoints)
        out = []
        for _ in range(60):
            sp = np.column_stack([rng.uniform(-0.8, 0.8, n), rng.uniform(-0.3, 0.4, n), rng.uniform(15.0, 30.0, n)])
            bank.set_setpoints(sp[:, 0], sp[:, 1], sp[:, 2])
            st = sw.step(bank if inner else ctl)
            out.append([*_record(st), sw.controls.tobytes()])
        assert not sw.alive.all()  # crashes happened
        return out

    assert run(True) == run(False)


class _BadLoop:
    properties: tuple[str, ...] = HOLD_PROPERTIES

    def __init__(self, value: float) -> None:
        self.value = value

    def commands(self, values: np.ndarray, flying: np.ndarray) -> np.ndarray:
        c = np.zeros((len(values), 4))
        c[1, 2] = self.value
        return c


def test_inner_loop_commands_are_checked_as_controls() -> None:
    sw = Swarm(_dense_scenario())
    with pytest.raises(AircraftError, match="uav1.*non-finite control"):
        sw.step(_BadLoop(math.nan))
    sw = Swarm(_dense_scenario())
    sw.step(_BadLoop(1e301))  # huge: clipped, as set_controls clips
    assert sw.aircraft[1].fdm[P.FCS_RUDDER_CMD_NORM] == 1.0


def test_a_missing_inner_loop_property_names_the_uav() -> None:
    loop = _BadLoop(0.0)
    loop.properties = ("no/such-property",)  # type: ignore[assignment]
    with pytest.raises(AircraftError, match="uav0.*no JSBSim property 'no/such-property'"):
        Swarm(_dense_scenario()).step(loop)
