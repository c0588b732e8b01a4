"""The MAVLink side of one vehicle: its two links (API and GCS) and the microservice dispatch.

A :class:`VehicleNode` owns a :class:`~autopilot.vehicle.Vehicle` and two
:class:`~autopilot.transport.MavEndpoint` (PX4 SITL layout: API link local 14580+i -> 14540+i, GCS
link local 18570+i -> 14550). Received messages go to the command, mission, parameter and FTP
microservices and to the offboard / manual / time-sync handlers; each link has its own telemetry
schedule. Messages addressed to another system are ignored; anything that fails to decode or to
apply is logged and dropped, never raised into the simulation loop.

State changes leave at once, besides their streams: a HEARTBEAT when the mode or the armed state
changed, MISSION_CURRENT when the current mission item changed (MISSION_SET_CURRENT, an upload, or
the vehicle advancing), MISSION_ITEM_REACHED and STATUSTEXTs (a long text in chunks,
autopilot.statustext). :meth:`VehicleNode.publish` runs after
every step and, for what the input changed, after the input is handled (the SITL calls it between
steps too), so a client sees a change in the step it happens: PX4 sends MISSION_CURRENT at once on a
change, and a heartbeat at once lets a ground station see a mode change at the time it happened
rather than up to a second later. :meth:`VehicleNode.announce` sends every stream once, now (the
SITL does so when a lockstep client attaches: the client learns the vehicles' state and pose
without a step).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot.commands import Command, CommandHandler
from autopilot.fence import check_fence_plan, validate_fence_item, validate_rally_item
from autopilot.ftp import FtpServer
from autopilot.mission import MissionProtocol, Plan, check_mission_plan
from autopilot.modes import mode_from_custom_mode
from autopilot.offboard import global_int_target, local_ned_target
from autopilot.params import ParamProtocol
from autopilot.signing import LinkSigning
from autopilot.statustext import StatusTexts
from autopilot.telemetry import BUILDERS, DEFAULT_RATES_HZ, GCS_DEFAULT_RATES_HZ, Streams
from autopilot.transport import MavEndpoint, UdpLink
from autopilot.vehicle import Vehicle
from autopilot.wire import Encoded, encode

log = logging.getLogger(__name__)
M = mavlink

API_LOCAL_BASE = 14580
API_REMOTE_BASE = 14540
GCS_LOCAL_BASE = 18570
GCS_REMOTE_PORT = 14550


@dataclass(frozen=True)
class Ports:
    """UDP ports of one vehicle (all on ``host``)."""

    host: str
    api_local: int
    api_remote: int
    gcs_local: int
    gcs_remote: int

    @classmethod
    def px4(cls, index: int, offset: int = 0, host: str = "127.0.0.1") -> Ports:
        """PX4 SITL's layout for vehicle ``index`` (0-based), every port shifted by ``offset``."""
        return cls(
            host,
            API_LOCAL_BASE + index + offset,
            API_REMOTE_BASE + index + offset,
            GCS_LOCAL_BASE + index + offset,
            GCS_REMOTE_PORT + offset,
        )


def vehicle_plans(vehicle: Vehicle) -> dict[int, Plan]:
    """The plans a vehicle keeps, by MAV_MISSION_TYPE: its mission, geofence and rally points."""
    return {
        M.MAV_MISSION_TYPE_MISSION: Plan(lambda: vehicle.mission, vehicle.set_mission, check=check_mission_plan),
        M.MAV_MISSION_TYPE_FENCE: Plan(lambda: vehicle.fence_items, vehicle.set_fence, validate_fence_item,
                                       check_fence_plan),  # fmt: skip
        M.MAV_MISSION_TYPE_RALLY: Plan(lambda: vehicle.rally_items, vehicle.set_rally, validate_rally_item),
    }


class VehicleNode:
    """One vehicle's MAVLink presence; call :meth:`poll` for input and :meth:`publish` after each step."""

    def __init__(self, vehicle: Vehicle, ports: Ports, remote_host: str | None = None, count: int = 1) -> None:
        """count: vehicles in the swarm (spreads the telemetry phases of vehicle.index over the steps)."""
        self.v = vehicle
        self.ports = ports
        rhost = remote_host or ports.host
        sysid = vehicle.sysid
        self.api = MavEndpoint(
            UdpLink((ports.host, ports.api_local), (rhost, ports.api_remote), f"uav{sysid} api"), sysid
        )
        try:
            self.gcs = MavEndpoint(
                UdpLink((ports.host, ports.gcs_local), (rhost, ports.gcs_remote), f"uav{sysid} gcs"), sysid
            )
        except OSError:
            self.api.link.close()
            raise
        self.endpoints = [self.api, self.gcs]
        # stream phases differ by vehicle (phase = index / count): a swarm's messages spread over the steps
        # instead of every vehicle sending its 1 Hz messages in the same step (pacing jitter)
        phase = vehicle.index / max(1, count)
        self.streams = {
            id(self.api): Streams(DEFAULT_RATES_HZ, phase),
            id(self.gcs): Streams(GCS_DEFAULT_RATES_HZ, phase),
        }
        self.commands = CommandHandler(vehicle)
        self.params = ParamProtocol(vehicle.params, self._notify)
        self.mission = MissionProtocol(vehicle_plans(vehicle), vehicle.set_mission_current, self._notify)
        self.ftp = FtpServer()
        self.status_texts = StatusTexts()
        self._hb_state = (vehicle.mode, vehicle.armed)
        """(mode, armed) of the last HEARTBEAT sent: a change sends one at once."""

    def close(self) -> None:
        for ep in self.endpoints:
            ep.link.close()

    def fileno_list(self) -> list[int]:
        return [ep.link.fileno() for ep in self.endpoints]

    def _notify(self, text: str, severity: int) -> None:
        self.v.say(text, severity)

    # --- input --------------------------------------------------------------------------------

    def new_rx_tick(self) -> None:
        """Start a receive tick on both links: each parses a bounded number of datagrams until the next
        (autopilot.transport; the SITL starts one per control step)."""
        for ep in self.endpoints:
            ep.new_tick()

    def poll(self) -> int:
        """Read and handle every waiting message on both links; returns how many were handled."""
        n = 0
        for ep in self.endpoints:
            for msg in ep.receive():
                n += 1
                try:
                    if msg.get_type() == "SETUP_SIGNING":
                        self._setup_signing(ep, msg)
                        continue
                    self._handle(ep, msg)
                except Exception:  # noqa: BLE001 - one bad message must not stop the vehicle
                    log.exception("vehicle %d: error handling %s", self.v.sysid, msg.get_type())
        self.mission.tick()  # the sim also ticks every node's mission protocol between messages
        return n

    def _setup_signing(self, ep: MavEndpoint, msg: Any) -> None:
        """SETUP_SIGNING: the GCS link's key. Taken from the API link (the trusted one: loopback by default,
        as PX4 takes keys over USB only), or from the GCS link in a message signed with its current key
        (a key change, or an all-zero key and timestamp 0: signing off). Refused otherwise."""
        v = self.v
        if getattr(msg, "target_system", 0) != v.sysid:
            return
        key = bytes(bytearray(msg.secret_key))
        trusted = ep is self.api or (ep is self.gcs and ep.signing is not None and getattr(msg, "_link_signed", False))
        if not trusted:
            log.warning("vehicle %d: SETUP_SIGNING on the %s link refused (untrusted link)", v.sysid,
                        "GCS" if ep is self.gcs else "API")  # fmt: skip
            v.say("Signing setup refused: untrusted link", M.MAV_SEVERITY_WARNING)
            return
        if not any(key) and int(msg.initial_timestamp) == 0:
            self.gcs.signing = None
            v.say("GCS link signing disabled", M.MAV_SEVERITY_NOTICE)
            return
        if self.gcs.signing is None:
            self.gcs.signing = LinkSigning(key, link_id=1)
        self.gcs.signing.set_key(key, int(msg.initial_timestamp))
        v.say("GCS link signing enabled", M.MAV_SEVERITY_NOTICE)

    def _for_us(self, msg: Any) -> bool:
        target = getattr(msg, "target_system", 0)
        return target in (0, self.v.sysid)

    def _handle(self, ep: MavEndpoint, msg: Any) -> None:
        t = msg.get_type()
        v = self.v

        def send(m: Any) -> None:
            if isinstance(m, tuple):  # a pre-encoded message (autopilot.wire)
                ep.queue(m)
                ep.flush()
            else:
                ep.send(m)

        if t == "HEARTBEAT":
            # with signing on, an unsigned heartbeat (accepted: UNSIGNED_OK) does not count as the GCS's
            if (
                ep is self.gcs
                and msg.type == M.MAV_TYPE_GCS
                and (ep.signing is None or getattr(msg, "_link_signed", False))
            ):
                v.gcs_heartbeat_s = v.time_s
            return
        if not self._for_us(msg):
            return
        if t in ("COMMAND_LONG", "COMMAND_INT"):
            tc = getattr(msg, "target_component", 0)
            if tc not in (0, 1):
                return
            cmd = Command.from_msg(msg)
            result = self.commands.handle(cmd, self.streams[id(ep)], send)
            if result != M.MAV_RESULT_ACCEPTED:
                log.info("vehicle %d: command %d -> result %d", v.sysid, cmd.command, result)
            ep.send(M.MAVLink_command_ack_message(cmd.command, result, 0, 0, cmd.source[0], cmd.source[1]))
            return
        if self.params.handle(msg, send) or self.mission.handle(msg, send) or self.ftp.handle(msg, send):
            return
        if t == "SET_MODE":
            mode = mode_from_custom_mode(int(msg.custom_mode))
            if mode is None:
                log.warning("vehicle %d: SET_MODE custom_mode %#x not supported", v.sysid, msg.custom_mode)
                v.say("Mode not supported", M.MAV_SEVERITY_WARNING)
            else:
                v.set_mode(mode)
            return
        if t == "SET_ATTITUDE_TARGET":
            self._attitude_target(msg)
            return
        if t == "SET_POSITION_TARGET_LOCAL_NED":
            local_ned_target(v, msg)
            return
        if t == "SET_POSITION_TARGET_GLOBAL_INT":
            global_int_target(v, msg)
            return
        if t == "MANUAL_CONTROL":

            def norm(x: int) -> float:
                return max(-1.0, min(1.0, x / 1000.0)) if -1000 <= x <= 1000 else 0.0

            thr = max(0.0, min(1.0, msg.z / 1000.0)) if 0 <= msg.z <= 1000 else 0.5
            v.manual = (norm(msg.x), norm(msg.y), norm(msg.r), thr)
            return
        if t == "TIMESYNC":
            if msg.tc1 == 0:
                ep.send(M.MAVLink_timesync_message(int(v.time_s * 1e9), msg.ts1))
            return
        if t == "PING":
            if msg.target_system == 0:
                ep.send(M.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()))
            return
        log.debug("vehicle %d: ignoring %s", v.sysid, t)

    def _attitude_target(self, msg: Any) -> None:
        mask = int(msg.type_mask)
        q = np.array([float(x) for x in msg.q])
        quat = None
        if not mask & M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            n = float(np.linalg.norm(q))
            if not (math.isfinite(n) and 0.5 < n < 1.5):
                log.warning("vehicle %d: SET_ATTITUDE_TARGET with a bad quaternion %s ignored", self.v.sysid, q)
                return
            quat = q / n
        rates = np.array([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate], dtype=float)
        rates_mask = (
            M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
            | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
            | M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
        )
        body = None if (mask & rates_mask) == rates_mask or not np.all(np.isfinite(rates)) else rates
        thrust = None
        if not mask & M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE and math.isfinite(msg.thrust):
            thrust = float(msg.thrust)
        self.v.set_attitude_target(quat, body, thrust, self.v.time_s)

    # --- output -------------------------------------------------------------------------------

    def publish(self, time_s: float) -> None:
        """Send what is due at time_s on both links, then queued STATUSTEXTs and state changes
        (module docstring): a HEARTBEAT after a mode or arming change, MISSION_CURRENT after a
        change of the current item, MISSION_ITEM_REACHED.

        Each message is built and packed once per step, however many links it goes to; each link
        frames it with its own sequence number and sends the step's frames in one datagram.
        """
        self._publish(time_s, everything=False)

    def announce(self, time_s: float) -> None:
        """Send every stream of each link once, now (and what publish would); the streams due now
        move on to their next slot (this frame carried them), the others keep their schedule."""
        self._publish(time_s, everything=True)

    def _publish(self, time_s: float, everything: bool) -> None:
        v = self.v
        ev = v.events
        due = [self.streams[id(ep)].due(time_s) for ep in self.endpoints]
        if everything:
            due = [list(self.streams[id(ep)].interval_s) for ep in self.endpoints]
        hb_state = (v.mode, v.armed)
        hb_now = hb_state != self._hb_state
        if not (due[0] or due[1] or ev.texts or ev.reached or ev.mission_current_changed or hb_now):
            return
        hb_id = M.MAVLINK_MSG_ID_HEARTBEAT
        if hb_now or hb_id in due[0] or hb_id in due[1]:
            self._hb_state = hb_state
        cache: dict[int, list[Encoded]] = {}
        extra: list[Encoded] = []
        for sev, text in ev.texts:
            extra += [encode(m) for m in self.status_texts.messages(sev, text)]
        for seq in ev.reached:
            extra.append(encode(M.MAVLink_mission_item_reached_message(seq)))
        if ev.mission_current_changed:
            extra.append(encode(BUILDERS[M.MAVLINK_MSG_ID_MISSION_CURRENT](v)))
        ev.texts.clear()
        ev.reached.clear()
        ev.mission_current_changed = False
        for ep, ep_due in zip(self.endpoints, due, strict=True):
            if hb_now and hb_id not in ep_due:
                ep_due = [hb_id, *ep_due]  # the change at once, whatever the link's heartbeat slot
            todo: list[Encoded] = []
            for mid in ep_due:
                encs = cache.get(mid)
                if encs is None:
                    encs = cache[mid] = _encode_all(BUILDERS[mid](v))
                todo += encs
            todo += extra
            if todo:
                ep.queue_many(todo)
                ep.flush()


def _encode_all(out: Any) -> list[Encoded]:
    """A builder's result (None, a message, an Encoded, or a list of them) as a list of Encoded."""
    if out is None:
        return []
    items = out if isinstance(out, list) else [out]
    return [x if isinstance(x, tuple) else encode(x) for x in items]
