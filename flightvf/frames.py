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
