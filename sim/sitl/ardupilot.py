"""ArduPilot Copter personality: the same vehicle, as ArduCopter presents itself.

Differences from PX4 that a commander must handle (ArduPilot Copter documentation):

- HEARTBEAT autopilot MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode = the Copter mode
  number (STABILIZE 0, ALT_HOLD 2, AUTO 3, GUIDED 4, LOITER 5, RTL 6, LAND 9,
  POSHOLD 16, BRAKE 17); DO_SET_MODE param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
  param2 = mode number (SET_MODE likewise).
- GUIDED takes SET_POSITION_TARGET_LOCAL_NED at any time (no stream needed before
  entering it; frames LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED). A
  velocity (or acceleration) target times out after GUID_TIMEOUT (3 s): the copter
  stops and holds, and stays in GUIDED. There is no offboard-loss failsafe.
- Takeoff is explicit: MAV_CMD_NAV_TAKEOFF in GUIDED, armed, param7 = altitude above
  home [m]; the mode stays GUIDED.
- LAND disarms at touchdown; on the ground the copter disarms after DISARM_DELAY s
  without a takeoff. Parameters are C-cast encoded (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST);
  speeds are in cm/s (WPNAV_SPEED, WPNAV_SPEED_UP, WPNAV_SPEED_DN).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.sitl import px4_modes as px4
from sim.sitl.endpoint_core import (
    ACCEPTED,
    CAPABILITIES_COMMON,
    DENIED,
    FAILED,
    TEMPORARILY_REJECTED,
)
from sim.sitl.params import ARDUPILOT_PARAMS, C_CAST
from sim.sitl.setpoints import ARDUPILOT_FRAMES, Setpoint
from sim.sitl.vehicle_endpoint import VehicleEndpoint

STABILIZE = 0
ALT_HOLD = 2
AUTO = 3
GUIDED = 4
LOITER = 5
RTL = 6
LAND = 9
POSHOLD = 16
BRAKE = 17
MODE_NAMES = {
    STABILIZE: "STABILIZE",
    ALT_HOLD: "ALT_HOLD",
    AUTO: "AUTO",
    GUIDED: "GUIDED",
    LOITER: "LOITER",
    RTL: "RTL",
    LAND: "LAND",
    POSHOLD: "POSHOLD",
    BRAKE: "BRAKE",
}
# What each Copter mode does here, as the PX4 behaviour the base class implements.
BEHAVIOUR = {
    GUIDED: px4.OFFBOARD,
    LOITER: px4.AUTO_LOITER,
    POSHOLD: px4.POSCTL,
    BRAKE: px4.POSCTL,
    ALT_HOLD: px4.POSCTL,
    RTL: px4.AUTO_RTL,
    LAND: px4.AUTO_LAND,
}
REPORTED = {
    px4.OFFBOARD: GUIDED,
    px4.AUTO_TAKEOFF: GUIDED,
    px4.AUTO_LOITER: LOITER,
    px4.POSCTL: POSHOLD,
    px4.AUTO_RTL: RTL,
    px4.AUTO_LAND: LAND,
}


class ArduPilotEndpoint(VehicleEndpoint):
    """A simulated vehicle that presents itself as ArduCopter."""

    autopilot = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    param_defs = ARDUPILOT_PARAMS
    param_encoding = C_CAST
    frames = ARDUPILOT_FRAMES
    capabilities = CAPABILITIES_COMMON | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST

    _mode = px4.AUTO_LOITER
    ap_mode = LOITER

    @property
    def mode(self):
        return self._mode

    @mode.setter
    def mode(self, value) -> None:
        self._mode = value
        self.ap_mode = REPORTED.get(value, LOITER)

    def _airframe_params(self) -> None:
        lim = getattr(getattr(self.vehicle, "airframe", None), "limits", None)
        if lim is None:
            return
        self.params.set("WPNAV_SPEED", 100.0 * lim.max_velocity_xy)
        self.params.set("WPNAV_SPEED_UP", 100.0 * lim.max_velocity_up)
        self.params.set("WPNAV_SPEED_DN", 100.0 * lim.max_velocity_down)

    def custom_mode(self) -> int:
        return self.ap_mode

    def mode_name(self) -> str:
        return MODE_NAMES.get(self.ap_mode, str(self.ap_mode))

    def base_mode(self) -> int:
        flags = (
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        )
        if self.ap_mode in (GUIDED, AUTO, RTL):
            flags |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return flags

    def velocity_limits(self) -> tuple[float, float, float]:
        return (
            self.param("WPNAV_SPEED") / 100.0,
            self.param("WPNAV_SPEED_UP") / 100.0,
            self.param("WPNAV_SPEED_DN") / 100.0,
        )

    def disarm_land_delay(self) -> float:
        return 0.0

    def disarm_preflight_delay(self) -> float:
        return self.param("DISARM_DELAY")

    # ---------------------------------------------------------------- modes

    def set_mode_request(self, base_mode: float, main: float, sub: float = 0.0) -> int:
        if not (math.isfinite(base_mode) and math.isfinite(main)):
            return DENIED
        if not int(base_mode) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return DENIED
        number = int(main)
        if number not in MODE_NAMES:
            return DENIED
        if number in (STABILIZE, AUTO):
            # No RC (STABILIZE would fall) and no mission (AUTO has nothing to fly).
            self.statustext(
                mavlink.MAV_SEVERITY_WARNING, f"Mode change to {MODE_NAMES[number]} failed"
            )
            return FAILED
        behaviour = BEHAVIOUR[number]
        self._clear_failsafe()
        if number == GUIDED:
            # Enter GUIDED holding position until the first target arrives.
            self.last_setpoint = None
            self.mode = px4.OFFBOARD
            if self.armed and not self.landed:
                self.vehicle.hold()
        else:
            self._enter(behaviour)
        self.ap_mode = number
        return ACCEPTED

    def takeoff_request(self, altitude: float) -> int:
        if self.ap_mode != GUIDED or not self.armed:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "Takeoff: need GUIDED and armed")
            return FAILED
        if not (math.isfinite(altitude) and 0.0 < altitude <= 100.0):
            return DENIED
        if not self.landed:
            return TEMPORARILY_REJECTED  # ArduPilot refuses takeoff when already flying
        self.mode = px4.AUTO_TAKEOFF
        self._start_takeoff(altitude)
        return ACCEPTED

    def takeoff_done(self) -> None:
        self.takeoff_z = None
        self.mode = px4.OFFBOARD
        self.last_setpoint = None
        self.vehicle.hold_setpoint()

    def is_taking_off(self) -> bool:
        return self._mode == px4.AUTO_TAKEOFF and self.takeoff_z is not None

    # ------------------------------------------------------------- guided

    def accept_setpoint(self, sp: Setpoint) -> None:
        # ArduCopter ignores guided targets on the ground: take off first.
        if self._mode == px4.OFFBOARD and self.armed and not self.landed:
            self._apply_setpoint(sp)

    def offboard_available(self) -> bool:
        return True

    def mode_logic(self, t: float, s) -> None:
        if self._mode == px4.OFFBOARD:
            sp = self.last_setpoint
            applied = self.setpoint_applied_t
            if sp is not None and sp.kind == "velocity" and applied is not None:
                if t - applied > self.param("GUID_TIMEOUT"):
                    # ArduCopter stops when velocity targets stop arriving.
                    self.last_setpoint = None
                    self.setpoint_applied_t = None
                    self.vehicle.hold()
                    self.statustext(mavlink.MAV_SEVERITY_INFO, "Guided: velocity timeout, stopping")
            return
        super().mode_logic(t, s)
