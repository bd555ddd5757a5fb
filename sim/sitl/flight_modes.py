"""PX4 flight modes: mode requests, what each mode makes the vehicle do, mode logic.

Decoding of custom_mode and the base_mode flags is ``sim.sitl.px4_modes`` (the one
place). Modes that need RC (MANUAL, STABILIZED, ACRO) or have nothing to fly
(AUTO.READY) are refused as PX4 refuses them without RC: TEMPORARILY_REJECTED.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from flightvf.frames import enu_to_ned, ned_to_enu, yaw_ned_to_enu
from sim.sitl import px4_modes as px4
from sim.sitl.endpoint_core import ACCEPTED, DENIED, TEMPORARILY_REJECTED

TAKEOFF_TOLERANCE_M = 0.1
RTL_ARRIVED_M = 0.3
_NO_RC = (px4.MANUAL, px4.STABILIZED, px4.ACRO, px4.AUTO_READY)


class FlightModes:
    """Mode output for HEARTBEAT, mode requests (commands), and per-step mode logic."""

    takeoff_pending_alt: float | None = None

    # ------------------------------------------------------------- mode output

    def custom_mode(self) -> int:
        return self.mode.custom_mode

    def base_mode(self) -> int:
        return px4.base_mode_flags(self.mode, self.armed)

    def mode_name(self) -> str:
        return self.mode.name

    def is_taking_off(self) -> bool:
        return self.mode == px4.AUTO_TAKEOFF and self.takeoff_z is not None

    def is_landing(self) -> bool:
        return self.mode in (px4.AUTO_LAND, px4.AUTO_PRECLAND) or self.rtl_phase == "land"

    # ---------------------------------------------------------- mode requests

    def after_arm(self) -> None:
        """What the current mode does once armed (PX4: AUTO.TAKEOFF takes off)."""
        if self.mode == px4.AUTO_TAKEOFF:
            alt = self.takeoff_pending_alt
            self._start_takeoff(alt if alt is not None else self.param("MIS_TAKEOFF_ALT"))
        elif self.mode == px4.OFFBOARD and self.last_setpoint is not None:
            self._apply_setpoint(self.last_setpoint)
        elif self.mode == px4.AUTO_MISSION:
            self.mission_begin()

    def takeoff_request(self, altitude_amsl: float) -> int:
        rel = self.param("MIS_TAKEOFF_ALT")
        if math.isfinite(altitude_amsl) and altitude_amsl > self.home.alt + self.home_enu[2]:
            # PX4: NAV_TAKEOFF param7 is an AMSL altitude; NaN means MIS_TAKEOFF_ALT.
            rel = altitude_amsl - (self.home.alt + self.home_enu[2])
        elif math.isfinite(altitude_amsl) and altitude_amsl != 0.0:
            self.statustext(
                mavlink.MAV_SEVERITY_INFO, "Takeoff alt below home (AMSL): using MIS_TAKEOFF_ALT"
            )
        if not 0.0 < rel <= 100.0:
            return DENIED
        self._clear_failsafe()
        self.mode = px4.AUTO_TAKEOFF
        self.rtl_phase = None
        if not self.armed:
            # PX4 (Commander, VEHICLE_CMD_NAV_TAKEOFF) switches to AUTO.TAKEOFF when
            # disarmed too; the next arm takes off to this altitude.
            self.takeoff_pending_alt = rel
            self.takeoff_z = None
            return ACCEPTED
        self._start_takeoff(rel)
        return ACCEPTED

    def _start_takeoff(self, rel_alt: float) -> None:
        # ``rel_alt`` is above home (PX4: param 7 AMSL less home's; ArduPilot: above
        # home), and home is where the body stood, its rest height above the ground;
        # the simulator's takeoff altitude is the body height above the ground.
        self.takeoff_pending_alt = None
        above_ground = rel_alt + float(self.home_enu[2]) - self.ground_z
        self.takeoff_z = self.ground_z + above_ground
        self.vehicle.takeoff(above_ground)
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
        if mode == px4.OFFBOARD and not self.offboard_available():
            return self._not_available("Offboard")
        if mode in _NO_RC:
            return self._not_available(mode.name)
        if mode == px4.AUTO_MISSION and not self.mission_flyable():
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Mission rejected: no valid mission")
            return TEMPORARILY_REJECTED
        if mode == px4.AUTO_TAKEOFF:
            self._clear_failsafe()
            self.mode = px4.AUTO_TAKEOFF
            if self.armed:
                self._start_takeoff(self.param("MIS_TAKEOFF_ALT"))
            return ACCEPTED
        self._clear_failsafe()
        self._enter(mode)
        return ACCEPTED

    def _not_available(self, what: str) -> int:
        self.statustext(
            mavlink.MAV_SEVERITY_CRITICAL, f"Switching to {what} is currently not available"
        )
        return TEMPORARILY_REJECTED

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
            self.start_return()
        elif mode == px4.OFFBOARD:
            if self.last_setpoint is not None:
                self._apply_setpoint(self.last_setpoint)
        elif mode == px4.AUTO_MISSION:
            self.mission_begin()
        elif not self.landed:
            self.vehicle.hold()

    def start_return(self) -> None:
        """RTL: fly home at the current altitude, then land (RTL_RETURN_ALT is reported
        and settable, not flown: a 60 m climb means nothing to a 0.1 m quadrotor)."""
        if self.landed:
            return
        self.rtl_phase = "return"
        s = self.vehicle.estimated_state()
        self.vehicle.set_position_setpoint(np.array([self.home_enu[0], self.home_enu[1], s.pos[2]]))

    # ------------------------------------------------------------ mode logic

    def mode_logic(self, t: float, s) -> None:
        if self.mode == px4.AUTO_TAKEOFF and self.takeoff_z is not None:
            if s.pos[2] >= self.takeoff_z - TAKEOFF_TOLERANCE_M:
                self.takeoff_done()
        elif self.mode == px4.AUTO_RTL and self.rtl_phase == "return":
            d = math.hypot(s.pos[0] - self.home_enu[0], s.pos[1] - self.home_enu[1])
            if d < RTL_ARRIVED_M:
                self.rtl_phase = "land"
                self.vehicle.land()
        elif self.mode == px4.AUTO_MISSION:
            self.mission_step(t, s)
        elif self.mode == px4.OFFBOARD:
            self.check_offboard_loss(t)
        self.check_failsafe_action(t)

    def takeoff_done(self) -> None:
        """PX4 loiters (AUTO.LOITER) at the takeoff setpoint once within its acceptance."""
        self.takeoff_z = None
        self.mode = px4.AUTO_LOITER
        self.vehicle.hold_setpoint()
