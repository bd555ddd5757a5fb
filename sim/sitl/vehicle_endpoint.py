"""One simulated vehicle as a PX4-like MAVLink system: modes, commands, offboard, failsafes.

The endpoint is driven by the runtime with simulated time ``t``:

- :meth:`handle` for every accepted incoming message,
- :meth:`update` after every physics step (mode logic, timeouts, failsafes),
- :meth:`stream` to send whatever telemetry is due on each link.

It talks to the physics only through the ``sim.drone.Vehicle`` contract (arm, disarm,
takeoff, land, hold, velocity/position setpoints, estimated state, landed flag).
Everything on the wire is NED; frames change only through ``flightvf.frames``.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from flightvf.frames import enu_to_ned, ned_to_enu, yaw_ned_to_enu
from sim.sitl import px4_modes as px4
from sim.sitl import telemetry as tm
from sim.sitl.link import Received, UdpLink
from sim.sitl.mission import MissionResponder
from sim.sitl.params import BYTEWISE, PX4_PARAMS, ParamError, ParamStore
from sim.sitl.setpoints import PX4_FRAMES, Setpoint, SetpointError, clamp_velocity, decode_local_ned

log = logging.getLogger(__name__)

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED

FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: force (PX4 and ArduPilot)
STREAM_GAP_S = 0.5  # a setpoint stream slower than 2 Hz is broken (PX4 offboard docs)
STREAM_PROOF_S = 1.0  # PX4 enables offboard after the signal has lasted > 1 s
TAKEOFF_TOLERANCE_M = 0.1
RTL_ARRIVED_M = 0.3
DEDUP_WINDOW_S = 3.0  # wall seconds a retransmitted command gets the cached ACK
PX4_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # v1.15.0 release

CAPABILITIES_COMMON = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
)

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
}


@dataclass
class EndpointStats:
    commands: int = 0
    setpoints: int = 0
    rejected_setpoints: int = 0
    wrong_target: int = 0
    command_errors: int = 0
    last_reject_reason: str = ""


class VehicleEndpoint:
    """PX4 personality. ``links`` are the API link first, then the GCS link (optional)."""

    autopilot = mavlink.MAV_AUTOPILOT_PX4
    param_defs = PX4_PARAMS
    param_encoding = BYTEWISE
    frames = PX4_FRAMES
    capabilities = CAPABILITIES_COMMON | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE

    def __init__(
        self,
        vehicle,
        *,
        index: int,
        sysid: int,
        links: list[UdpLink],
        rates: list[dict[str, float]],
        home: tm.Home | None = None,
        compid: int = mavlink.MAV_COMP_ID_AUTOPILOT1,
        ready_time: float = 1.0,
        params: dict[str, float] | None = None,
        offboard_proof_time: float = STREAM_PROOF_S,
    ) -> None:
        if len(rates) != len(links):
            raise ValueError("one rate table per link")
        self.vehicle = vehicle
        self.index = index
        self.sysid = sysid
        self.compid = compid
        self.links = links
        self.streams = {id(link): tm.StreamScheduler(r) for link, r in zip(links, rates)}
        self.home = home or tm.Home()
        self.ready_time = ready_time
        # PX4's docs: offboard after > 1 s of setpoints; its source only asks for a
        # setpoint newer than COM_OF_LOSS_T. 0 gives the latter (MAVSDK's start()).
        self.offboard_proof_time = float(offboard_proof_time)
        self.params = ParamStore(self.param_defs, self.param_encoding)
        for name in ("MAV_SYS_ID", "SYSID_THISMAV"):
            if name in self.params:
                self.params.set(name, sysid, force=True)
        for name, value in (params or {}).items():
            self.params.set(name, value)
        self.mission = MissionResponder()
        self.stats = EndpointStats()
        self.wall_epoch = time.time()
        self.t = 0.0
        self.mode = self.initial_mode()
        self.failsafe: str | None = None
        self.failsafe_t0 = 0.0
        self.failsafe_action_done = False
        self.sp_last: float | None = None
        self.sp_stream_start = 0.0
        self.last_setpoint: Setpoint | None = None
        self.setpoint_applied_t: float | None = None
        self.takeoff_z: float | None = None
        self.has_taken_off = False
        self.arm_t = 0.0
        self.landed_since: float | None = None
        self.rtl_phase: str | None = None
        self._was_armed = self.armed
        self._pending = None
        self._ack_cache: dict[tuple, tuple[int, float]] = {}
        self._last_hb_wall = 0.0
        self._last_reject_log = 0.0
        s = vehicle.estimated_state()
        self.home_enu = np.array(s.pos, dtype=float)
        self.ground_z = float(getattr(vehicle, "ground_z", 0.0))
        self._snap = tm.snapshot(0.0, s, self.home_enu)
        self._airframe_params()

    def _airframe_params(self) -> None:
        """Velocity limits default to what the airframe can fly (PX4's are for big quads)."""
        lim = getattr(getattr(self.vehicle, "airframe", None), "limits", None)
        if lim is None:
            return
        for name, value in (
            ("MPC_XY_VEL_MAX", lim.max_velocity_xy),
            ("MPC_Z_VEL_MAX_UP", lim.max_velocity_up),
            ("MPC_Z_VEL_MAX_DN", lim.max_velocity_down),
            ("MPC_TKO_SPEED", lim.takeoff_speed),
            ("MPC_LAND_SPEED", lim.land_speed),
        ):
            if name in self.params:
                self.params.set(name, value, force=True)

    # ------------------------------------------------------------------ helpers

    def initial_mode(self):
        return px4.AUTO_LOITER

    def param(self, name: str) -> float:
        return self.params.get(name)

    @property
    def armed(self) -> bool:
        return bool(self.vehicle.armed)

    @property
    def landed(self) -> bool:
        return bool(self.vehicle.landed)

    def prearm_ok(self, t: float | None = None) -> bool:
        return (self.t if t is None else t) >= self.ready_time

    def send(self, link: UdpLink, msg, to=None) -> None:
        link.send(msg, self.sysid, self.compid, to)

    def broadcast(self, msg) -> None:
        for link in self.links:
            self.send(link, msg)

    def statustext(self, severity: int, text: str) -> None:
        log.info("vehicle %d: %s", self.index, text)
        self.broadcast(mavlink.MAVLink_statustext_message(severity, text[:50].encode()))

    def _reject_log(self, text: str) -> None:
        self.stats.last_reject_reason = text
        now = time.monotonic()
        if now - self._last_reject_log > 1.0:
            self._last_reject_log = now
            log.warning(
                "vehicle %d: %s (rejected so far: %d)",
                self.index,
                text,
                self.stats.rejected_setpoints,
            )

    # ------------------------------------------------------------- mode output

    def custom_mode(self) -> int:
        return self.mode.custom_mode

    def base_mode(self) -> int:
        return px4.base_mode_flags(self.mode, self.armed)

    def mode_name(self) -> str:
        return self.mode.name

    def system_status(self) -> int:
        if self.failsafe is not None:
            return mavlink.MAV_STATE_CRITICAL
        return mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY

    def heartbeat(self):
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR,
            self.autopilot,
            self.base_mode(),
            self.custom_mode(),
            self.system_status(),
            3,
        )

    def landed_state(self) -> int:
        if not self.armed or (self.landed and not self.is_taking_off()):
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.is_taking_off():
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.is_landing():
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def is_taking_off(self) -> bool:
        return self.mode == px4.AUTO_TAKEOFF and self.takeoff_z is not None

    def is_landing(self) -> bool:
        return self.mode in (px4.AUTO_LAND, px4.AUTO_PRECLAND) or self.rtl_phase == "land"

    # -------------------------------------------------------------- telemetry

    def build(self, name: str, link: UdpLink):
        s, h = self._snap, self.home
        if name == "HEARTBEAT":
            return self.heartbeat()
        if name == "SYS_STATUS":
            errors = link.stats.bad_data + link.stats.truncated + link.stats.rejected_signature
            return tm.sys_status(
                self.prearm_ok(),
                self.armed,
                errors,
                voltage=float(getattr(self.vehicle, "battery_voltage", 16.2)),
                remaining=float(getattr(self.vehicle, "battery_remaining", 1.0)),
            )
        if name == "EXTENDED_SYS_STATE":
            return tm.extended_sys_state(self.landed_state())
        if name == "LOCAL_POSITION_NED":
            return tm.local_position_ned(s)
        if name == "ATTITUDE":
            return tm.attitude(s)
        if name == "ATTITUDE_QUATERNION":
            return tm.attitude_quaternion(s)
        if name == "GLOBAL_POSITION_INT":
            return tm.global_position_int(s, h)
        if name == "GPS_RAW_INT":
            return tm.gps_raw_int(s, h)
        if name == "ALTITUDE":
            return tm.altitude(s, h)
        if name == "VFR_HUD":
            return tm.vfr_hud(s, h, 50 if self.armed and not self.landed else 0)
        if name == "HOME_POSITION":
            return tm.home_position(s, h)
        if name == "TIMESYNC":
            return mavlink.MAVLink_timesync_message(0, int(self.t * 1e9))
        if name == "SYSTEM_TIME":
            return mavlink.MAVLink_system_time_message(
                int((self.wall_epoch + self.t) * 1e6), s.time_boot_ms
            )
        if name == "AUTOPILOT_VERSION":
            return self.autopilot_version()
        if name == "BATTERY_STATUS":
            af = getattr(self.vehicle, "airframe", None)
            return tm.battery_status(
                float(getattr(self.vehicle, "battery_voltage", 4.2)),
                float(getattr(self.vehicle, "battery_remaining", 1.0)),
                int(getattr(af, "battery_cells", 1)),
            )
        if name == "POSITION_TARGET_LOCAL_NED":
            # Only while a setpoint is being flown (offboard / guided).
            if self.last_setpoint is None or self.setpoint_applied_t is None:
                return None
            return tm.position_target_local_ned(s, self.last_setpoint)
        raise KeyError(name)

    def named_values(self, link: UdpLink) -> list:
        """Link and signing counters, one NAMED_VALUE_INT each (names <= 10 chars)."""
        c = link.signing.counters
        ms = self._snap.time_boot_ms
        values = {
            "RX_BAD": link.stats.bad_data + link.stats.truncated,
            "SIG_OK": c["accepted_signed"],
            "SIG_UNSGN": c["rejected_unsigned"],
            "SIG_BAD": c["rejected_bad_signature"],
            "SIG_REPLAY": c["rejected_replay"],
            "SP_REJECT": self.stats.rejected_setpoints,
        }
        return [
            mavlink.MAVLink_named_value_int_message(ms, k.encode(), int(v))
            for k, v in values.items()
        ]

    def autopilot_version(self):
        uid = (0x5346_0000 + self.sysid) & 0xFFFFFFFFFFFFFFFF
        return mavlink.MAVLink_autopilot_version_message(
            self.capabilities,
            PX4_VERSION,
            PX4_VERSION,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0,
            0,
            uid,
            [0] * 18,
        )

    def stream(self, t: float) -> None:
        """Send what is due on each link at simulated time ``t``."""
        self.t = t
        self._snap = tm.snapshot(t, self.vehicle.estimated_state(), self.home_enu)
        for link in self.links:
            for name in self.streams[id(link)].due(t):
                if name == "NAMED_VALUE_INT":
                    for m in self.named_values(link):
                        self.send(link, m)
                    continue
                msg = self.build(name, link)
                if msg is not None:
                    self.send(link, msg)
                if name == "HEARTBEAT":
                    self._last_hb_wall = time.monotonic()

    def wall_heartbeat(self) -> None:
        """A heartbeat at least once per wall second, also when simulated time stalls."""
        if time.monotonic() - self._last_hb_wall >= 1.0:
            self._last_hb_wall = time.monotonic()
            self.broadcast(self.heartbeat())

    # ---------------------------------------------------------------- inbound

    def handle(self, rx: Received, t: float) -> bool:
        """Act on one message; True when it was an accepted setpoint (a lockstep tick)."""
        self.t = t
        msg = rx.msg
        kind = msg.get_type()
        if kind in _TARGETED and not self._for_us(msg):
            self.stats.wrong_target += 1
            return False
        if kind == "COMMAND_LONG":
            self._on_command(
                rx,
                msg.command,
                [
                    msg.param1,
                    msg.param2,
                    msg.param3,
                    msg.param4,
                    msg.param5,
                    msg.param6,
                    msg.param7,
                ],
                msg.confirmation,
            )
        elif kind == "COMMAND_INT":
            self._on_command(
                rx,
                msg.command,
                [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z],
                0,
            )
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            return self._on_setpoint(msg, t)
        elif kind == "SET_MODE":
            if msg.target_system in (0, self.sysid):
                self.set_mode_request(msg.base_mode, msg.custom_mode)
        elif kind.startswith("PARAM_"):
            self._on_param(rx)
        elif kind.startswith("MISSION_"):
            for reply in self.mission.handle(msg):
                self.send(rx.link, reply, rx.addr)
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                self.send(rx.link, mavlink.MAVLink_timesync_message(int(t * 1e9), msg.ts1), rx.addr)
        return False

    def _for_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.sysid) and tc in (0, self.compid)

    # ---------------------------------------------------------------- params

    def _on_param(self, rx: Received) -> None:
        msg, link = rx.msg, rx.link
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            for name in self.params.names():
                self.send(link, self.params.value_message(name), rx.addr)
        elif kind == "PARAM_REQUEST_READ":
            name = _param_name(msg.param_id)
            try:
                if msg.param_index >= 0:
                    name = self.params.name_at(msg.param_index)
                self.send(link, self.params.value_message(name), rx.addr)
            except ParamError as exc:
                log.info("vehicle %d: PARAM_REQUEST_READ: %s", self.index, exc)
        elif kind == "PARAM_SET":
            name = _param_name(msg.param_id)
            if name not in self.params:
                log.info("vehicle %d: PARAM_SET of unknown %r", self.index, name)
                return
            try:
                self.params.set_wire(name, msg.param_value, msg.param_type)
            except ParamError as exc:
                self.statustext(mavlink.MAV_SEVERITY_WARNING, f"param refused: {exc}")
            # PX4 answers a PARAM_SET with the (new or unchanged) value on all links.
            for lk in self.links:
                self.send(lk, self.params.value_message(name))
            if rx.addr not in rx.link.destinations():
                self.send(link, self.params.value_message(name), rx.addr)

    # -------------------------------------------------------------- commands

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
        if command == mavlink.MAV_CMD_DO_REPOSITION:
            lat, lon = p[4], p[5]
            if rx.msg.get_type() == "COMMAND_INT":  # x, y are degE7 there
                lat, lon = lat / 1e7, lon / 1e7
            return self.reposition_request(lat, lon, p[6], p[3])
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            if not (_msg_id_ok(p[0]) and math.isfinite(p[1])):
                return DENIED
            ok = self.streams[id(rx.link)].set_interval(int(p[0]), p[1])
            return ACCEPTED if ok else DENIED
        if command == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            if not _msg_id_ok(p[0]):
                return DENIED
            iv = self.streams[id(rx.link)].interval_us(int(p[0]))
            self.send(rx.link, mavlink.MAVLink_message_interval_message(int(p[0]), iv), rx.addr)
            return ACCEPTED
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(p[0], rx)
        if command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self.send(rx.link, self.autopilot_version(), rx.addr)
            return ACCEPTED
        if command == mavlink.MAV_CMD_GET_HOME_POSITION:
            self.send(rx.link, self.build("HOME_POSITION", rx.link), rx.addr)
            return ACCEPTED
        return UNSUPPORTED

    def _request_message(self, msg_id: float, rx: Received) -> int:
        if not _msg_id_ok(msg_id):
            return DENIED
        msg_id = int(msg_id)
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            name = "AUTOPILOT_VERSION"
        else:
            name = tm.NAMES_BY_ID.get(msg_id)
        if name is None or name == "NAMED_VALUE_INT":
            return DENIED
        # The ACK goes first (PX4 order), so send the message after this returns.
        reply = self.build(name, rx.link)
        if reply is None:
            return DENIED
        self._pending = (rx.link, reply, rx.addr)
        return ACCEPTED

    def flush_pending(self) -> None:
        pending = getattr(self, "_pending", None)
        if pending is not None:
            self._pending = None
            link, reply, addr = pending
            self.send(link, reply, addr)

    # ---------------------------------------------------------- mode requests

    def arm_request(self, force: bool = False) -> int:
        if self.armed:
            return ACCEPTED
        if not force and not self.prearm_ok():
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Arming denied: preflight checks")
            return TEMPORARILY_REJECTED
        if not force and self.mode in (px4.AUTO_LAND, px4.AUTO_RTL, px4.AUTO_PRECLAND):
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Arming denied: mode not armable")
            return TEMPORARILY_REJECTED
        self.vehicle.arm()
        self._was_armed = True
        self.arm_t = self.t
        self.has_taken_off = not self.landed
        self.landed_since = None
        self.statustext(mavlink.MAV_SEVERITY_INFO, "Armed by external command")
        if self.mode == px4.AUTO_TAKEOFF:
            self._start_takeoff(self.param("MIS_TAKEOFF_ALT"))
        elif self.mode == px4.OFFBOARD and self.last_setpoint is not None:
            self._apply_setpoint(self.last_setpoint)
        return ACCEPTED

    def disarm_request(self, force: bool = False) -> int:
        if not self.armed:
            return ACCEPTED
        if not force and not self.landed:
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return TEMPORARILY_REJECTED
        self._disarm("Disarmed by external command")
        return ACCEPTED

    def _disarm(self, why: str) -> None:
        self.vehicle.disarm()
        self._after_disarm(why)

    def _after_disarm(self, why: str) -> None:
        self._was_armed = False
        self.has_taken_off = False
        self.landed_since = None
        self.takeoff_z = None
        self.rtl_phase = None
        self.failsafe = None
        if self.mode in (px4.AUTO_LAND, px4.AUTO_PRECLAND, px4.AUTO_RTL, px4.AUTO_TAKEOFF):
            self.mode = px4.AUTO_LOITER
        self.statustext(mavlink.MAV_SEVERITY_INFO, why)

    def takeoff_request(self, altitude_amsl: float) -> int:
        rel = self.param("MIS_TAKEOFF_ALT")
        if math.isfinite(altitude_amsl) and altitude_amsl > self.home.alt + self.home_enu[2]:
            # PX4: NAV_TAKEOFF param7 is an AMSL altitude; NaN means MIS_TAKEOFF_ALT.
            rel = altitude_amsl - (self.home.alt + self.home_enu[2])
        elif math.isfinite(altitude_amsl) and altitude_amsl != 0.0:
            self.statustext(
                mavlink.MAV_SEVERITY_INFO, "Takeoff alt below home (AMSL): using MIS_TAKEOFF_ALT"
            )
        if not self.armed:
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Takeoff denied: disarmed")
            return TEMPORARILY_REJECTED
        if not 0.0 < rel <= 100.0:
            return DENIED
        self._clear_failsafe()
        self.mode = px4.AUTO_TAKEOFF
        self._start_takeoff(rel)
        return ACCEPTED

    def _start_takeoff(self, rel_alt: float) -> None:
        # The simulator's takeoff altitude is the body height above the ground.
        self.takeoff_z = self.ground_z + rel_alt
        self.vehicle.takeoff(rel_alt)
        self.statustext(mavlink.MAV_SEVERITY_INFO, f"Takeoff to {rel_alt:.1f} m")

    def land_request(self) -> int:
        if not self.armed:
            return TEMPORARILY_REJECTED
        self._clear_failsafe()
        self._enter(px4.AUTO_LAND)
        return ACCEPTED

    def rtl_request(self) -> int:
        if not self.armed:
            return TEMPORARILY_REJECTED
        self._clear_failsafe()
        self._enter(px4.AUTO_RTL)
        return ACCEPTED

    def hold_request(self) -> int:
        self._clear_failsafe()
        self._enter(px4.AUTO_LOITER)
        return ACCEPTED

    def reposition_request(self, lat: float, lon: float, alt: float, yaw_deg: float) -> int:
        """MAV_CMD_DO_REPOSITION: hold at a new point (NaN keeps that coordinate), as PX4."""
        if not self.armed or self.landed:
            return TEMPORARILY_REJECTED
        values = (lat, lon, alt, yaw_deg)
        if any(math.isinf(v) for v in values):
            return DENIED
        s = self.vehicle.estimated_state()
        here_lat, here_lon, here_alt = self.home.geodetic(enu_to_ned(s.pos))
        lat = here_lat if math.isnan(lat) else lat
        lon = here_lon if math.isnan(lon) else lon
        alt = here_alt if math.isnan(alt) else alt
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return DENIED
        target = ned_to_enu(self.home.local(lat, lon, alt))
        if np.linalg.norm(target - s.pos) > 1000.0 or target[2] < self.ground_z:
            return DENIED  # kilometres away, or underground: not a reposition
        yaw = None if math.isnan(yaw_deg) else yaw_ned_to_enu(math.radians(yaw_deg))
        self._clear_failsafe()
        self.mode = px4.AUTO_LOITER
        self.rtl_phase = None
        self.takeoff_z = None
        self.vehicle.set_position_setpoint(target, yaw=yaw)
        return ACCEPTED

    def offboard_available(self) -> bool:
        if self.sp_last is None:
            return False
        fresh = self.t - self.sp_last <= max(self.param("COM_OF_LOSS_T"), 1e-3)
        return fresh and self.t - self.sp_stream_start >= self.offboard_proof_time

    def set_mode_request(self, base_mode: float, main: float, sub: float = 0.0) -> int:
        """DO_SET_MODE (param1 base mode, param2 main, param3 sub) or SET_MODE."""
        if not all(math.isfinite(x) for x in (base_mode, main, sub)):
            return DENIED
        if not int(base_mode) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return DENIED
        if main > 255:  # SET_MODE carries the packed custom_mode
            main, sub = px4.unpack_custom_mode(int(main))
        mode = px4.lookup(int(main), int(sub))
        if mode is None:
            return DENIED
        if mode == self.mode and self.failsafe is None:
            return ACCEPTED
        if mode == px4.OFFBOARD:
            if not self.offboard_available():
                self.statustext(
                    mavlink.MAV_SEVERITY_CRITICAL,
                    "Switching to Offboard is currently not available",
                )
                return TEMPORARILY_REJECTED
        elif mode in (px4.MANUAL, px4.STABILIZED, px4.ACRO, px4.AUTO_MISSION, px4.AUTO_READY):
            self.statustext(
                mavlink.MAV_SEVERITY_CRITICAL,
                f"Switching to {mode.name} is currently not available",
            )
            return TEMPORARILY_REJECTED
        elif mode == px4.AUTO_TAKEOFF:
            self._clear_failsafe()
            self.mode = px4.AUTO_TAKEOFF
            if self.armed:
                self._start_takeoff(self.param("MIS_TAKEOFF_ALT"))
            return ACCEPTED
        self._clear_failsafe()
        self._enter(mode)
        return ACCEPTED

    def _enter(self, mode) -> None:
        """Switch mode and give the vehicle the matching behaviour."""
        self.mode = mode
        self.takeoff_z = None if mode != px4.AUTO_TAKEOFF else self.takeoff_z
        self.rtl_phase = None
        if not self.armed:
            return
        if mode in (px4.AUTO_LAND, px4.AUTO_PRECLAND):
            self.vehicle.land()
        elif mode == px4.AUTO_RTL:
            if self.landed:
                return
            self.rtl_phase = "return"
            s = self.vehicle.estimated_state()
            target = np.array([self.home_enu[0], self.home_enu[1], s.pos[2]])
            self.vehicle.set_position_setpoint(target)
        elif mode == px4.OFFBOARD:
            if self.last_setpoint is not None:
                self._apply_setpoint(self.last_setpoint)
        elif not self.landed:
            self.vehicle.hold()

    # --------------------------------------------------------------- offboard

    def _on_setpoint(self, msg, t: float) -> bool:
        self.stats.setpoints += 1
        try:
            sp = decode_local_ned(
                msg, position_ned=self._snap.pos_ned, yaw_ned=self._snap.yaw, frames=self.frames
            )
        except SetpointError as exc:
            self.stats.rejected_setpoints += 1
            self._reject_log(f"setpoint rejected: {exc}")
            return False
        if self.sp_last is None or t - self.sp_last > STREAM_GAP_S:
            self.sp_stream_start = t
        self.sp_last = t
        self.last_setpoint = sp
        self.accept_setpoint(sp)
        return True

    def accept_setpoint(self, sp: Setpoint) -> None:
        if self.mode == px4.OFFBOARD and self.armed:
            self._apply_setpoint(sp)

    def velocity_limits(self) -> tuple[float, float, float]:
        return (
            self.param("MPC_XY_VEL_MAX"),
            self.param("MPC_Z_VEL_MAX_UP"),
            self.param("MPC_Z_VEL_MAX_DN"),
        )

    def _apply_setpoint(self, sp: Setpoint) -> None:
        self.setpoint_applied_t = self.t
        if sp.kind == "velocity":
            v = clamp_velocity(sp.vector, *self.velocity_limits())
            self.vehicle.set_velocity_setpoint(
                v, yaw=sp.yaw, yaw_rate=sp.yaw_rate, accel_ff=sp.accel_ff
            )
        else:
            self.vehicle.set_position_setpoint(sp.vector, yaw=sp.yaw)

    # ---------------------------------------------------------------- update

    def update(self, t: float) -> None:
        """Mode logic after a physics step at simulated time ``t``."""
        self.t = t
        if self._was_armed and not self.armed:
            # The simulator disarms by itself at touchdown in land mode.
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
        s = self.vehicle.estimated_state()
        self.mode_logic(t, s)
        if not self.armed:
            return
        # Auto-disarm: after a landing (any mode) and when never taking off.
        dl = self.disarm_land_delay()
        if self.has_taken_off and landed and dl >= 0 and t - self.landed_since >= dl:
            if self.mode == px4.AUTO_TAKEOFF:
                return
            self._disarm("Landing detected, disarmed")
            return
        dp = self.disarm_preflight_delay()
        if not self.has_taken_off and dp > 0 and t - self.arm_t > dp and not self.is_taking_off():
            self._disarm("Disarmed: no takeoff")

    def disarm_land_delay(self) -> float:
        return self.param("COM_DISARM_LAND")

    def disarm_preflight_delay(self) -> float:
        return self.param("COM_DISARM_PRFLT")

    def mode_logic(self, t: float, s) -> None:
        if self.mode == px4.AUTO_TAKEOFF and self.takeoff_z is not None:
            if s.pos[2] >= self.takeoff_z - TAKEOFF_TOLERANCE_M:
                self.takeoff_done()
        elif self.mode == px4.AUTO_RTL and self.rtl_phase == "return":
            d = math.hypot(s.pos[0] - self.home_enu[0], s.pos[1] - self.home_enu[1])
            if d < RTL_ARRIVED_M:
                self.rtl_phase = "land"
                self.vehicle.land()
        elif self.mode == px4.OFFBOARD and self.failsafe is None:
            loss_t = self.param("COM_OF_LOSS_T")
            if self.sp_last is None or t - self.sp_last > loss_t:
                self._trigger_offboard_failsafe(t)
        if self.failsafe is not None and not self.failsafe_action_done:
            if t - self.failsafe_t0 >= self.param("COM_FAIL_ACT_T"):
                self._failsafe_action()

    def takeoff_done(self) -> None:
        """PX4 holds (AUTO.LOITER) once the takeoff altitude is reached."""
        self.takeoff_z = None
        self.mode = px4.AUTO_LOITER
        self.vehicle.hold()

    def _trigger_offboard_failsafe(self, t: float) -> None:
        self.failsafe = "offboard_loss"
        self.failsafe_t0 = t
        self.failsafe_action_done = False
        self.mode = px4.AUTO_LOITER
        if not self.landed:
            self.vehicle.hold()
        delay = self.param("COM_FAIL_ACT_T")
        self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe activated: no offboard signal")
        self.statustext(
            mavlink.MAV_SEVERITY_WARNING,
            f"Failsafe: holding, {self._action_name()} in {delay:.0f} s",
        )

    def _action_name(self) -> str:
        act = int(self.param("COM_OBL_RC_ACT"))
        return {3: "return", 5: "hold"}.get(act, "land")

    def _failsafe_action(self) -> None:
        self.failsafe_action_done = True
        act = self._action_name()
        if act == "hold":
            return
        self.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"Failsafe: {act}")
        self._enter(px4.AUTO_RTL if act == "return" else px4.AUTO_LAND)

    def _clear_failsafe(self) -> None:
        if self.failsafe is not None:
            self.statustext(mavlink.MAV_SEVERITY_INFO, "Failsafe cleared by mode change")
        self.failsafe = None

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
        }


def _msg_id_ok(value: float) -> bool:
    """A message id a command may name (MESSAGE_INTERVAL carries it as uint16)."""
    return math.isfinite(value) and 0 <= value <= 0xFFFF and value == int(value)


def _param_name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).rstrip("\x00")
