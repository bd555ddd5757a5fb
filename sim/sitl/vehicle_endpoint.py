"""One simulated vehicle as a PX4-like MAVLink system.

The endpoint is driven by the runtime with simulated time ``t``:

- :meth:`handle` for every accepted incoming message,
- :meth:`update` after every physics step (mode logic, timeouts, failsafes),
- :meth:`stream` to send whatever telemetry is due on each link.

It talks to the physics only through the ``sim.drone.Vehicle`` contract (arm, disarm,
takeoff, land, hold, velocity/position setpoints, estimated state, landed flag).
Everything on the wire is NED; frames change only through ``flightvf.frames``.

One concern per module, as MAVSDK splits its plugins: ``arming``, ``flight_modes``,
``offboard``, ``failsafe``, ``commands``, ``streaming``, ``mission_flight`` (mixins on
the shared state of ``endpoint_core``), and the protocol services ``param_service``,
``mission`` and ``ftp``. This module only routes messages to them.
"""

from __future__ import annotations

import time

from sim.sitl import px4_modes as px4
from sim.sitl.arming import Arming
from sim.sitl.commands import FORCE_MAGIC, CommandHandler, msg_id_ok
from sim.sitl.endpoint_core import (
    ACCEPTED,
    CAPABILITIES_COMMON,
    DENIED,
    FAILED,
    PX4_VERSION,
    STREAM_PROOF_S,
    TEMPORARILY_REJECTED,
    UNSUPPORTED,
    EndpointCore,
    EndpointStats,
)
from sim.sitl.failsafe import OffboardFailsafe
from sim.sitl.flight_modes import FlightModes
from sim.sitl.ftp import ftp_message
from sim.sitl.link import Received
from sim.sitl.messages import TimesyncReply
from sim.sitl.mission import MissionResponder
from sim.sitl.mission_flight import MissionFlight
from sim.sitl.offboard import STREAM_GAP_S, OffboardSetpoints
from sim.sitl.param_service import ParamService
from sim.sitl.streaming import TelemetryStreams

__all__ = [
    "ACCEPTED",
    "CAPABILITIES_COMMON",
    "DENIED",
    "FAILED",
    "FORCE_MAGIC",
    "PX4_VERSION",
    "STREAM_GAP_S",
    "STREAM_PROOF_S",
    "TEMPORARILY_REJECTED",
    "UNSUPPORTED",
    "EndpointStats",
    "VehicleEndpoint",
    "msg_id_ok",
]

_TARGETED = {
    "COMMAND_LONG",
    "COMMAND_INT",
    "SET_POSITION_TARGET_LOCAL_NED",
    "PARAM_REQUEST_LIST",
    "PARAM_REQUEST_READ",
    "PARAM_SET",
    "MISSION_REQUEST_LIST",
    "MISSION_COUNT",
    "MISSION_CLEAR_ALL",
    "MISSION_REQUEST_INT",
    "MISSION_REQUEST",
    "MISSION_SET_CURRENT",
    "MISSION_ITEM_INT",
    "MISSION_ITEM",
    "MISSION_ACK",
    "FILE_TRANSFER_PROTOCOL",
}


class VehicleEndpoint(
    Arming,
    FlightModes,
    OffboardSetpoints,
    OffboardFailsafe,
    MissionFlight,
    CommandHandler,
    TelemetryStreams,
    EndpointCore,
):
    """PX4 personality. ``links`` are the API link first, then the GCS link (optional)."""

    def init_services(self) -> None:
        # The quiet OFFBOARD steps of update() are PX4's mode logic doing nothing; a
        # personality with its own (ArduPilot's GUIDED timeout) runs it at every step.
        # False: the full logic at every step (the reference they are tested against).
        cls = type(self)
        self._quiet_offboard = (
            cls.mode_logic is FlightModes.mode_logic
            and cls.auto_disarm is Arming.auto_disarm
            and cls.check_offboard_loss is OffboardFailsafe.check_offboard_loss
        )
        self.param_service = ParamService(self)
        self.mission = MissionResponder()
        self._ack_cache = {}

    # ---------------------------------------------------------------- inbound

    def handle(self, rx: Received, t: float) -> bool:
        """Act on one message; True when it was an accepted setpoint that ticks a
        lockstep world (not one sent again for a state already stepped on)."""
        self.t = t
        msg = rx.msg
        kind = msg.get_type()
        if kind in _TARGETED and not self._for_us(msg):
            self.stats.wrong_target += 1
            return False
        if kind == "COMMAND_LONG":
            p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6]
            self._on_command(rx, msg.command, [*p, msg.param7], msg.confirmation)
        elif kind == "COMMAND_INT":
            p = [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y)]
            self._on_command(rx, msg.command, [*p, msg.z], 0)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            return self._on_setpoint(msg, t)
        elif kind == "SET_MODE":
            if msg.target_system in (0, self.sysid):
                self.set_mode_request(msg.base_mode, msg.custom_mode)
        elif kind.startswith("PARAM_"):
            self.param_service.handle(rx)
        elif kind.startswith("MISSION_"):
            for reply in self.mission.handle(msg, time.monotonic(), (rx.link, rx.addr)):
                self.send(rx.link, reply, rx.addr)
            self._mission_notices()
        elif kind == "FILE_TRANSFER_PROTOCOL":
            reply = ftp_message(msg)
            if reply is not None:
                self.send(rx.link, reply, rx.addr)
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                # The reply is addressed to the requester (MAVLink timesync, PX4).
                src = (msg.get_srcSystem(), msg.get_srcComponent())
                self.send(rx.link, TimesyncReply(int(t * 1e9), msg.ts1, *src), rx.addr)
        return False

    def _for_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.sysid) and tc in (0, self.compid)

    def _mission_notices(self) -> None:
        notices, self.mission.notices = self.mission.notices, []
        for severity, text in notices:
            self.statustext(severity, text)

    # ---------------------------------------------------------------- update

    def update(self, t: float) -> None:
        """Mode logic after a physics step at simulated time ``t``."""
        self.t = t
        # Armed and airborne in OFFBOARD, no failsafe, the stream fresh (check_offboard_loss's
        # own test): nothing below changes anything (has_taken_off is set, landed_since
        # None, auto_disarm needs landed). This is most steps of a flight, 240 a second;
        # the full logic cost ~4 us each.
        if (
            self.failsafe is None
            and self.landed_since is None
            and self.has_taken_off
            and self._quiet_offboard
            and self.mode == px4.OFFBOARD
            and not self.offboard_stream_lost(t)
        ):
            v = self.vehicle
            if v.armed and not v.landed:
                return
        if self._was_armed and not self.armed:
            # The simulator disarms by itself at touchdown in land mode.
            if self.mode == px4.AUTO_MISSION and self.mission_phase == "land":
                self._item_reached(self.mission.store.current)
                self.mission_done = True
                self.mission_phase = None
            self._after_disarm("Landing detected, disarmed")
        if not self.armed:
            if self.mode == px4.OFFBOARD and not self.offboard_available():
                self.mode = px4.AUTO_LOITER
            return
        landed = self.landed
        if not landed:
            if not self.has_taken_off:
                self.has_taken_off = True
            self.landed_since = None
        elif self.landed_since is None:
            self.landed_since = t
        # In offboard control the mode logic reads no state (the offboard-loss check runs
        # on setpoint times): building the estimate's record at every physics step cost
        # the lockstep tick ~8 us a step. Built later, it is the same record (the noise
        # is drawn when the sample is taken).
        s = None if self.mode == px4.OFFBOARD else self.vehicle.estimated_state()
        self.mode_logic(t, s)
        if self.armed:
            self.auto_disarm(t, landed)

    def poll_services(self) -> None:
        """Protocol retries and timeouts (wall clock), once per runtime round."""
        for msg, where in self.mission.poll():
            if where is not None:
                link, addr = where
                self.send(link, msg, addr)
        self._mission_notices()

    # ----------------------------------------------------------------- state

    def describe(self) -> dict:
        s = self._snap
        return {
            "index": self.index,
            "sysid": self.sysid,
            "mode": self.mode_name(),
            "armed": self.armed,
            "failsafe": self.failsafe,
            "t": round(self.t, 3),
            "pos_ned": [round(float(x), 3) for x in s.pos_ned],
            "setpoints": self.stats.setpoints,
            "rejected_setpoints": self.stats.rejected_setpoints,
            "repeated_setpoints": self.stats.repeated_setpoints,
            "mission": dict(self.mission.stats),
        }
