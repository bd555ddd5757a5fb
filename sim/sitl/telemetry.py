"""Telemetry: a per-tick snapshot of one vehicle in MAVLink units, message builders, streams.

Everything here is NED/FRD, metres, radians and MAVLink integer units; the conversion
from the simulator's ENU state happens once, in :func:`snapshot`, through
``flightvf.frames``. The local NED frame is the shared world frame (world origin =
local origin for every vehicle, like PX4 instances sharing one EKF origin), and
latitude/longitude come from a fixed reference point by a flat-earth map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from flightvf.frames import enu_to_ned, quat_enu_flu_to_ned_frd, swap_enu_ned_vector, yaw_enu_to_ned
from sim.sitl.setpoints import (
    IGNORE_YAW,
    IGNORE_YAW_RATE,
    MASK_POSITION,
    MASK_VELOCITY,
    MASK_VELOCITY_ACCEL,
)

EARTH_RADIUS = 6_378_137.0  # WGS84 equatorial radius [m]
# PX4 SITL's default home (Zurich, Irchel park).
DEFAULT_HOME_LAT = 47.397742
DEFAULT_HOME_LON = 8.545594
DEFAULT_HOME_ALT = 488.0

# Default stream rates [Hz] per link, after PX4's mavlink_main.cpp: the API/offboard
# link runs in "onboard" mode, the GCS link in "normal" mode.
ONBOARD_RATES = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 5.0,
    "LOCAL_POSITION_NED": 30.0,
    "ATTITUDE": 100.0,
    "ATTITUDE_QUATERNION": 50.0,
    "GLOBAL_POSITION_INT": 50.0,
    "GPS_RAW_INT": 5.0,
    "ALTITUDE": 10.0,
    "VFR_HUD": 10.0,
    "HOME_POSITION": 0.5,
    "TIMESYNC": 10.0,
    "SYSTEM_TIME": 1.0,
    "BATTERY_STATUS": 0.5,
    "POSITION_TARGET_LOCAL_NED": 10.0,
    "MISSION_CURRENT": 1.0,
    "NAMED_VALUE_INT": 1.0,
}
NORMAL_RATES = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "LOCAL_POSITION_NED": 1.0,
    "ATTITUDE": 15.0,
    "ATTITUDE_QUATERNION": 10.0,
    "GLOBAL_POSITION_INT": 5.0,
    "GPS_RAW_INT": 1.0,
    "ALTITUDE": 1.0,
    "VFR_HUD": 4.0,
    "HOME_POSITION": 0.5,
    "TIMESYNC": 1.0,
    "SYSTEM_TIME": 1.0,
    "BATTERY_STATUS": 0.5,
    "POSITION_TARGET_LOCAL_NED": 1.5,
    "MISSION_CURRENT": 1.0,
    "NAMED_VALUE_INT": 1.0,
}
STREAMABLE = tuple(ONBOARD_RATES)
MSG_IDS = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in STREAMABLE}
NAMES_BY_ID = {v: k for k, v in MSG_IDS.items()}

SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
)
MOTORS = mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK


@dataclass(frozen=True)
class Home:
    """Geodetic reference of the world origin (local NED origin)."""

    lat: float = DEFAULT_HOME_LAT
    lon: float = DEFAULT_HOME_LON
    alt: float = DEFAULT_HOME_ALT

    def geodetic(self, ned: np.ndarray) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m AMSL) of a local NED point (flat earth)."""
        lat = self.lat + math.degrees(ned[0] / EARTH_RADIUS)
        lon = self.lon + math.degrees(ned[1] / (EARTH_RADIUS * math.cos(math.radians(self.lat))))
        return lat, lon, self.alt - float(ned[2])

    def local(self, lat: float, lon: float, alt: float) -> np.ndarray:
        """Local NED of a geodetic point (inverse of :meth:`geodetic`)."""
        north = math.radians(lat - self.lat) * EARTH_RADIUS
        east = math.radians(lon - self.lon) * EARTH_RADIUS * math.cos(math.radians(self.lat))
        return np.array([north, east, self.alt - alt])


def _euler_from_quat(q: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw (ZYX Tait-Bryan) of a (w, x, y, z) quaternion."""
    w, x, y, z = (float(c) for c in q)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


@dataclass(frozen=True)
class Snapshot:
    """One vehicle at one simulated time, in MAVLink conventions.

    ``t`` is the vehicle's clock now (when the snapshot is sent), ``t_sample`` the time
    the estimate it holds was sampled: PX4 stamps the estimator's messages with the
    sample (``lpos.timestamp``, ``att.timestamp``), so a receiver knows how old the
    state is; the estimator runs slower than the physics and a send falls between two
    samples.
    """

    t: float
    pos_ned: np.ndarray
    vel_ned: np.ndarray
    q_ned: np.ndarray  # (w, x, y, z), FRD body in NED
    rpy: tuple[float, float, float]
    rates_frd: np.ndarray
    home_ned: np.ndarray
    t_sample: float

    # The epsilon keeps n * dt (inexact in binary) from truncating to the step before.
    @property
    def time_boot_ms(self) -> int:
        return int(self.t * 1000.0 + 1e-6) & 0xFFFFFFFF

    @property
    def time_usec(self) -> int:
        return int(self.t * 1e6 + 1e-3)

    @property
    def sample_ms(self) -> int:
        return int(self.t_sample * 1000.0 + 1e-6) & 0xFFFFFFFF

    @property
    def sample_usec(self) -> int:
        return int(self.t_sample * 1e6 + 1e-3)

    @property
    def yaw(self) -> float:
        return self.rpy[2]


def snapshot(t: float, state, home_enu: np.ndarray) -> Snapshot:
    """Snapshot from a ``sim`` VehicleState (ENU position/velocity, xyzw FLU quaternion)."""
    qx, qy, qz, qw = (float(c) for c in state.quat_xyzw)
    q_ned = quat_enu_flu_to_ned_frd(np.array([qw, qx, qy, qz]))
    w = np.asarray(state.omega_body, dtype=float)
    # Three 3-vectors swapped as floats (the numbers of enu_to_ned for finite vectors):
    # every lockstep tick takes a snapshot, with the simulator's caches cold.
    return Snapshot(
        t=t,
        pos_ned=np.array(swap_enu_ned_vector(state.pos)),
        vel_ned=np.array(swap_enu_ned_vector(state.vel)),
        q_ned=q_ned,
        rpy=_euler_from_quat(q_ned),
        rates_frd=np.array([w[0], -w[1], -w[2]]),  # FLU -> FRD
        home_ned=np.array(swap_enu_ned_vector(home_enu)),
        t_sample=float(state.t),
    )


def _hdg_cdeg(yaw: float) -> int:
    return int(round(math.degrees(yaw) % 360.0 * 100.0)) % 36000


def local_position_ned(s: Snapshot):
    p, v = s.pos_ned, s.vel_ned
    return mavlink.MAVLink_local_position_ned_message(
        s.sample_ms, p[0], p[1], p[2], v[0], v[1], v[2]
    )


def attitude(s: Snapshot):
    r = s.rates_frd
    return mavlink.MAVLink_attitude_message(s.sample_ms, *s.rpy, r[0], r[1], r[2])


def attitude_quaternion(s: Snapshot):
    q, r = s.q_ned, s.rates_frd
    return mavlink.MAVLink_attitude_quaternion_message(
        s.sample_ms, q[0], q[1], q[2], q[3], r[0], r[1], r[2]
    )


def global_position_int(s: Snapshot, home: Home):
    lat, lon, alt = home.geodetic(s.pos_ned)
    rel = float(s.home_ned[2] - s.pos_ned[2])
    v = s.vel_ned * 100.0
    return mavlink.MAVLink_global_position_int_message(
        s.sample_ms,
        int(round(lat * 1e7)),
        int(round(lon * 1e7)),
        int(round(alt * 1000.0)),
        int(round(rel * 1000.0)),
        int(round(v[0])),
        int(round(v[1])),
        int(round(v[2])),
        _hdg_cdeg(s.yaw),
    )


def gps_raw_int(s: Snapshot, home: Home):
    lat, lon, alt = home.geodetic(s.pos_ned)
    speed = math.hypot(s.vel_ned[0], s.vel_ned[1])
    cog = _hdg_cdeg(math.atan2(s.vel_ned[1], s.vel_ned[0])) if speed > 0.1 else 0
    return mavlink.MAVLink_gps_raw_int_message(
        s.sample_usec,
        mavlink.GPS_FIX_TYPE_3D_FIX,
        int(round(lat * 1e7)),
        int(round(lon * 1e7)),
        int(round(alt * 1000.0)),
        70,  # eph: HDOP 0.7
        100,  # epv: VDOP 1.0
        int(round(speed * 100.0)),
        cog,
        12,
        int(round(alt * 1000.0)),
        300,  # h_acc [mm]
        500,  # v_acc [mm]
        200,  # vel_acc [mm/s]
        0,
        0,
    )


def altitude(s: Snapshot, home: Home):
    up = -float(s.pos_ned[2])
    amsl = home.alt + up
    rel = float(s.home_ned[2] - s.pos_ned[2])
    return mavlink.MAVLink_altitude_message(s.sample_usec, amsl, amsl, up, rel, up, up)


def vfr_hud(s: Snapshot, home: Home, throttle: int):
    speed = math.hypot(s.vel_ned[0], s.vel_ned[1])
    heading = int(round(math.degrees(s.yaw) % 360.0)) % 360
    return mavlink.MAVLink_vfr_hud_message(
        speed, speed, heading, throttle, home.alt - float(s.pos_ned[2]), -float(s.vel_ned[2])
    )


def home_position(s: Snapshot, home: Home):
    lat, lon, alt = home.geodetic(s.home_ned)
    h = s.home_ned
    return mavlink.MAVLink_home_position_message(
        int(round(lat * 1e7)),
        int(round(lon * 1e7)),
        int(round(alt * 1000.0)),
        float(h[0]),
        float(h[1]),
        float(h[2]),
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        s.time_usec,
    )


def sys_status(
    prearm_ok: bool,
    armed: bool,
    errors_comm: int,
    drop_rate: int = 0,
    voltage: float = 16.2,
    remaining: float = 1.0,
):
    present = SENSORS | MOTORS | PREARM
    enabled = SENSORS | PREARM | (MOTORS if armed else 0)
    health = SENSORS | MOTORS | (PREARM if prearm_ok else 0)
    return mavlink.MAVLink_sys_status_message(
        present,
        enabled,
        health,
        150,  # load [per mille]
        int(round(voltage * 1000.0)),  # battery voltage [mV]
        -1,  # current not measured
        int(round(100.0 * min(max(remaining, 0.0), 1.0))),  # battery remaining [%]
        drop_rate,
        min(errors_comm, 0xFFFF),
        0,
        0,
        0,
        0,
    )


def battery_status(voltage: float, remaining: float, cells: int):
    """BATTERY_STATUS: per-cell voltages (mV, UINT16_MAX = no such cell), remaining %."""
    cells = max(1, min(int(cells), 10))
    per_cell = int(round(1000.0 * voltage / cells))
    volts = [per_cell] * cells + [0xFFFF] * (10 - cells)
    return mavlink.MAVLink_battery_status_message(
        0,
        mavlink.MAV_BATTERY_FUNCTION_ALL,
        mavlink.MAV_BATTERY_TYPE_LIPO,
        0x7FFF,  # temperature unknown
        volts,
        -1,  # current not measured
        -1,
        -1,
        int(round(100.0 * min(max(remaining, 0.0), 1.0))),
        0,
        mavlink.MAV_BATTERY_CHARGE_STATE_OK,
    )


def position_target_local_ned(s: Snapshot, sp):
    """POSITION_TARGET_LOCAL_NED of the setpoint being flown (an ENU ``Setpoint``)."""
    v = enu_to_ned(sp.vector)
    pos = vel = acc = (0.0, 0.0, 0.0)
    if sp.kind == "position":
        mask, pos = MASK_POSITION, tuple(float(x) for x in v)
    else:
        mask, vel = MASK_VELOCITY, tuple(float(x) for x in v)
        if sp.accel_ff is not None:
            mask = MASK_VELOCITY_ACCEL | IGNORE_YAW | IGNORE_YAW_RATE
            acc = tuple(float(x) for x in enu_to_ned(sp.accel_ff))
    yaw = yaw_rate = 0.0
    if sp.yaw is not None:
        mask &= ~IGNORE_YAW
        yaw = yaw_enu_to_ned(sp.yaw)
    if sp.yaw_rate is not None:
        mask &= ~IGNORE_YAW_RATE
        yaw_rate = -sp.yaw_rate
    return mavlink.MAVLink_position_target_local_ned_message(
        s.time_boot_ms, mavlink.MAV_FRAME_LOCAL_NED, mask, *pos, *vel, *acc, yaw, yaw_rate
    )


def extended_sys_state(landed_state: int):
    return mavlink.MAVLink_extended_sys_state_message(
        mavlink.MAV_VTOL_STATE_UNDEFINED, landed_state
    )


class StreamScheduler:
    """Which streamed messages are due at a simulated time, at per-message rates.

    Rates are in Hz of simulated time; 0 disables a stream. ``set_interval`` follows
    MAV_CMD_SET_MESSAGE_INTERVAL: -1 disables, 0 restores the default, >0 microseconds.
    """

    def __init__(self, defaults: dict[str, float]) -> None:
        self.defaults = dict(defaults)
        self.rates = dict(defaults)
        self._next: dict[str, float] = {}

    def set_rate(self, name: str, hz: float) -> None:
        if name not in self.defaults:
            raise KeyError(name)
        if not math.isfinite(hz) or hz < 0.0:
            raise ValueError(f"rate of {name} must be >= 0, got {hz}")
        self.rates[name] = hz
        self._next.pop(name, None)

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        name = NAMES_BY_ID.get(int(msg_id))
        if name is None or not math.isfinite(interval_us):
            return False
        if interval_us < 0:
            self.set_rate(name, 0.0)
        elif interval_us == 0:
            self.set_rate(name, self.defaults[name])
        else:
            self.set_rate(name, min(1e6 / interval_us, 1000.0))
        return True

    def interval_us(self, msg_id: int) -> int:
        name = NAMES_BY_ID.get(int(msg_id))
        if name is None:
            return 0
        hz = self.rates[name]
        return -1 if hz <= 0.0 else int(round(1e6 / hz))

    def due(self, t: float) -> list[str]:
        out = []
        for name, hz in self.rates.items():
            if hz <= 0.0:
                continue
            nxt = self._next.get(name)
            if nxt is None or t >= nxt:
                out.append(name)
                period = 1.0 / hz
                # Keep the phase, but never burst to catch up after a stall.
                self._next[name] = t + period if nxt is None or t - nxt > period else nxt + period
        return out
