"""SET_POSITION_TARGET_LOCAL_NED -> a world-frame (ENU) setpoint, with PX4's type_mask rules.

PX4 (``mavlink_receiver.cpp``) turns every ignored field into NaN and then decides the
control mode from what is left: position if any position axis is set, velocity if
any velocity axis is set, acceleration likewise; yaw and yaw rate separately. A
message with nothing left in position/velocity/acceleration, or with the force flag on
an acceleration, is dropped. The vehicle here flies whole-vector setpoints, so a
setpoint must give all three axes of a vector or none of them; combinations this
simulator cannot fly are rejected with a reason instead of being flown wrongly.

In MAV_FRAME_BODY_NED, as in PX4, velocity and acceleration are rotated by the current
heading (yaw only) and a position is an offset from the current position in that
rotated frame. Yaw is always absolute (NED, from north, clockwise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from flightvf.frames import ned_to_enu, swap_enu_ned, wrap_pi, yaw_ned_to_enu

IGNORE_POS = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE,
    mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE,
    mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE,
)
IGNORE_VEL = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE,
    mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE,
    mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE,
)
IGNORE_ACC = (
    mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE,
    mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE,
    mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE,
)
FORCE_SET = mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET
IGNORE_YAW = mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
IGNORE_YAW_RATE = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE

# Masks a client builds most often (handy in tests and the commander).
MASK_VELOCITY = sum(IGNORE_POS) + sum(IGNORE_ACC) + IGNORE_YAW + IGNORE_YAW_RATE
MASK_VELOCITY_YAW = sum(IGNORE_POS) + sum(IGNORE_ACC) + IGNORE_YAW_RATE
MASK_VELOCITY_YAW_RATE = sum(IGNORE_POS) + sum(IGNORE_ACC) + IGNORE_YAW
MASK_POSITION = sum(IGNORE_VEL) + sum(IGNORE_ACC) + IGNORE_YAW + IGNORE_YAW_RATE
MASK_POSITION_YAW = sum(IGNORE_VEL) + sum(IGNORE_ACC) + IGNORE_YAW_RATE
MASK_VELOCITY_ACCEL = sum(IGNORE_POS) + IGNORE_YAW + IGNORE_YAW_RATE
MASK_ALL_IGNORED = (
    sum(IGNORE_POS) + sum(IGNORE_VEL) + sum(IGNORE_ACC) + IGNORE_YAW + IGNORE_YAW_RATE
)

PX4_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED)
ARDUPILOT_FRAMES = PX4_FRAMES + (
    mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
    mavlink.MAV_FRAME_BODY_OFFSET_NED,
)

# Beyond these the message is garbage, not a request to fly fast.
MAX_ABS_POSITION = 10_000.0  # m
MAX_ABS_VELOCITY = 100.0  # m/s
MAX_ABS_ACCEL = 100.0  # m/s^2
MAX_ABS_YAW_RATE = 20.0  # rad/s
MAX_ABS_YAW = 100.0  # rad (any finite angle wraps; this only catches nonsense)


class SetpointError(ValueError):
    """A setpoint that is rejected; the message says why."""


@dataclass(frozen=True)
class Setpoint:
    """A decoded setpoint in the world frame (ENU, z up).

    kind is "velocity" or "position"; ``vector`` is the velocity or position; yaw and
    yaw_rate are ENU (from east, counter-clockwise) or None.
    """

    kind: str
    vector: np.ndarray
    yaw: float | None = None
    yaw_rate: float | None = None
    accel_ff: np.ndarray | None = None


def _used(mask: int, bits: tuple[int, int, int], name: str) -> bool:
    n = sum(1 for b in bits if not mask & b)
    if n not in (0, 3):
        raise SetpointError(f"{name}: only some axes set (type_mask {mask:#06x}); send all three")
    return n == 3


def _finite(values: tuple[float, ...], name: str, bound: float) -> tuple[float, ...]:
    """``values`` as floats, checked finite and within ``bound``. Plain floats: the
    setpoint of every lockstep tick passes here, and a handful of small arrays cost the
    simulator ~80 us a setpoint with its caches cold (the commander ran in between)."""
    out = tuple(float(x) for x in values)
    for x in out:
        if not math.isfinite(x):
            raise SetpointError(f"{name} is not finite: {values}")
    for x in out:
        if abs(x) > bound:
            raise SetpointError(f"{name} out of range (|.| <= {bound}): {values}")
    return out


def _ned_to_enu(v: tuple[float, ...], R: np.ndarray | None) -> np.ndarray:
    """A NED vector rotated by ``R`` (None: not rotated) in ENU: the numbers of
    ``ned_to_enu(R @ v)`` (with R the identity, signed zeros included)."""
    if R is None:
        return np.array(swap_enu_ned(*v))
    return ned_to_enu(R @ np.array(v))


def _yaw_rotation(yaw_ned: float) -> np.ndarray:
    c, s = math.cos(yaw_ned), math.sin(yaw_ned)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def decode_local_ned(
    msg: mavlink.MAVLink_set_position_target_local_ned_message,
    *,
    position_ned: np.ndarray,
    yaw_ned: float,
    frames: tuple[int, ...] = PX4_FRAMES,
) -> Setpoint:
    """Decode one SET_POSITION_TARGET_LOCAL_NED; raises SetpointError to reject it.

    ``position_ned`` and ``yaw_ned`` are the vehicle's current estimate, needed for the
    body and offset frames.
    """
    frame = msg.coordinate_frame
    if frame not in frames:
        raise SetpointError(f"coordinate_frame {frame} not supported (use {frames})")
    mask = int(msg.type_mask)
    use_pos = _used(mask, IGNORE_POS, "position")
    use_vel = _used(mask, IGNORE_VEL, "velocity")
    use_acc = _used(mask, IGNORE_ACC, "acceleration")
    use_yaw = not mask & IGNORE_YAW
    use_yaw_rate = not mask & IGNORE_YAW_RATE
    if not (use_pos or use_vel or use_acc):
        raise SetpointError(f"type_mask {mask:#06x} ignores position, velocity and acceleration")
    if use_acc and mask & FORCE_SET:
        raise SetpointError("force setpoints are not supported (FORCE_SET with acceleration)")
    if use_acc and not (use_vel or use_pos):
        raise SetpointError("acceleration-only setpoints are not supported here")

    body = frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED)
    offset = frame in (
        mavlink.MAV_FRAME_BODY_NED,
        mavlink.MAV_FRAME_BODY_OFFSET_NED,
        mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
    )
    R = _yaw_rotation(yaw_ned) if body else None

    yaw = yaw_rate = None
    if use_yaw:
        y = float(msg.yaw)
        if not math.isfinite(y) or abs(y) > MAX_ABS_YAW:
            raise SetpointError(f"yaw is not a usable angle: {msg.yaw}")
        yaw = yaw_ned_to_enu(wrap_pi(y))
    if use_yaw_rate:
        r = float(msg.yaw_rate)
        if not math.isfinite(r) or abs(r) > MAX_ABS_YAW_RATE:
            raise SetpointError(f"yaw_rate out of range (|.| <= {MAX_ABS_YAW_RATE}): {r}")
        yaw_rate = -r  # NED yaw rate is about down, ENU about up
    accel = None
    if use_acc:
        a = _finite((msg.afx, msg.afy, msg.afz), "acceleration", MAX_ABS_ACCEL)
        accel = _ned_to_enu(a, R)

    if use_pos:
        p = _finite((msg.x, msg.y, msg.z), "position", MAX_ABS_POSITION)
        if R is not None:
            p = tuple((R @ np.array(p)).tolist())
        if offset:
            p = tuple(a + float(b) for a, b in zip(p, np.asarray(position_ned, dtype=float)))
        # PX4 flies position+velocity as position with velocity feed-forward; the
        # simulated controller takes the position (the feed-forward is dropped).
        if use_vel:
            _finite((msg.vx, msg.vy, msg.vz), "velocity", MAX_ABS_VELOCITY)
        return Setpoint("position", _ned_to_enu(p, None), yaw, yaw_rate, None)
    v = _finite((msg.vx, msg.vy, msg.vz), "velocity", MAX_ABS_VELOCITY)
    return Setpoint("velocity", _ned_to_enu(v, R), yaw, yaw_rate, accel)


def clamp_velocity(v_enu: np.ndarray, xy_max: float, up_max: float, down_max: float) -> np.ndarray:
    """Limit a velocity as PX4's MPC_XY_VEL_MAX / MPC_Z_VEL_MAX_UP / _DN do."""
    v = np.array(v_enu, dtype=float)
    h = math.hypot(v[0], v[1])
    if h > xy_max > 0.0:
        v[:2] *= xy_max / h
    v[2] = min(max(v[2], -down_max), up_max)
    return v
