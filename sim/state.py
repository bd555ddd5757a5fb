"""Vehicle state records and the few rotation formulas the hot loop needs (plain floats)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["VehicleState", "quat_to_matrix", "quat_to_rpy", "rpy_to_quat"]


@dataclass(frozen=True)
class VehicleState:
    """A vehicle's state in the world frame (ENU, z up), body frame FLU.

    pos, vel: (3,) m, m/s; quat_xyzw: body-to-world attitude; rpy: roll, pitch, yaw
    (rad, ZYX); omega_body: body rates (rad/s); t: simulated time of the sample.
    """

    t: float
    pos: np.ndarray
    vel: np.ndarray
    quat_xyzw: np.ndarray
    rpy: np.ndarray
    omega_body: np.ndarray

    @property
    def yaw(self) -> float:
        return float(self.rpy[2])


def quat_to_matrix(x: float, y: float, z: float, w: float) -> tuple:
    """Body-to-world rotation matrix of a unit quaternion, row major, 9 floats."""
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return (
        1.0 - 2.0 * (yy + zz),
        2.0 * (xy - wz),
        2.0 * (xz + wy),
        2.0 * (xy + wz),
        1.0 - 2.0 * (xx + zz),
        2.0 * (yz - wx),
        2.0 * (xz - wy),
        2.0 * (yz + wx),
        1.0 - 2.0 * (xx + yy),
    )


def quat_to_rpy(x: float, y: float, z: float, w: float) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) of a unit quaternion."""
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    pitch = math.asin(1.0 if s > 1.0 else (-1.0 if s < -1.0 else s))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def rpy_to_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of ZYX Euler angles."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )
