"""World (ENU, z up) <-> MAVLink (NED) conversions: the one place frames change.

The math of ``flightvf`` is written in a z-up world frame. PX4 and ArduPilot
report LOCAL_POSITION_NED and take SET_POSITION_TARGET_LOCAL_NED in
North-East-Down. We identify world x with East and world y with North, so

    ned = (y, x, -z)      enu = (n_e, n_n, -n_d) swapped back

which is its own inverse. Attitude follows the same convention: a body
frame FLU (forward-left-up) in ENU corresponds to FRD in NED.
"""

from __future__ import annotations

import math

import numpy as np

_SWAP = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def enu_to_ned(v: np.ndarray) -> np.ndarray:
    """A vector (or rows of vectors) from ENU to NED."""
    v = np.asarray(v, dtype=float)
    return v @ _SWAP.T


def ned_to_enu(v: np.ndarray) -> np.ndarray:
    """A vector (or rows of vectors) from NED to ENU (the map is an involution)."""
    v = np.asarray(v, dtype=float)
    return v @ _SWAP.T


def swap_enu_ned(x: float, y: float, z: float) -> tuple[float, float, float]:
    """One vector ENU -> NED or NED -> ENU (an involution) in plain floats: the numbers
    of :func:`enu_to_ned` / :func:`ned_to_enu` for a finite 3-vector, a zero coming out
    +0 as from their matrix product. The commander converts one state in and one setpoint
    out per tick; with the caches cold (the tick after an observation frame) the matrix
    product of a 3-vector cost ~50 µs, measured, the floats nothing."""
    return (y + 0.0, x + 0.0, 0.0 - z)


def swap_enu_ned_vector(v) -> tuple[float, float, float]:
    """:func:`swap_enu_ned` of an array-like 3-vector (a tuple, a numpy array)."""
    x, y, z = np.asarray(v, dtype=float).tolist()
    return swap_enu_ned(x, y, z)


def yaw_enu_to_ned(yaw_enu: float) -> float:
    """ENU yaw (from East, counter-clockwise) to NED yaw (from North, clockwise)."""
    return wrap_pi(math.pi / 2.0 - yaw_enu)


def yaw_ned_to_enu(yaw_ned: float) -> float:
    """NED yaw to ENU yaw (same formula: the map is an involution)."""
    return wrap_pi(math.pi / 2.0 - yaw_ned)


def wrap_pi(a: float) -> float:
    """Angle wrapped into [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of quaternions given as (w, x, y, z)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


# Rotation taking NED axes to ENU axes (and back): 180 deg about (1, 1, 0)/sqrt 2.
_Q_SWAP = np.array([0.0, math.sqrt(0.5), math.sqrt(0.5), 0.0])
# Body FLU <-> FRD: 180 deg about body x.
_Q_FLIP_X = np.array([0.0, 1.0, 0.0, 0.0])


def quat_enu_flu_to_ned_frd(q_wxyz: np.ndarray) -> np.ndarray:
    """Attitude of a FLU body in ENU -> attitude of the FRD body in NED, both (w, x, y, z)."""
    q = _quat_mul(_quat_mul(_Q_SWAP, np.asarray(q_wxyz, dtype=float)), _Q_FLIP_X)
    return q if q[0] >= 0.0 else -q


def quat_ned_frd_to_enu_flu(q_wxyz: np.ndarray) -> np.ndarray:
    """Inverse of :func:`quat_enu_flu_to_ned_frd`: both factors are involutions."""
    q = _quat_mul(_quat_mul(_Q_SWAP, np.asarray(q_wxyz, dtype=float)), _Q_FLIP_X)
    return q if q[0] >= 0.0 else -q


# MAV_SENSOR_ORIENTATION 38 is named ROLL_90_PITCH_68_YAW_293 but stands for the exact
# angles of PX4's and ArduPilot's rotation tables.
_ODD_ROTATIONS = {"ROLL_90_PITCH_68_YAW_293": (90.0, 68.8, 293.3)}


def sensor_rotation_angles(name: str) -> tuple[float, float, float] | None:
    """(roll, pitch, yaw) in degrees of a MAV_SENSOR_ORIENTATION name, e.g.
    ``MAV_SENSOR_ROTATION_ROLL_180_YAW_45`` -> (180, 0, 45); ``NONE`` -> (0, 0, 0);
    None for ``CUSTOM`` (the message's quaternion says it) and names that are not a
    rotation. The rotation is R = Rz(yaw) Ry(pitch) Rx(roll) from body FRD to the
    sensor frame (PX4's and ArduPilot's tables), the sensor looking along its x axis."""
    rest = name.removeprefix("MAV_SENSOR_ROTATION_")
    if rest == name:
        return None
    if rest == "NONE":
        return (0.0, 0.0, 0.0)
    if rest in _ODD_ROTATIONS:
        return _ODD_ROTATIONS[rest]
    parts = rest.split("_")
    if len(parts) % 2:
        return None
    angles = {"ROLL": 0.0, "PITCH": 0.0, "YAW": 0.0}
    for axis, value in zip(parts[::2], parts[1::2]):
        if axis not in angles or not value.isdigit():
            return None
        angles[axis] = float(value)
    return angles["ROLL"], angles["PITCH"], angles["YAW"]


def sensor_direction_frd(pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """Unit beam direction in body FRD of a sensor rotated by (roll, pitch, yaw): R e_x =
    (cos θ cos ψ, cos θ sin ψ, −sin θ); roll turns the sensor about its own beam. So
    YAW_90 looks right, YAW_270 left, PITCH_270 down, PITCH_90 up (PX4's facing names)."""
    th, ps = math.radians(pitch_deg), math.radians(yaw_deg)
    d = np.array([math.cos(th) * math.cos(ps), math.cos(th) * math.sin(ps), -math.sin(th)])
    d[np.abs(d) < 1e-12] = 0.0
    return d


def quat_rotate(q_wxyz: np.ndarray, v: np.ndarray) -> np.ndarray:
    """v rotated by the unit quaternion q (w, x, y, z): q v q*."""
    q = np.asarray(q_wxyz, dtype=float)
    w, u = q[0], q[1:]
    v = np.asarray(v, dtype=float)
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)
