"""COMMAND_LONG / COMMAND_INT: deduplication, dispatch to the concerns, COMMAND_ACK.

Every command gets one COMMAND_ACK with its id, addressed to the sender. A
retransmission (confirmation > 0) within ``DEDUP_WINDOW_S`` wall seconds gets the
cached answer without running again (MAVLink command protocol). The dispatch table
is PX4's set of commands a companion computer or ground station sends.
"""

from __future__ import annotations

import math
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.sitl import telemetry as tm
from sim.sitl.endpoint_core import ACCEPTED, DENIED, FAILED, UNSUPPORTED, log
from sim.sitl.link import Received
from sim.sitl.messages import protocol_version

FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: force (PX4 and ArduPilot)
DEDUP_WINDOW_S = 3.0  # wall seconds a retransmitted command gets the cached ACK
MAV_CMD_REQUEST_PROTOCOL_VERSION = 519
MSG_ID_PROTOCOL_VERSION = 300


def msg_id_ok(value: float) -> bool:
    """A message id a command may name (MESSAGE_INTERVAL carries it as uint16)."""
    return math.isfinite(value) and 0 <= value <= 0xFFFF and value == int(value)


class CommandHandler:
    """Runs commands; the requests themselves live in arming, flight_modes, mission."""

    def _on_command(self, rx: Received, command: int, p: list[float], confirmation: int) -> None:
        self.stats.commands += 1
        src = (rx.msg.get_srcSystem(), rx.msg.get_srcComponent())
        key = (src, command, tuple(float(x) if math.isfinite(x) else str(x) for x in p))
        now = time.monotonic()
        for k in [k for k, (_, t0) in self._ack_cache.items() if now - t0 > DEDUP_WINDOW_S]:
            del self._ack_cache[k]
        if confirmation > 0 and key in self._ack_cache:
            result = self._ack_cache[key][0]  # a retransmission: same answer, no re-run
        else:
            try:
                result = self.command(command, p, rx)
            except Exception:  # a bad parameter must never take the vehicle down
                self.stats.command_errors += 1
                log.exception("vehicle %d: command %d failed", self.index, command)
                result = FAILED
            self._ack_cache[key] = (result, now)
        ack = mavlink.MAVLink_command_ack_message(command, result, 0, 0, src[0], src[1])
        self.send(rx.link, ack, rx.addr)

    def command(self, command: int, p: list[float], rx: Received) -> int:
        """Execute one command; returns a MAV_RESULT."""
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                return self.arm_request(force=p[1] == FORCE_MAGIC)
            if p[0] == 0.0:
                return self.disarm_request(force=p[1] == FORCE_MAGIC)
            return DENIED
        if command == mavlink.MAV_CMD_NAV_TAKEOFF:
            return self.takeoff_request(p[6])
        if command == mavlink.MAV_CMD_NAV_LAND:
            return self.land_request()
        if command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self.rtl_request()
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            return self.set_mode_request(p[0], p[1], p[2])
        if command == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
            return self.hold_request()
        if command == mavlink.MAV_CMD_MISSION_START:
            return self.mission_start_request(p[0])
        if command == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            return self.mission_set_current_request(p[0])
        if command == mavlink.MAV_CMD_DO_REPOSITION:
            lat, lon = p[4], p[5]
            if rx.msg.get_type() == "COMMAND_INT":  # x, y are degE7 there
                lat, lon = lat / 1e7, lon / 1e7
            return self.reposition_request(lat, lon, p[6], p[3])
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            if not (msg_id_ok(p[0]) and math.isfinite(p[1])):
                return DENIED
            ok = self.streams[id(rx.link)].set_interval(int(p[0]), p[1])
            return ACCEPTED if ok else DENIED
        if command == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            if not msg_id_ok(p[0]):
                return DENIED
            iv = self.streams[id(rx.link)].interval_us(int(p[0]))
            self.send(rx.link, mavlink.MAVLink_message_interval_message(int(p[0]), iv), rx.addr)
            return ACCEPTED
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(p[0], rx)
        if command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self.send(rx.link, self.autopilot_version(), rx.addr)
            return ACCEPTED
        if command == MAV_CMD_REQUEST_PROTOCOL_VERSION:
            # PX4 (mavlink_receiver.cpp) ACKs, then sends PROTOCOL_VERSION.
            self.send_later(rx.link, protocol_version(), rx.addr)
            return ACCEPTED
        if command == mavlink.MAV_CMD_GET_HOME_POSITION:
            self.send(rx.link, self.build("HOME_POSITION", rx.link), rx.addr)
            return ACCEPTED
        return UNSUPPORTED

    def _request_message(self, msg_id: float, rx: Received) -> int:
        if not msg_id_ok(msg_id):
            return DENIED
        msg_id = int(msg_id)
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            name = "AUTOPILOT_VERSION"
        elif msg_id == MSG_ID_PROTOCOL_VERSION:
            self.send_later(rx.link, protocol_version(), rx.addr)
            return ACCEPTED
        else:
            name = tm.NAMES_BY_ID.get(msg_id)
        if name is None or name == "NAMED_VALUE_INT":
            return DENIED
        reply = self.build(name, rx.link)
        if reply is None:
            return DENIED
        # The ACK goes first (PX4 order), so the message is sent after this returns.
        self.send_later(rx.link, reply, rx.addr)
        return ACCEPTED
