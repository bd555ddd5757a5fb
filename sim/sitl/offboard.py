"""Offboard setpoints: SET_POSITION_TARGET_LOCAL_NED in, the vehicle's setpoint out.

Decoding (PX4's type_mask rules, frames, bounds) is ``sim.sitl.setpoints``; this mixin
keeps the stream bookkeeping PX4's offboard check reads and flies accepted setpoints
while in OFFBOARD.
"""

from __future__ import annotations

from sim.sitl import px4_modes as px4
from sim.sitl.setpoints import Setpoint, SetpointError, clamp_velocity, decode_local_ned

STREAM_GAP_S = 0.5  # a setpoint stream slower than 2 Hz is broken (PX4 offboard docs)


class OffboardSetpoints:
    """Setpoint stream state, OFFBOARD availability and applying setpoints."""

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
        return self._ticks(int(msg.time_boot_ms))

    def _ticks(self, stamp_ms: int) -> bool:
        """Does a setpoint stamped ``stamp_ms`` tick a lockstep world?

        The commander stamps a setpoint with the vehicle time of the state it answers
        (SYSTEM_TIME's time_boot_ms), and sends it again when no newer state came for a
        while (a setpoint lost on the way would stop a strict world). When the world was
        only slow, it had stepped on the first already: stepping on the resend too put
        it a tick ahead of the commander, whose next tick saw the vehicle two ticks on
        (a missed tick). So a setpoint naming the state the last tick left, after the
        world published a newer one, is flown (as PX4 flies every setpoint) and counted,
        but steps nothing. 0 names no state (clients that do not stamp): it always ticks.
        """
        state_ms = self._snap.time_boot_ms
        if stamp_ms and stamp_ms == self.sp_stepped_ms and state_ms != stamp_ms:
            self.stats.repeated_setpoints += 1
            return False
        self.sp_stepped_ms = state_ms
        return True

    def offboard_available(self) -> bool:
        """PX4's offboard check: a setpoint newer than COM_OF_LOSS_T (offboardCheck.cpp).

        ``offboard_proof_time`` > 0 also asks for an unbroken stream that long (the
        stricter reading of PX4's user guide, an option).
        """
        if self.sp_last is None:
            return False
        fresh = self.t - self.sp_last <= max(self.param("COM_OF_LOSS_T"), 1e-3)
        return fresh and self.t - self.sp_stream_start >= self.offboard_proof_time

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
