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

__all__ = ["cv_predict", "position_update"]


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
def position_update(x, P, z, r):
    """Kalman update of x (2n,), P (2n, 2n) with a position z (n,), R = r I, in place
    (Joseph form)."""
    m = x.shape[0]
    n = m // 2
    S = P[:n, :n].copy()
    for j in range(n):
        S[j, j] += r
    K = np.ascontiguousarray(P[:, :n]) @ np.linalg.inv(S)
    y = z - x[:n]
    for a in range(m):
        for j in range(n):
            x[a] += K[a, j] * y[j]
    IKH = np.eye(m)
    IKH[:, :n] -= K
    Pn = IKH @ P @ IKH.T + r * (K @ K.T)
    P[:, :] = Pn
