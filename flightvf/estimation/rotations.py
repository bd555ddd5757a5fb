"""Rotations in the plane (SO(2)) and in space (SO(3)) for the rigid-body tracks.

A rotation R maps body coordinates to world coordinates. Its tangent space
has d = 1 (2-D: the yaw angle) or d = 3 (3-D: the rotation vector φ, R = Exp(φ))
dimensions. The rigid-body filter uses, per dimension n:

- ``exp_map(phi)`` and ``log_map(R)``: Exp and Log between R^d and SO(n);
- ``adjoint(R)``: how a world-frame error is carried by a rotation, Ad(R) = R
  in 3-D and 1 in 2-D (rotations in the plane commute);
- ``left_jacobian(phi)``: Exp(φ + δ) ≈ Exp(J_l(φ) δ) Exp(φ);
- ``lever(a)``: ∂(φ × a)/∂φ, the velocity direction a small rotation gives
  to a lever arm a (3-D: −[a]×, (3, 3); 2-D: ẑ × a, (2, 1)), vectorised over arms;
- ``omega_cross(omega, a)``: ω × a (2-D: ω ẑ × a).

Quaternions are (x, y, z, w), the order of MAVLink's ODOMETRY, PyBullet and scipy.
No scipy ``Rotation`` objects: these run once per pose measurement.
"""

from __future__ import annotations

import numpy as np

_J2 = np.array([[0.0, -1.0], [1.0, 0.0]])


def hat(v: np.ndarray) -> np.ndarray:
    """[v]×, (3, 3), with [v]× a = v × a."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def tangent_dim(n: int) -> int:
    if n == 2:
        return 1
    if n == 3:
        return 3
    raise ValueError(f"rigid bodies are supported in 2-D and 3-D, got n = {n}")


def quat_to_matrix(q_xyzw: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) -> rotation matrix (3, 3). ``q`` is normalised here."""
    q = np.asarray(q_xyzw, dtype=float)
    norm = np.sqrt(q @ q)
    if not np.isfinite(norm) or norm < 1e-9:
        raise ValueError(f"quaternion must be finite and non-zero, got {q_xyzw}")
    x, y, z, w = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) -> unit quaternion (x, y, z, w) with w >= 0."""
    phi = log_map(R)
    theta = float(np.sqrt(phi @ phi))
    if theta < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    axis = phi / theta
    q = np.concatenate([axis * np.sin(theta / 2), [np.cos(theta / 2)]])
    return q if q[3] >= 0 else -q


def yaw_to_quat(yaw: float) -> np.ndarray:
    """Rotation by ``yaw`` about z as (x, y, z, w)."""
    return np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])


def quat_to_rotation(q_xyzw: np.ndarray, n: int) -> np.ndarray:
    """The (n, n) rotation of a quaternion; in 2-D the yaw about z (a planar body's quaternion
    should have no roll or pitch; the yaw is taken as atan2 of the rotated x axis)."""
    R3 = quat_to_matrix(q_xyzw)
    if n == 3:
        return R3
    yaw = np.arctan2(R3[1, 0], R3[0, 0])
    return exp_map(np.array([yaw]))


def exp_map(phi: np.ndarray) -> np.ndarray:
    """Exp: R^d -> SO(n) (Rodrigues in 3-D)."""
    phi = np.asarray(phi, dtype=float)
    if phi.shape == (1,):
        c, s = np.cos(phi[0]), np.sin(phi[0])
        return np.array([[c, -s], [s, c]])
    theta = float(np.sqrt(phi @ phi))
    K = hat(phi)
    if theta < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + (np.sin(theta) / theta) * K + ((1.0 - np.cos(theta)) / theta**2) * (K @ K)


def log_map(R: np.ndarray) -> np.ndarray:
    """Log: SO(n) -> R^d, the angle in (−π, π] (2-D) or the rotation vector of norm ≤ π."""
    R = np.asarray(R, dtype=float)
    if R.shape == (2, 2):
        return np.array([np.arctan2(R[1, 0], R[0, 0])])
    cos_t = np.clip(0.5 * (np.trace(R) - 1.0), -1.0, 1.0)
    theta = float(np.arccos(cos_t))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-6:
        return 0.5 * w
    if np.pi - theta < 1e-4:
        # near π the antisymmetric part vanishes: take the axis from R + I
        B = 0.5 * (R + np.eye(3))
        j = int(np.argmax(np.diag(B)))
        axis = B[:, j] / np.sqrt(max(B[j, j], 1e-300))
        if axis @ w < 0:
            axis = -axis
        return theta * axis
    return (theta / (2.0 * np.sin(theta))) * w


def adjoint(R: np.ndarray) -> np.ndarray:
    return np.ones((1, 1)) if R.shape == (2, 2) else R


def left_jacobian(phi: np.ndarray) -> np.ndarray:
    phi = np.asarray(phi, dtype=float)
    if phi.shape == (1,):
        return np.ones((1, 1))
    theta = float(np.sqrt(phi @ phi))
    K = hat(phi)
    if theta < 1e-6:
        return np.eye(3) + 0.5 * K + K @ K / 6.0
    return (
        np.eye(3)
        + ((1.0 - np.cos(theta)) / theta**2) * K
        + ((theta - np.sin(theta)) / theta**3) * (K @ K)
    )


def lever(a: np.ndarray) -> np.ndarray:
    """∂(φ × a)/∂φ for arms a (M, n): (M, 3, 3) in 3-D, (M, 2, 1) in 2-D."""
    a = np.asarray(a, dtype=float)
    M, n = a.shape
    if n == 2:
        return np.stack([-a[:, 1], a[:, 0]], axis=1)[:, :, None]
    L = np.zeros((M, 3, 3))
    # −[a]×
    L[:, 0, 1], L[:, 0, 2] = a[:, 2], -a[:, 1]
    L[:, 1, 0], L[:, 1, 2] = -a[:, 2], a[:, 0]
    L[:, 2, 0], L[:, 2, 1] = a[:, 1], -a[:, 0]
    return L


def omega_matrix(omega: np.ndarray) -> np.ndarray:
    """W with W a = ω × a: ω J (2-D, ω scalar in a (1,) array) or [ω]× (3-D)."""
    omega = np.asarray(omega, dtype=float)
    return omega[0] * _J2 if omega.shape == (1,) else hat(omega)


def omega_cross(omega: np.ndarray, a: np.ndarray) -> np.ndarray:
    """ω × a for arms a (M, n)."""
    return np.asarray(a, dtype=float) @ omega_matrix(omega).T
