"""PX4's offboard-loss failsafe: hold at once, then COM_OBL_RC_ACT after COM_FAIL_ACT_T."""

from __future__ import annotations

import logging

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.sitl import px4_modes as px4

log = logging.getLogger("sim.sitl.vehicle_endpoint")


class OffboardFailsafe:
    """In OFFBOARD, armed, no valid setpoint for COM_OF_LOSS_T: failsafe."""

    def offboard_stream_lost(self, t: float) -> bool:
        """No setpoint yet, or none for COM_OF_LOSS_T vehicle seconds at ``t``."""
        return self.sp_last is None or t - self.sp_last > self.param("COM_OF_LOSS_T")

    def check_offboard_loss(self, t: float) -> None:
        if self.mode == px4.OFFBOARD and self.failsafe is None:
            if self.offboard_stream_lost(t):
                self._trigger_offboard_failsafe(t)

    def check_failsafe_action(self, t: float) -> None:
        if self.failsafe is not None and not self.failsafe_action_done:
            if t - self.failsafe_t0 >= self.param("COM_FAIL_ACT_T"):
                self._failsafe_action()

    def _trigger_offboard_failsafe(self, t: float) -> None:
        self.failsafe = "offboard_loss"
        self.failsafe_t0 = t
        self.failsafe_action_done = False
        self.mode = px4.AUTO_LOITER
        if not self.landed:
            self.vehicle.hold()
        delay = self.param("COM_FAIL_ACT_T")
        # The vehicle's own record of when its stream stopped: a killed commander's logs
        # lose their unflushed tail, so this is the time to judge the failsafe from.
        last = "none" if self.sp_last is None else f"{self.sp_last:.4f} s"
        log.warning(
            "vehicle %d: offboard lost at t=%.4f s: last setpoint at t=%s", self.index, t, last
        )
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
