"""What every part of a vehicle endpoint shares: identity, links, parameters, state, output.

The endpoint is split one concern per module, in the manner of MAVSDK's plugins
(``arming``, ``flight_modes``, ``offboard``, ``failsafe``, ``commands``,
``streaming``, ``mission_flight``; the parameter, mission and FTP protocols are
services of their own). This base holds the state they all read and write, so that
each concern stays small and the ArduPilot personality can override any of them.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.sitl import px4_modes as px4
from sim.sitl import telemetry as tm
from sim.sitl.link import UdpLink
from sim.sitl.params import BYTEWISE, PX4_PARAMS, ParamStore
from sim.sitl.setpoints import PX4_FRAMES, Setpoint

log = logging.getLogger("sim.sitl.vehicle_endpoint")

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED

# PX4's offboard check (HealthAndArmingChecks/checks/offboardCheck.cpp) only asks for a
# setpoint newer than COM_OF_LOSS_T, so no proof time is the default; PX4's user guide
# speaks of "> 2 Hz for more than a second", kept as the option --offboard-proof-time 1.
STREAM_PROOF_S = 0.0
DOCUMENTED_PROOF_S = 1.0
PX4_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # v1.15.0 release

# What this vehicle implements, as PX4 advertises it (mavlink_main.cpp): the mission
# protocol in both item encodings, with fence and rally lists (stored and served).
CAPABILITIES_COMMON = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
)


@dataclass
class EndpointStats:
    commands: int = 0
    setpoints: int = 0
    rejected_setpoints: int = 0
    # Flown but no lockstep tick: sent again for a state the world had stepped on.
    repeated_setpoints: int = 0
    wrong_target: int = 0
    command_errors: int = 0
    last_reject_reason: str = ""


class EndpointCore:
    """Identity, links, parameters and the mode/flight state the concerns share."""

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
        self.offboard_proof_time = float(offboard_proof_time)
        self.params = ParamStore(self.param_defs, self.param_encoding)
        for name in ("MAV_SYS_ID", "SYSID_THISMAV"):
            if name in self.params:
                self.params.set(name, sysid, force=True)
        for name, value in (params or {}).items():
            self.params.set(name, value)
        self.stats = EndpointStats()
        self.wall_epoch = time.time()
        self.t = 0.0
        self.mode = self.initial_mode()
        self.failsafe: str | None = None
        self.failsafe_t0 = 0.0
        self.failsafe_action_done = False
        self.sp_last: float | None = None
        self.sp_stream_start = 0.0
        self.sp_stepped_ms: int | None = None  # the state (time_boot_ms) the last tick left
        self.last_setpoint: Setpoint | None = None
        self.setpoint_applied_t: float | None = None
        self.takeoff_z: float | None = None
        self.has_taken_off = False
        self.arm_t = 0.0
        self.landed_since: float | None = None
        self.rtl_phase: str | None = None
        self._was_armed = self.armed
        self._pending: list = []
        self._last_hb_wall = 0.0
        self._last_reject_log = 0.0
        s = vehicle.estimated_state()
        self.home_enu = np.array(s.pos, dtype=float)
        self.ground_z = float(getattr(vehicle, "ground_z", 0.0))
        self._snap = tm.snapshot(0.0, s, self.home_enu)
        self._snap_key: tuple | None = None  # (t, estimate, home) _snap was built from
        self.streamed_now: set[str] = set()  # what the last stream() sent on links[0]
        self._airframe_params()
        self.init_services()

    def init_services(self) -> None:
        """Protocol services (parameters, mission, ...) of the personality."""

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

    def initial_mode(self) -> px4.Px4Mode:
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

    def send_later(self, link: UdpLink, msg, to=None) -> None:
        """Send after the reply being built (PX4 ACKs a command before the message it asks)."""
        self._pending.append((link, msg, to))

    def flush_pending(self) -> None:
        pending, self._pending = self._pending, []
        for link, msg, to in pending:
            self.send(link, msg, to)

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
