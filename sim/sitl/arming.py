"""Arming, disarming and PX4's automatic disarm (COM_DISARM_LAND, COM_DISARM_PRFLT)."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.sitl import px4_modes as px4
from sim.sitl.endpoint_core import ACCEPTED, TEMPORARILY_REJECTED


class Arming:
    """COMPONENT_ARM_DISARM and the disarms the vehicle decides by itself."""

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
        self.after_arm()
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
        if self.mode in (
            px4.AUTO_LAND,
            px4.AUTO_PRECLAND,
            px4.AUTO_RTL,
            px4.AUTO_TAKEOFF,
            px4.AUTO_MISSION,
        ):
            self.mode = px4.AUTO_LOITER
        self.statustext(mavlink.MAV_SEVERITY_INFO, why)

    def disarm_land_delay(self) -> float:
        return self.param("COM_DISARM_LAND")

    def disarm_preflight_delay(self) -> float:
        return self.param("COM_DISARM_PRFLT")

    def auto_disarm(self, t: float, landed: bool) -> None:
        """After a landing (any mode), and when never taking off after arming."""
        dl = self.disarm_land_delay()
        if self.has_taken_off and landed and dl >= 0 and t - self.landed_since >= dl:
            if self.mode == px4.AUTO_TAKEOFF:
                return
            self._disarm("Landing detected, disarmed")
            return
        dp = self.disarm_preflight_delay()
        if not self.has_taken_off and dp > 0 and t - self.arm_t > dp and not self.is_taking_off():
            self._disarm("Disarmed: no takeoff")
