"""Telemetry the vehicle streams: HEARTBEAT and the messages of the rate tables.

Rates come from ``telemetry.ONBOARD_RATES`` / ``NORMAL_RATES`` per link (changed by
SET_MESSAGE_INTERVAL); the message builders are ``sim.sitl.telemetry``'s. This mixin
only decides what the current state looks like on the wire.
"""

from __future__ import annotations

import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.sitl import telemetry as tm
from sim.sitl.endpoint_core import PX4_VERSION
from sim.sitl.link import UdpLink

# Streams on the API link no commander's tick reads (its state is LOCAL_POSITION_NED and
# SYSTEM_TIME, its mode the HEARTBEAT, its landing EXTENDED_SYS_STATE, a cloud's poses
# ATTITUDE_QUATERNION): a strict lockstep tick sends them after the state, while the
# commander computes (the same messages at the same vehicle times, a datagram later).
AFTER_TICK = frozenset(
    {
        "ATTITUDE",
        "GLOBAL_POSITION_INT",
        "GPS_RAW_INT",
        "ALTITUDE",
        "VFR_HUD",
        "TIMESYNC",
        "BATTERY_STATUS",
        "POSITION_TARGET_LOCAL_NED",
        "MISSION_CURRENT",
        "NAMED_VALUE_INT",
    }
)


class TelemetryStreams:
    """HEARTBEAT, SYS_STATUS, positions, attitude, ... built from the latest snapshot."""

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

    def system_time_us(self) -> int:
        """SYSTEM_TIME's UNIX time: the wall clock at start plus *simulated* time.

        At --speed N the vehicle's clock runs N x wall time, so this runs ahead of the
        wall clock; the .tlog writers stamp frames with the same clock (see
        docs/results/sitl.md, "Time"), so a log replays as the flight ran.
        """
        return int((self.wall_epoch + self.t) * 1e6)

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
            return mavlink.MAVLink_system_time_message(self.system_time_us(), s.time_boot_ms)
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
        if name == "MISSION_CURRENT":
            return self.mission_current_message()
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

    def stream(self, t: float, later: list | None = None) -> None:
        """Send what is due on each link at simulated time ``t``. With ``later`` (a
        strict lockstep tick), the due messages no tick waits for (:data:`AFTER_TICK` on
        the API link, all but the HEARTBEAT on the others) are put there as (link,
        name) for :meth:`send_streamed` once the tick's state is out."""
        self.t = t
        est, home = self.vehicle.estimated_state(), self.home_enu
        # A lockstep world waiting for setpoints calls this every round with time and
        # estimate unchanged (the estimate is a cached sample): the snapshot is too.
        key = self._snap_key
        if key is None or key[0] != t or key[1] is not est or key[2] is not home:
            self._snap = tm.snapshot(t, est, home)
            self._snap_key = (t, est, home)
        self.streamed_now = set()  # names sent on the first link by this call
        for k, link in enumerate(self.links):
            due = self.streams[id(link)].due(t)
            if k == 0:
                self.streamed_now.update(due)
            for name in due:
                if later is not None and name != "HEARTBEAT" and (k or name in AFTER_TICK):
                    later.append((link, name))
                else:
                    self._send_streamed(link, name)

    def send_streamed(self, later: list) -> None:
        """Send the messages :meth:`stream` put in ``later``, in order. Built now: no
        physics step and no message came in since, so they are the messages it would
        have built."""
        for link, name in later:
            self._send_streamed(link, name)

    def _send_streamed(self, link: UdpLink, name: str) -> None:
        if name == "NAMED_VALUE_INT":
            for m in self.named_values(link):
                self.send(link, m)
            return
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
