"""Compiled sampling of a rigid obstacle at many times (flightvf.geometry.Obstacle).

A kinematic campaign run samples every obstacle point at every Runge–Kutta stage:
o_i(t) = c(t) + R(ψ(t)) b_i and ȯ_i(t) = ċ(t) + ω × (R b_i). In numpy that is a
dozen array passes over T × N × n floats, and it was a third of a run. This loop does
one pass with the same arithmetic in the same order (the trigonometry of c(t), ċ(t)
and ψ(t) stays in numpy, outside), so its output equals the numpy reference bit for
bit; ``tests/test_geometry_motion.py`` checks it. Compiled lazily and cached on disk
(numba ``cache=True``); without numba the loop runs as plain Python.
"""

from __future__ import annotations

import numpy as np

try:  # numba is a dependency; the plain-Python loop remains if it cannot be imported
    import numba
except ImportError:  # pragma: no cover
    numba = None

__all__ = ["rigid_samples"]


def _jit(fn):
    if numba is None:  # pragma: no cover
        return fn
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)


@_jit
def _rigid_samples(b, c, s, turned, center, center_velocity, yaw_rate, pts, vel):
    T, N, n = pts.shape
    for k in range(T):
        # The time's values in locals: the stores into pts/vel may alias the inputs as far
        # as the compiler knows, and it reloaded every one of them for every point.
        ck, sk, rot = c[k], s[k], turned[k]
        c0, c1 = center[k, 0], center[k, 1]
        v0, v1 = center_velocity[k, 0], center_velocity[k, 1]
        P, V = pts[k], vel[k]
        for i in range(N):
            b0, b1 = b[i, 0], b[i, 1]
            if rot:
                r0 = ck * b0 - sk * b1
                r1 = sk * b0 + ck * b1
            else:
                r0 = b0
                r1 = b1
            P[i, 0] = r0 + c0
            P[i, 1] = r1 + c1
            if yaw_rate != 0.0:
                V[i, 0] = v0 - yaw_rate * r1
                V[i, 1] = v1 + yaw_rate * r0
            else:
                V[i, 0] = v0
                V[i, 1] = v1
            for j in range(2, n):
                P[i, j] = b[i, j] + center[k, j]
                V[i, j] = center_velocity[k, j]


def rigid_samples(
    b: np.ndarray,
    yaw: np.ndarray,
    center: np.ndarray,
    center_velocity: np.ndarray,
    yaw_rate: float,
    out: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Points and velocities (T, N, n) of body points ``b`` (N, n) at T times.

    ``yaw`` (T,) is ψ(t_k), ``center`` and ``center_velocity`` (T, n) are c(t_k) and
    ċ(t_k); the rotation is about the vertical (the first two axes), at rate ω =
    ``yaw_rate``. ``out``: (T, N, n) arrays to write into (e.g. one obstacle's slice of
    a stacked array), else new ones.
    """
    T, (N, n) = len(yaw), b.shape
    turned = yaw != 0.0
    c, s = np.cos(yaw), np.sin(yaw)
    if out is None:
        pts, vel = np.empty((T, N, n)), np.empty((T, N, n))
    else:
        pts, vel = out
        if pts.shape != (T, N, n) or vel.shape != (T, N, n):
            raise ValueError(f"out arrays must be {(T, N, n)}, got {pts.shape}, {vel.shape}")
    _rigid_samples(
        np.ascontiguousarray(b, dtype=float), c, s, turned,
        np.ascontiguousarray(center, dtype=float),
        np.ascontiguousarray(center_velocity, dtype=float), float(yaw_rate), pts, vel,
    )  # fmt: skip
    return pts, vel
