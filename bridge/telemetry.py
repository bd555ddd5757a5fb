"""Telemetry plugin: the vehicle's state in the world frame, its flags, its clock.

Every NED quantity is turned into the z-up world frame by ``flightvf.frames``
(the one place frames change); nothing else in the commander sees NED.
"""

from __future__ import annotations

import collections
import math
import time
from dataclasses import dataclass, field

import numpy as np

from bridge.connection import Link, VehicleClock, mavlink
from bridge.flavours import flavour, mode_name
from flightvf.frames import swap_enu_ned, yaw_ned_to_enu

# Faster than any multirotor we fly: a larger jump between two samples is not a flight.
MAX_PLAUSIBLE_SPEED = 30.0  # m/s
JUMP_SLACK_M = 0.5  # m of noise / EKF correction always allowed between two samples
SETTLE_SAMPLES = 10  # consistent samples after a jump or a clock restart before flying on
RESYNC_WALL_S = 0.3  # and at least this long (wall) after a clock restart


@dataclass
class VehicleState:
    """Position, velocity (world frame, z up) and yaw at vehicle time ``t``."""

    t: float
    pos: np.ndarray
    vel: np.ndarray
    wall: float
    epoch: int = 0  # the vehicle clock's restart count when it was taken


@dataclass
class Telemetry:
    """Subscribes to one vehicle's telemetry on a :class:`Link`."""

    link: Link
    system_id: int
    flavour: str
    clock: VehicleClock = field(default_factory=VehicleClock)
    state: VehicleState | None = None
    yaw: float | None = None
    armed: bool = False
    custom_mode: int = 0
    base_mode: int = 0
    system_status: int = 0
    landed_state: int = mavlink.MAV_LANDED_STATE_UNDEFINED
    prearm_ok: bool | None = None  # None: the vehicle does not report the pre-arm bit
    home_amsl: float | None = None
    amsl: float | None = None
    relative_alt: float | None = None
    last_heartbeat_wall: float | None = None
    state_updates: int = 0
    # A position jump beyond what the vehicle can fly: said in the hold while it lasts.
    implausible: str | None = None
    position_jumps: int = 0
    max_plausible_speed: float = MAX_PLAUSIBLE_SPEED
    clock_jump: float = 0.0  # s the vehicle clock went back at its newest restart
    clock_rx_ns: int = 0  # perf_counter_ns of the datagram that last moved the clock
    _plausible_run: int = 0
    _resync_samples: int = 0
    statustext: collections.deque = field(default_factory=lambda: collections.deque(maxlen=50))
    on_statustext: object = None

    def __post_init__(self) -> None:
        on = self.link.on
        on("HEARTBEAT", self._heartbeat)
        on("LOCAL_POSITION_NED", self._local_position)
        on("ATTITUDE", self._attitude)
        on("SYS_STATUS", self._sys_status)
        on("EXTENDED_SYS_STATE", self._extended_sys_state)
        on("HOME_POSITION", self._home)
        on("GLOBAL_POSITION_INT", self._global_position)
        on("STATUSTEXT", self._statustext)
        on("SYSTEM_TIME", self._system_time)

    def _mine(self, msg: object) -> bool:
        return (
            msg.get_srcSystem() == self.system_id
            and msg.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
        )

    def _heartbeat(self, msg: object) -> None:
        if not self._mine(msg) or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
            return
        self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        self.custom_mode = int(msg.custom_mode)
        self.base_mode = int(msg.base_mode)
        self.system_status = int(msg.system_status)
        self.last_heartbeat_wall = time.monotonic()

    def _local_position(self, msg: object) -> None:
        if not self._mine(msg):
            return
        t = msg.time_boot_ms * 1e-3
        ned = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
        # the six floats as they came (every tick: no numpy calls for the check)
        if not all(map(math.isfinite, ned)):
            return  # garbage in telemetry is dropped, the last good state stays
        pos = np.array(swap_enu_ned(*ned[:3]), dtype=float)
        vel = np.array(swap_enu_ned(*ned[3:]), dtype=float)
        self._observe(t)
        epoch = self.clock.restarts
        prev = self.state
        if prev is not None and prev.epoch == epoch and t < prev.t:
            return  # out of order (a sample of before a clock restart is not "newer")
        if prev is not None and prev.epoch == epoch:
            self._check_plausible(prev, t, pos)
        self.state = VehicleState(t=t, pos=pos, vel=vel, wall=time.monotonic(), epoch=epoch)
        self.state_updates += 1
        self._resync_samples += 1

    def _observe(self, t: float) -> None:
        before = self.clock.t_last
        if self.clock.observe(t):
            self.clock_jump = (before or 0.0) - t
            self._resync_samples = 0
            self._plausible_run = 0
            self.implausible = None  # judged again on the new clock
        if self.clock.t_last != before:
            # the datagram that moved it (timelines; a link without the stamp reads 0)
            self.clock_rx_ns = getattr(self.link, "rx_ns", 0)

    def _check_plausible(self, prev: VehicleState, t: float, pos: np.ndarray) -> None:
        """Flag a jump no vehicle flies (an EKF reset, a glitch, a forged frame)."""
        dt = max(t - prev.t, 0.0)
        # math.dist on the two 3-vectors: np.linalg.norm of their difference cost ~70 µs
        # on a cold tick (measured), the distance nothing
        jump = math.dist(pos.tolist(), prev.pos.tolist())
        if jump > self.max_plausible_speed * dt + JUMP_SLACK_M:
            self.position_jumps += 1
            self._plausible_run = 0
            self.implausible = (
                f"position jumped {jump:.3g} m in {dt:.3g} s "
                f"(> {self.max_plausible_speed:g} m/s): implausible"
            )
        elif self.implausible is not None:
            self._plausible_run += 1
            if self._plausible_run >= SETTLE_SAMPLES:
                self.implausible = None  # consistent again: take it as where the vehicle is

    def resyncing(self) -> bool:
        """The vehicle clock restarted and too few samples of the new clock have come yet."""
        if self.clock.restarts == 0:
            return False
        wall = self.clock.restart_wall
        fresh = wall is not None and time.monotonic() - wall < RESYNC_WALL_S
        return fresh or self._resync_samples < SETTLE_SAMPLES

    def _attitude(self, msg: object) -> None:
        if not self._mine(msg):
            return
        if math.isfinite(msg.yaw):
            self.yaw = yaw_ned_to_enu(float(msg.yaw))
        self._observe(msg.time_boot_ms * 1e-3)

    def _system_time(self, msg: object) -> None:
        if self._mine(msg) and msg.time_boot_ms > 0:
            self._observe(msg.time_boot_ms * 1e-3)

    def _sys_status(self, msg: object) -> None:
        if not self._mine(msg):
            return
        bit = mavlink.MAV_SYS_STATUS_PREARM_CHECK
        if msg.onboard_control_sensors_present & bit:
            self.prearm_ok = bool(msg.onboard_control_sensors_health & bit)

    def _extended_sys_state(self, msg: object) -> None:
        if self._mine(msg):
            self.landed_state = int(msg.landed_state)

    def _home(self, msg: object) -> None:
        if self._mine(msg):
            self.home_amsl = msg.altitude * 1e-3

    def _global_position(self, msg: object) -> None:
        if self._mine(msg):
            self.amsl = msg.alt * 1e-3
            self.relative_alt = msg.relative_alt * 1e-3
            if self.home_amsl is None:
                self._home_estimate = self.amsl - self.relative_alt

    def _statustext(self, msg: object) -> None:
        if msg.get_srcSystem() != self.system_id:
            return
        text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode(errors="replace")
        text = text.rstrip("\x00")
        self.statustext.append((int(msg.severity), text))
        if callable(self.on_statustext):
            self.on_statustext(self.system_id, int(msg.severity), text)

    # ---- derived ----------------------------------------------------------------
    def in_control_mode(self) -> bool:
        """In OFFBOARD (PX4) / GUIDED (ArduPilot), the mode our setpoints fly in."""
        return flavour(self.flavour).in_control_mode(self.custom_mode)

    @property
    def mode(self) -> str:
        return mode_name(self.flavour, self.custom_mode)

    @property
    def home_altitude_amsl(self) -> float | None:
        if self.home_amsl is not None:
            return self.home_amsl
        return getattr(self, "_home_estimate", None)

    @property
    def landed(self) -> bool:
        return self.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND

    def state_age(self) -> float:
        """Vehicle seconds since the newest state sample (inf before the first)."""
        if self.state is None or not self.clock.valid:
            return math.inf
        if self.state.epoch != self.clock.restarts:
            return math.inf  # a state of before the vehicle clock restarted is not fresh
        return max(self.clock.now() - self.state.t, 0.0)

    def last_refusal_text(self) -> str | None:
        """The newest warning-or-worse STATUSTEXT: usually the vehicle's reason for refusing."""
        for sev, text in reversed(self.statustext):
            if sev <= mavlink.MAV_SEVERITY_WARNING:
                return text
        return None
