"""MAVSDK 4.x (native binding) Offboard attitude against ``swarm sitl``: a 25 deg bank held for 10 s.

One vehicle (``--vehicle``, API link ``udpin://127.0.0.1:14540+i+K``): arm, take off, then Offboard
attitude (MAVSDK streams SET_ATTITUDE_TARGET, quaternion + thrust, at 20 Hz by itself): roll 25 deg,
pitch ``--pitch-deg``, thrust ``--thrust``, held for 10 s of simulation time (timed with the vehicle's
ATTITUDE timestamps, so it is the same at any ``--speedup``). Then Offboard stop (HOLD).

The check: in a steady coordinated turn at bank phi and true airspeed V the heading turns at
psi_dot = g tan(phi) / V (lift tilted by phi supplies the centripetal force m V psi_dot, and
L cos(phi) = m g). The heading change over the hold is compared with the integral of
g tan(phi(t)) / V(t) over the measured roll and airspeed samples; it must agree within
``TURN_TOL`` = 10 %. Why 10 %: the terms the formula ignores are each a few percent here:
sideslip (the yaw loop only damps towards the coordinated yaw rate; this airframe holds the turn with
about 0.8 deg of sideslip, whose side force opposes 3-4 % of the centripetal force), the flight-path
angle gamma (the fixed pitch and thrust make the aircraft climb or sink a little; psi_dot scales
with cos(gamma)), and the estimates themselves (the reported heading is the attitude filter's, its
yaw only slowly aided by the GPS course; the airspeed is the pitot's, noisy and held between
samples). Measured: the heading turns 5-7 % less than predicted (the truth shows the same, so it is
the airframe, not the estimator). The held bank must also be within 3 deg of the command (mean),
the attitude loop's own accuracy.

Exit status 0 on success. Run it with::

    python -m swarmcli sitl scenarios/course3d.toml --count 1 --speedup 4
    python examples/mavsdk_offboard.py
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import sys
import time
from typing import Any

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, System
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

G_M_S2 = 9.80665
API_REMOTE_BASE = 14540
BANK_DEG = 25.0
HOLD_S = 10.0
SETTLE_S = 2.0
"""Simulation seconds allowed for the roll-in before the hold is measured."""
TURN_TOL = 0.10
BANK_TOL_DEG = 3.0


async def connect(port: int, timeout_s: float) -> tuple[Mavsdk, System]:
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = await mavsdk.first_autopilot(timeout_s=timeout_s)
    if system is None:
        mavsdk.destroy()
        raise TimeoutError(f"no autopilot on udp port {port} within {timeout_s:.0f} s")
    return mavsdk, system


async def wait_mode(t: TelemetryAsync, mode: FlightMode, timeout_s: float) -> None:
    """Poll the flight mode (the latest MAVSDK holds) until it is `mode`: a subscription reports
    changes only, and the switch may happen before the call that caused it returns."""
    end = time.monotonic() + timeout_s
    while (m := await t.flight_mode()) != mode:
        if time.monotonic() > end:
            raise TimeoutError(f"timed out after {timeout_s:.0f} s waiting for {mode.name} (in {m.name})")
        await asyncio.sleep(0.05)


class Recorder:
    """Latest airspeed (VFR_HUD) and every ATTITUDE sample: (time_s, roll_rad, yaw_rad, airspeed_m_s)."""

    def __init__(self, t: TelemetryAsync) -> None:
        self.t = t
        self.airspeed_m_s = math.nan
        self.samples: list[tuple[float, float, float, float]] = []
        self.recording = False
        self._tasks: list[asyncio.Task[None]] = []

    async def _airspeed(self) -> None:
        async for fw in self.t.subscribe_fixedwing_metrics():
            self.airspeed_m_s = float(fw.airspeed_m_s)

    async def _attitude(self) -> None:
        async for a in self.t.subscribe_attitude_euler():
            if self.recording and math.isfinite(self.airspeed_m_s):
                self.samples.append((a.timestamp_us * 1e-6, math.radians(a.roll_deg), math.radians(a.yaw_deg),
                                     self.airspeed_m_s))  # fmt: skip

    def start(self) -> None:
        self._tasks = [asyncio.ensure_future(self._airspeed()), asyncio.ensure_future(self._attitude())]

    async def stop(self) -> None:
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task

    def span_s(self) -> float:
        return self.samples[-1][0] - self.samples[0][0] if len(self.samples) > 1 else 0.0


def analyse(samples: list[tuple[float, float, float, float]]) -> dict[str, float]:
    """Heading change measured vs predicted by g tan(phi) / V over (time_s, roll_rad, yaw_rad, V) samples."""
    measured = predicted = 0.0
    for (t0, r0, y0, v0), (t1, r1, y1, v1) in zip(samples, samples[1:], strict=False):
        dt = t1 - t0
        measured += (y1 - y0 + math.pi) % (2 * math.pi) - math.pi
        predicted += 0.5 * (G_M_S2 * math.tan(r0) / v0 + G_M_S2 * math.tan(r1) / v1) * dt
    rolls = [math.degrees(s[1]) for s in samples]
    return {
        "measured_deg": math.degrees(measured),
        "predicted_deg": math.degrees(predicted),
        "roll_mean_deg": sum(rolls) / len(rolls),
        "roll_min_deg": min(rolls),
        "roll_max_deg": max(rolls),
        "airspeed_mean_m_s": sum(s[3] for s in samples) / len(samples),
        "span_s": samples[-1][0] - samples[0][0],
    }


async def main_async(args: argparse.Namespace) -> int:
    scale = min(1.0, 3.0 / args.speedup)  # slack: a loaded machine may not keep up the speedup
    mavsdk, system = await connect(API_REMOTE_BASE + args.port_offset + args.vehicle, max(30.0 * scale, 10.0))
    t = TelemetryAsync(system)
    action = ActionAsync(system)
    offboard = OffboardAsync(system)
    rec = Recorder(t)
    try:
        async with contextlib.aclosing(t.subscribe_health()) as hs, asyncio.timeout(30 * scale):
            async for h in hs:
                if h.is_global_position_ok and h.is_home_position_ok and h.is_armable:
                    break
        await action.arm()
        await action.takeoff()
        end = time.monotonic() + 20 * scale
        while await t.flight_mode() == FlightMode.HOLD:  # the boot mode, until AUTO.TAKEOFF shows
            if time.monotonic() > end:
                raise TimeoutError("the takeoff did not start")
            await asyncio.sleep(0.05)
        await wait_mode(t, FlightMode.HOLD, 120 * scale)  # AUTO.TAKEOFF hands over to HOLD at MIS_TAKEOFF_ALT
        pos = await t.position()
        print(f"airborne, {pos.relative_altitude_m:.1f} m above home, HOLD", flush=True)
        yaw_deg = (await t.attitude_euler()).yaw_deg
        setpoint = Attitude(roll_deg=BANK_DEG, pitch_deg=args.pitch_deg, yaw_deg=yaw_deg, thrust_value=args.thrust)
        await offboard.set_attitude(setpoint)  # a setpoint must exist before start
        await offboard.start()
        await wait_mode(t, FlightMode.OFFBOARD, 10 * scale)
        print(f"OFFBOARD: roll {BANK_DEG:g} deg, pitch {args.pitch_deg:g} deg, thrust {args.thrust:g}", flush=True)
        rec.start()
        t_start = (await t.attitude_euler()).timestamp_us * 1e-6
        end = time.monotonic() + 120 * scale
        # roll in, then hold: sample HOLD_S of simulation time
        while True:
            now_s = (await t.attitude_euler()).timestamp_us * 1e-6
            if not rec.recording and now_s - t_start >= SETTLE_S:
                rec.recording = True
            if rec.recording and rec.span_s() >= HOLD_S:
                break
            if time.monotonic() > end:
                raise TimeoutError("the offboard hold did not complete")
            mode = await t.flight_mode()
            if mode != FlightMode.OFFBOARD:
                raise RuntimeError(f"left OFFBOARD during the hold ({mode.name})")
            await asyncio.sleep(0.02)
        await rec.stop()
        await offboard.stop()
        await wait_mode(t, FlightMode.HOLD, 10 * scale)
        print("offboard stopped: HOLD", flush=True)
    finally:
        await rec.stop()
        mavsdk.destroy()
    a = analyse(rec.samples)
    err = abs(a["measured_deg"] - a["predicted_deg"]) / abs(a["predicted_deg"])
    print(
        f"held {a['span_s']:.1f} s: roll mean {a['roll_mean_deg']:.1f} deg (min {a['roll_min_deg']:.1f}, max "
        f"{a['roll_max_deg']:.1f}), airspeed {a['airspeed_mean_m_s']:.1f} m/s; heading change "
        f"{a['measured_deg']:.1f} deg, g tan(phi)/V predicts {a['predicted_deg']:.1f} deg ({100 * err:.1f} % off)",
        flush=True,
    )
    ok = err <= TURN_TOL and abs(a["roll_mean_deg"] - BANK_DEG) <= BANK_TOL_DEG
    print("coordinated turn: OK" if ok else "coordinated turn: FAILED", flush=True)
    return 0 if ok else 1


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--port-offset", type=int, default=0, help="the SITL's --port-offset")
    ap.add_argument("--vehicle", type=int, default=0, help="vehicle index (0-based)")
    ap.add_argument("--speedup", type=float, default=1.0, help="the SITL's --speedup (shortens the timeouts)")
    ap.add_argument("--pitch-deg", type=float, default=5.0, help="pitch setpoint in the turn, deg")
    ap.add_argument("--thrust", type=float, default=0.7, help="thrust setpoint in the turn, 0..1")
    args: Any = ap.parse_args()
    return asyncio.run(main_async(args))


if __name__ == "__main__":
    sys.exit(main())
