"""Fixed-wing control loops: attitude (angle -> rate -> surfaces) and TECS (height and airspeed).

Gains are dataclasses whose fields carry the PX4-style parameter they come from
(``metadata={"param": NAME, "scale": k}``: field = parameter value x k, e.g. degrees to radians);
:func:`gains_from_params` builds them from a :class:`~autopilot.params.ParamStore`, so a PARAM_SET
changes the flying at the next control step. Field defaults equal the data file's defaults (a test
checks it). Control signs follow flightsim: aileron > 0 rolls right, elevator > 0 pitches nose down,
rudder > 0 yaws nose left; throttle in [0, 1].
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, TypeVar

from autopilot.params import ParamStore
from flightsim.constants import G_M_S2

_DEG = math.pi / 180.0


def _p(name: str, scale: float = 1.0) -> dict[str, Any]:
    return {"param": name, "scale": scale}


@dataclass
class AttitudeGains:
    """Gains and limits of :class:`AttitudeController`."""

    roll_tc_s: float = field(default=0.5, metadata=_p("FW_R_TC"))
    """Roll time constant, s: roll-rate setpoint = error / roll_tc_s."""
    pitch_tc_s: float = field(default=0.5, metadata=_p("FW_P_TC"))
    """Pitch time constant, s."""
    roll_rate_p: float = field(default=0.08, metadata=_p("FW_RR_P"))
    """Aileron per rad/s of roll-rate error."""
    roll_rate_i: float = field(default=0.1, metadata=_p("FW_RR_I"))
    """Aileron per rad of integrated roll-rate error."""
    roll_rate_ff: float = field(default=0.52, metadata=_p("FW_RR_FF"))
    """Aileron per rad/s of roll-rate setpoint."""
    pitch_rate_p: float = field(default=0.25, metadata=_p("FW_PR_P"))
    """Elevator (nose up positive here) per rad/s of pitch-rate error."""
    pitch_rate_i: float = field(default=0.5, metadata=_p("FW_PR_I"))
    """Elevator per rad of integrated pitch-rate error."""
    pitch_rate_ff: float = field(default=0.75, metadata=_p("FW_PR_FF"))
    """Elevator per rad/s of pitch-rate setpoint."""
    yaw_rate_p: float = field(default=0.3, metadata=_p("FW_YR_P"))
    """Rudder per rad/s of yaw-rate error (against the coordinated-turn yaw rate)."""
    roll_rate_max_rad_s: float = field(default=70.0 * _DEG, metadata=_p("FW_R_RMAX", _DEG))
    """Largest roll-rate setpoint, rad/s."""
    pitch_rate_max_up_rad_s: float = field(default=60.0 * _DEG, metadata=_p("FW_P_RMAX_POS", _DEG))
    """Largest nose-up pitch-rate setpoint, rad/s."""
    pitch_rate_max_down_rad_s: float = field(default=60.0 * _DEG, metadata=_p("FW_P_RMAX_NEG", _DEG))
    """Largest nose-down pitch-rate setpoint, rad/s."""
    roll_limit_rad: float = field(default=45.0 * _DEG, metadata=_p("FW_R_LIM", _DEG))
    """Roll setpoints are clipped to +-this, rad."""
    pitch_max_rad: float = field(default=30.0 * _DEG, metadata=_p("FW_P_LIM_MAX", _DEG))
    """Largest pitch setpoint, rad."""
    pitch_min_rad: float = field(default=-30.0 * _DEG, metadata=_p("FW_P_LIM_MIN", _DEG))
    """Smallest pitch setpoint, rad."""
    elevator_trim: float = field(default=-0.2, metadata=_p("FW_TRIM_PITCH"))
    """Elevator the pitch-rate integrator starts from (flightsim sign: negative = nose up)."""
    airspeed_trim_m_s: float = field(default=23.0, metadata=_p("FW_AIRSPD_TRIM"))
    """Airspeed at which the gains hold; surface gains scale with (trim / airspeed)^2."""


@dataclass
class TecsGains:
    """Gains and limits of :class:`Tecs`."""

    climb_max_m_s: float = field(default=4.0, metadata=_p("FW_T_CLMB_MAX"))
    """Largest climb-rate setpoint, m/s (and the climb full throttle gives, for the feed-forward)."""
    sink_max_m_s: float = field(default=4.0, metadata=_p("FW_T_SINK_MAX"))
    """Largest sink-rate setpoint, m/s."""
    sink_min_m_s: float = field(default=2.0, metadata=_p("FW_T_SINK_MIN"))
    """Sink rate at idle, m/s (for the feed-forward)."""
    alt_tc_s: float = field(default=5.0, metadata=_p("FW_T_ALT_TC"))
    """Height time constant, s."""
    tas_tc_s: float = field(default=5.0, metadata=_p("FW_T_TAS_TC"))
    """Airspeed time constant, s."""
    thr_damp: float = field(default=0.3, metadata=_p("FW_T_THR_DAMP"))
    """Throttle per m/s of specific-total-energy-rate error / g."""
    thr_i: float = field(default=0.05, metadata=_p("FW_T_I_GAIN_THR"))
    """Throttle integrator gain per m of specific-total-energy error / g."""
    pitch_i: float = field(default=0.02, metadata=_p("FW_T_I_GAIN_PIT"))
    """Pitch integrator gain, rad per m of specific-energy-balance error / g."""
    pitch_damp: float = field(default=0.5, metadata=_p("FW_T_PTCH_DAMP"))
    """Pitch damping on the energy-balance-rate error."""
    thr_trim: float = field(default=0.6, metadata=_p("FW_THR_TRIM"))
    """Throttle for level flight at trim airspeed."""
    thr_max: float = field(default=1.0, metadata=_p("FW_THR_MAX"))
    """Largest throttle."""
    thr_min: float = field(default=0.0, metadata=_p("FW_THR_MIN"))
    """Smallest throttle."""
    pitch_max_rad: float = field(default=30.0 * _DEG, metadata=_p("FW_P_LIM_MAX", _DEG))
    """Largest pitch setpoint, rad."""
    pitch_min_rad: float = field(default=-30.0 * _DEG, metadata=_p("FW_P_LIM_MIN", _DEG))
    """Smallest pitch setpoint, rad."""


T = TypeVar("T")


def gains_from_params(cls: type[T], params: ParamStore) -> T:
    """An instance of a gains dataclass with every field read from its parameter (times its scale)."""
    kwargs = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        kwargs[f.name] = params[f.metadata["param"]] * f.metadata.get("scale", 1.0)
    return cls(**kwargs)


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


class AttitudeController:
    """(roll_sp, pitch_sp) rad or body-rate setpoints -> (aileron, elevator, rudder).

    Angle loops make Euler-rate setpoints (error / time constant), plus the yaw rate of a
    coordinated turn (g tan(roll) / V); these become body-rate setpoints, which PI + feed-forward
    rate loops turn into surfaces scaled by (V_trim / V)^2.
    """

    def __init__(self, gains: AttitudeGains) -> None:
        self.gains = gains
        self.reset()

    def reset(self) -> None:
        self.i_roll = 0.0
        self.i_pitch = -self.gains.elevator_trim  # nose-up positive inside the loop
        self.i_yaw = 0.0

    def rates_for_angles(
        self, euler_rad: tuple[float, float, float], roll_sp_rad: float, pitch_sp_rad: float, airspeed_m_s: float
    ) -> tuple[float, float, float]:
        """Body-rate setpoints (p, q, r) rad/s for attitude setpoints."""
        g = self.gains
        roll, pitch, _ = euler_rad
        roll_sp = _clip(roll_sp_rad, -g.roll_limit_rad, g.roll_limit_rad)
        pitch_sp = _clip(pitch_sp_rad, g.pitch_min_rad, g.pitch_max_rad)
        roll_rate = _clip((roll_sp - roll) / g.roll_tc_s, -g.roll_rate_max_rad_s, g.roll_rate_max_rad_s)
        pitch_rate = _clip((pitch_sp - pitch) / g.pitch_tc_s, -g.pitch_rate_max_down_rad_s, g.pitch_rate_max_up_rad_s)
        v = max(airspeed_m_s, 10.0)
        # coordinated turn: yaw rate g tan(roll) / V (roll limited to keep it finite)
        yaw_rate = G_M_S2 * math.tan(_clip(roll, -1.2, 1.2)) / v * math.cos(pitch)
        cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        p = roll_rate - sp * yaw_rate
        q = cr * pitch_rate + sr * cp * yaw_rate
        r = -sr * pitch_rate + cr * cp * yaw_rate
        return p, q, r

    def surfaces_for_rates(
        self,
        rates_rad_s: tuple[float, float, float] | Any,
        rates_sp_rad_s: tuple[float, float, float],
        airspeed_m_s: float,
        dt_s: float,
        integrate: bool = True,
    ) -> tuple[float, float, float]:
        """(aileron, elevator, rudder) for body-rate setpoints, given the measured body rates (3,)."""
        g = self.gains
        p, q, r = (float(x) for x in rates_rad_s)
        p_sp, q_sp, r_sp = rates_sp_rad_s
        scale = (g.airspeed_trim_m_s / max(airspeed_m_s, 10.0)) ** 2
        scale = min(scale, 2.5)
        ep, eq, er = p_sp - p, q_sp - q, r_sp - r
        if integrate:
            self.i_roll = _clip(self.i_roll + g.roll_rate_i * ep * dt_s, -0.3, 0.3)
            self.i_pitch = _clip(self.i_pitch + g.pitch_rate_i * eq * dt_s, -0.6, 0.8)
        aileron = scale * (g.roll_rate_ff * p_sp + g.roll_rate_p * ep) + self.i_roll
        pitch_cmd = scale * (g.pitch_rate_ff * q_sp + g.pitch_rate_p * eq) + self.i_pitch
        # rudder > 0 yaws nose left, so a positive yaw-rate error needs negative rudder
        rudder = -scale * g.yaw_rate_p * er
        return _clip(aileron, -1.0, 1.0), _clip(-pitch_cmd, -1.0, 1.0), _clip(rudder, -1.0, 1.0)


class Tecs:
    """Total-energy control: throttle controls the specific total energy rate, pitch its balance.

    Specific energy rates divided by g are in m/s: STE rate = hdot + V Vdot / g (throttle),
    SEB rate = hdot - V Vdot / g (pitch, flight-path angle ~ SEB rate / V).
    """

    def __init__(self, gains: TecsGains) -> None:
        self.gains = gains
        self.reset()

    def reset(self) -> None:
        self.i_thr = 0.0
        self.i_pitch = 0.0
        self._v_filt: float | None = None
        self.vdot_m_s2 = 0.0

    def update(
        self,
        alt_m: float,
        climb_rate_m_s: float,
        airspeed_m_s: float,
        alt_sp_m: float,
        airspeed_sp_m_s: float,
        dt_s: float,
        pitch_min_rad: float | None = None,
        climb_rate_sp_m_s: float | None = None,
    ) -> tuple[float, float]:
        """(pitch_sp_rad, throttle) for a height (m above origin) and airspeed (m/s) setpoint.

        pitch_min_rad: a raised pitch floor (takeoff climb-out); climb_rate_sp_m_s: overrides the
        height loop with a climb-rate setpoint (landing glide).
        """
        g = self.gains
        v = max(airspeed_m_s, 5.0)
        if self._v_filt is None:
            self._v_filt = v
        # airspeed derivative from a first-order filter (0.5 s) of the noisy airspeed
        v_prev = self._v_filt
        self._v_filt += (v - self._v_filt) * min(1.0, dt_s / 0.5)
        self.vdot_m_s2 += ((self._v_filt - v_prev) / max(dt_s, 1e-3) - self.vdot_m_s2) * min(1.0, dt_s / 0.3)
        hdot_sp = (alt_sp_m - alt_m) / g.alt_tc_s if climb_rate_sp_m_s is None else climb_rate_sp_m_s
        hdot_sp = _clip(hdot_sp, -g.sink_max_m_s, g.climb_max_m_s)
        vdot_sp = _clip((airspeed_sp_m_s - self._v_filt) / g.tas_tc_s, -2.0, 2.0)
        ste_rate_sp = hdot_sp + v * vdot_sp / G_M_S2
        ste_rate = climb_rate_m_s + v * self.vdot_m_s2 / G_M_S2
        seb_rate_sp = hdot_sp - v * vdot_sp / G_M_S2
        seb_rate = climb_rate_m_s - v * self.vdot_m_s2 / G_M_S2
        # throttle: feed-forward from the demanded energy rate, then damping and an integrator
        if ste_rate_sp >= 0:
            ff = g.thr_trim + ste_rate_sp / g.climb_max_m_s * (g.thr_max - g.thr_trim)
        else:
            ff = g.thr_trim + ste_rate_sp / g.sink_min_m_s * (g.thr_trim - g.thr_min)
        e_ste = ste_rate_sp - ste_rate
        thr_unsat = ff + g.thr_damp * e_ste + self.i_thr
        if not ((thr_unsat >= g.thr_max and e_ste > 0) or (thr_unsat <= g.thr_min and e_ste < 0)):
            self.i_thr = _clip(self.i_thr + g.thr_i * e_ste * dt_s, -0.5, 0.5)
        throttle = _clip(ff + g.thr_damp * e_ste + self.i_thr, g.thr_min, g.thr_max)
        # pitch: flight-path angle for the demanded balance rate, damping and an integrator
        p_lo = g.pitch_min_rad if pitch_min_rad is None else max(g.pitch_min_rad, pitch_min_rad)
        e_seb = seb_rate_sp - seb_rate
        pitch_unsat = (seb_rate_sp + g.pitch_damp * e_seb) / v + self.i_pitch
        if not ((pitch_unsat >= g.pitch_max_rad and e_seb > 0) or (pitch_unsat <= p_lo and e_seb < 0)):
            self.i_pitch = _clip(self.i_pitch + g.pitch_i * e_seb * dt_s, -0.35, 0.35)
        pitch = _clip((seb_rate_sp + g.pitch_damp * e_seb) / v + self.i_pitch, p_lo, g.pitch_max_rad)
        return pitch, throttle
