"""filterpy's constant-velocity predict and position update, compiled, in place.

A cloud track keeps its state in filterpy ``KalmanFilter`` objects (``kf.x``,
``kf.P``: what the NEES experiments and the tests read). Calling their ``predict``
and ``update`` costs ~30–70 µs each (argument checks, copies of x, P, K, S, the
prior and posterior); a track does four per scan, which alone is more than the
tracker's whole budget. These kernels evaluate the same equations on the same
arrays, in place:

* predict, x = [p, v] (n + n): x ← F x, P ← F P Fᵀ + Q with F = [[I, dt I], [0, I]]
  and Q = q [[dt³/3 I, dt²/2 I], [dt²/2 I, dt I]] (the exact discretisation of white
  acceleration noise), written per block;
* update with H = [I 0] and R = r I: S = H P Hᵀ + R, K = P Hᵀ S⁻¹, x ← x + K(z − Hx),
  and the Joseph form P ← (I − KH) P (I − KH)ᵀ + K R Kᵀ, as filterpy computes it.

``tests/test_cloud_fast.py`` checks them against filterpy's own calls.
"""

from __future__ import annotations

import numpy as np

from ._numba import jit

__all__ = ["cv_predict", "track_predict", "position_update"]


@jit
def cv_predict(x, P, dt, q):
    """x (2n,), P (2n, 2n) of a CV filter moved forward by dt > 0, in place."""
    n = x.shape[0] // 2
    for j in range(n):
        x[j] += dt * x[n + j]
    # F P Fᵀ by blocks: A = Ppp, B = Ppv, Bᵀ = Pvp, D = Pvv
    # A' = A + dt (B + Bᵀ) + dt² D; B' = B + dt D; D' = D
    for a in range(n):
        for b in range(n):
            P[a, b] += dt * (P[a, n + b] + P[n + a, b]) + dt * dt * P[n + a, n + b]
    for a in range(n):
        for b in range(n):
            P[a, n + b] += dt * P[n + a, n + b]
            P[n + a, b] += dt * P[n + a, n + b]
    q3, q2, q1 = q * dt**3 / 3.0, q * dt**2 / 2.0, q * dt
    for j in range(n):
        P[j, j] += q3
        P[j, n + j] += q2
        P[n + j, j] += q2
        P[n + j, n + j] += q1


@jit
def track_predict(x, P, yx, yP, dt, q, q_yaw):
    """A cloud track's two filters forward by dt: position [p, v] with q, yaw [ψ, ω]
    with q_yaw (one call instead of two)."""
    cv_predict(x, P, dt, q)
    cv_predict(yx, yP, dt, q_yaw)


@jit
def _spd_inverse(S):
    """Inverse of a small symmetric positive definite matrix (Gauss-Jordan; no pivoting
    is needed for SPD)."""
    n = S.shape[0]
    A = S.copy()
    inv = np.eye(n)
    for k in range(n):
        d = A[k, k]
        for j in range(n):
            A[k, j] /= d
            inv[k, j] /= d
        for i in range(n):
            if i != k:
                f = A[i, k]
                for j in range(n):
                    A[i, j] -= f * A[k, j]
                    inv[i, j] -= f * inv[k, j]
    return inv


@jit
def position_update(x, P, z, r):
    """Kalman update of x (2n,), P (2n, 2n) with a position z (n,), R = r I, in place
    (Joseph form: P ← A − A Kᵀ_(:, :n) + r K Kᵀ with A = (I − KH) P)."""
    m = x.shape[0]
    n = m // 2
    S = np.empty((n, n))
    for a in range(n):
        for b in range(n):
            S[a, b] = P[a, b]
        S[a, a] += r
    Si = _spd_inverse(S)
    K = np.zeros((m, n))
    for a in range(m):
        for b in range(n):
            for j in range(n):
                K[a, b] += P[a, j] * Si[j, b]
    y = np.empty(n)  # the innovation, before x changes
    for j in range(n):
        y[j] = z[j] - x[j]
    for a in range(m):
        for j in range(n):
            x[a] += K[a, j] * y[j]
    A = np.empty((m, m))
    for a in range(m):
        for b in range(m):
            s = P[a, b]
            for j in range(n):
                s -= K[a, j] * P[j, b]
            A[a, b] = s
    for a in range(m):
        for b in range(m):
            s = A[a, b]
            for j in range(n):
                s += -A[a, j] * K[b, j] + r * K[a, j] * K[b, j]
            P[a, b] = s
