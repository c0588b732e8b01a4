"""A MAVProxy module: ``px4mode MODE`` switches a PX4 vehicle's mode, from a script (``--cmd``) too.

Why a module: MAVProxy 1.8.75's own ``mode`` command does not work with PX4 autopilots. It looks the
name up in pymavlink's ``px4_map``, whose entries are (base_mode, main_mode, sub_mode) tuples, and
passes the tuple to ``set_mode``, which packs it as COMMAND_LONG.param1: MAVProxy prints
"ERROR in command ['LOITER']: required argument is not a float" and sends nothing (real PX4 or this
SITL alike). And ``--cmd`` runs before the first HEARTBEAT, when the link has no vehicle to talk to.

``px4mode MODE`` sends DO_SET_MODE (param1 = base_mode with CUSTOM_MODE_ENABLED, param2 = PX4 main
mode, param3 = sub mode, as QGroundControl does) to MAVProxy's target system once that system's
HEARTBEAT has been seen, repeats it every second until the HEARTBEAT reports the mode, then prints
``px4mode: vehicle N in MODE``. Use it non-interactively::

    PYTHONPATH=examples mavproxy.py --master=udpin:127.0.0.1:14550 --target-system=2 \\
        --non-interactive --cmd="module load mavproxy_px4mode; px4mode LOITER"
"""

from __future__ import annotations

import time
from typing import Any

from MAVProxy.modules.lib import mp_module
from pymavlink import mavutil

RETRY_S = 1.0


class Px4ModeModule(mp_module.MPModule):  # type: ignore[misc]
    def __init__(self, mpstate: Any) -> None:
        super().__init__(mpstate, "px4mode", "PX4 mode switch that works from --cmd")
        self.add_command("px4mode", self.cmd_px4mode, "switch a PX4 vehicle's mode", ["(MODE)"])
        self.pending: str | None = None
        self.seen_target = False
        self.last_sent_s = 0.0

    def cmd_px4mode(self, args: list[str]) -> None:
        if len(args) != 1 or args[0].upper() not in mavutil.px4_map:
            print("usage: px4mode MODE, MODE one of " + " ".join(sorted(mavutil.px4_map)))
            return
        self.pending = args[0].upper()
        self.last_sent_s = 0.0
        self._send()

    def _send(self) -> None:
        if self.pending is None or not self.seen_target or time.monotonic() - self.last_sent_s < RETRY_S:
            return
        base, main, sub = mavutil.px4_map[self.pending]
        self.master.mav.command_long_send(
            self.settings.target_system, self.settings.target_component, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0,
            base, main, sub, 0, 0, 0, 0,
        )  # fmt: skip
        self.last_sent_s = time.monotonic()

    def mavlink_packet(self, m: Any) -> None:
        if m.get_type() != "HEARTBEAT" or m.get_srcSystem() != self.settings.target_system:
            return
        if m.autopilot != mavutil.mavlink.MAV_AUTOPILOT_PX4:
            return
        self.seen_target = True
        if self.pending is not None:
            if mavutil.interpret_px4_mode(m.base_mode, m.custom_mode) == self.pending:
                print(f"px4mode: vehicle {m.get_srcSystem()} in {self.pending}", flush=True)
                self.pending = None
            else:
                self._send()

    def idle_task(self) -> None:
        self._send()


def init(mpstate: Any) -> Px4ModeModule:
    """MAVProxy's module entry point."""
    return Px4ModeModule(mpstate)
