"""Offboard plugin: velocity + yaw setpoints as SET_POSITION_TARGET_LOCAL_NED, never NaN.

type_mask bits (MAVLink POSITION_TARGET_TYPEMASK, as PX4 and ArduPilot read them):
a set bit means "ignore this field".

    1, 2, 4      x, y, z          (ignored: we command velocity)
    8, 16, 32    vx, vy, vz       (used)
    64, 128, 256 afx, afy, afz    (used only with acceleration feed-forward)
    1024         yaw              (used)
    2048         yaw_rate         (ignored)

so velocity + yaw is 0b1001_1100_0111 = 2503 and velocity + yaw + acceleration
feed-forward is 0b1000_0000_0111 = 2055. The frame is MAV_FRAME_LOCAL_NED;
the world -> NED change is ``flightvf.frames``'.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from bridge.connection import Link, mavlink
from flightvf.frames import swap_enu_ned, yaw_enu_to_ned
from flightvf.outer_loop import clamp_norm

IGNORE_POSITION = 1 | 2 | 4
IGNORE_ACCEL = 64 | 128 | 256
IGNORE_YAW = 1024
IGNORE_YAW_RATE = 2048
TYPE_MASK_VELOCITY_YAW = IGNORE_POSITION | IGNORE_ACCEL | IGNORE_YAW_RATE  # 2503
TYPE_MASK_VELOCITY_YAW_ACCEL = IGNORE_POSITION | IGNORE_YAW_RATE  # 2055


class SetpointError(ValueError):
    """A setpoint that must not be sent (non-finite)."""


@dataclass(frozen=True)
class Setpoint:
    """A world-frame velocity setpoint with yaw and an optional acceleration feed-forward."""

    velocity: np.ndarray  # (3,) world frame, m/s
    yaw: float  # world-frame yaw (from x, counter-clockwise), rad
    accel: np.ndarray | None = None  # (3,) world frame, m/s^2


def encode_setpoint(
    link: Link, target_system: int, target_component: int, time_boot_ms: int, sp: Setpoint
) -> object:
    """The SET_POSITION_TARGET_LOCAL_NED message for ``sp``; raises SetpointError on NaN/inf."""
    v = np.asarray(sp.velocity, dtype=float)
    v_list = v.tolist()
    if v.shape != (3,) or not all(map(math.isfinite, v_list)) or not math.isfinite(sp.yaw):
        raise SetpointError(f"non-finite setpoint: velocity={v!r}, yaw={sp.yaw!r}")
    v_ned = swap_enu_ned(*v_list)
    mask = TYPE_MASK_VELOCITY_YAW
    a_ned = (0.0, 0.0, 0.0)
    if sp.accel is not None:
        a = np.asarray(sp.accel, dtype=float)
        a_list = a.tolist()
        if a.shape != (3,) or not all(map(math.isfinite, a_list)):
            raise SetpointError(f"non-finite acceleration feed-forward: {a!r}")
        a_ned = swap_enu_ned(*a_list)
        mask = TYPE_MASK_VELOCITY_YAW_ACCEL
    return link.mav.set_position_target_local_ned_encode(
        int(time_boot_ms) & 0xFFFFFFFF,
        target_system,
        target_component,
        mavlink.MAV_FRAME_LOCAL_NED,
        mask,
        0.0,
        0.0,
        0.0,
        float(v_ned[0]),
        float(v_ned[1]),
        float(v_ned[2]),
        float(a_ned[0]),
        float(a_ned[1]),
        float(a_ned[2]),
        float(yaw_enu_to_ned(sp.yaw)),
        0.0,
    )


class Offboard:
    """Streams setpoints to one vehicle; a bad setpoint becomes a hold, never a NaN on the wire."""

    def __init__(
        self, link: Link, target_system: int, target_component: int = 1, max_speed: float = 3.0
    ) -> None:
        self.link = link
        self.target_system = target_system
        self.target_component = target_component
        self.max_speed = max_speed
        self.sent = 0
        self.rejected = 0
        self.last: Setpoint | None = None
        self.last_sent_wall: float | None = None
        self.last_error: str | None = None

    def send(self, sp: Setpoint, t_vehicle: float) -> Setpoint:
        """Send ``sp`` (speed-limited); NaN/inf becomes zero velocity. Returns what went out.

        ``t_vehicle`` is its time_boot_ms: the vehicle stamp of the state it answers
        (a lockstep simulator steps once per state, ``sim.sitl.offboard``).
        """
        # round, not int: a stamp read as ms * 1e-3 comes back 1 ms short from int()
        # for about one value in a hundred, and then names no state.
        stamp_ms = round(t_vehicle * 1e3)
        try:
            if not np.all(np.isfinite(np.asarray(sp.velocity, dtype=float))):
                raise SetpointError(f"non-finite velocity {sp.velocity!r}")
            sp = Setpoint(
                clamp_norm(np.asarray(sp.velocity, float), self.max_speed), sp.yaw, sp.accel
            )
            msg = encode_setpoint(
                self.link, self.target_system, self.target_component, stamp_ms, sp
            )
        except SetpointError as exc:
            self.rejected += 1
            self.last_error = str(exc)
            yaw = self.last.yaw if self.last is not None else 0.0
            sp = Setpoint(np.zeros(3), yaw if math.isfinite(yaw) else 0.0)
            msg = encode_setpoint(
                self.link, self.target_system, self.target_component, stamp_ms, sp
            )
        self.link.send(msg)
        self.sent += 1
        self.last = sp
        self.last_sent_wall = time.monotonic()
        return sp

    def hold(self, t_vehicle: float, yaw: float | None = None) -> Setpoint:
        """Zero velocity at the last (or given) yaw."""
        if yaw is None or not math.isfinite(yaw):
            yaw = self.last.yaw if self.last is not None else 0.0
        return self.send(Setpoint(np.zeros(3), yaw), t_vehicle)
