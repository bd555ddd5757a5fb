"""Kinematic motion models for obstacle tracks: constant velocity and constant acceleration.

A point moving in R^n is modelled axis by axis. Along one axis the state is
the position and its first ``order - 1`` derivatives,

    x = [p, p', p'']            (order 3, constant acceleration, CA)
    x = [p, p']                 (order 2, constant velocity, CV)

and the highest derivative is driven by continuous white noise of spectral
density ``q``: for CV that is a white-noise *acceleration* with
E[a(t) a(s)] = q δ(t - s), units m²/s³; for CA a white-noise jerk, m²/s⁵.
Over a step dt the exact discretisation is

    x(t + dt) = F(dt) x(t) + w,     w ~ N(0, Q(dt)),
    F_ij = dt^(j-i) / (j-i)!                         (j >= i, else 0)
    Q_ij = q dt^(2k-1-i-j) / ((k-1-i)! (k-1-j)! (2k-1-i-j))

with k = order. For CV this is Q = q [[dt³/3, dt²/2], [dt²/2, dt]], the
matrix ``filterpy.common.Q_continuous_white_noise`` returns. Because the
discretisation is exact, predicting by dt1 then dt2 equals predicting by
dt1 + dt2: irregular time steps need no special care.

In n dimensions with the same q on every axis the full state, ordered by
derivative ([x y z x' y' z']), has F = kron(F1, I_n), Q = kron(Q1, I_n) and
the measurement of the position is H = [I_n 0].

The steady-state helpers at the end answer "how well can this filter know the
velocity?" for a sensor of noise σ sampled every T seconds: the Riccati
solution gives the optimal error covariance, a Lyapunov equation the error of
the (sub-optimal) filter on a truth with other noise, and a linear solve the
lag bias under an unmodelled constant acceleration. Tests derive their
tolerances from these, and ``tune_q`` picks the q that minimises the RMS
velocity error for an expected manoeuvre.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import factorial

import numpy as np
from filterpy.common import Q_continuous_white_noise
from scipy.linalg import solve_discrete_are, solve_discrete_lyapunov
from scipy.optimize import minimize_scalar

ORDERS = {"cv": 2, "ca": 3}


@dataclass(frozen=True)
class KinematicModel:
    """A CV (order 2) or CA (order 3) model driven by white noise of spectral density ``q``.

    ``q`` is in m²/s³ for CV (white-noise acceleration) and m²/s⁵ for CA
    (white-noise jerk).
    """

    order: int = 2
    q: float = 1.0

    def __post_init__(self) -> None:
        if self.order not in (2, 3):
            raise ValueError(f"order must be 2 (CV) or 3 (CA), got {self.order}")
        if not (np.isfinite(self.q) and self.q > 0.0):
            raise ValueError(f"q (white-noise spectral density) must be finite, > 0: {self.q}")

    @classmethod
    def named(cls, name: str, q: float) -> KinematicModel:
        """``"cv"`` or ``"ca"``."""
        try:
            return cls(order=ORDERS[name], q=q)
        except KeyError:
            raise ValueError(f"model must be one of {sorted(ORDERS)}, got {name!r}") from None

    # --- one axis, one step --------------------------------------------------------------
    def F1(self, dt: float) -> np.ndarray:
        """State transition along one axis, (k, k)."""
        if self.order == 2:
            return np.array([[1.0, dt], [0.0, 1.0]])
        return np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])

    def Q1(self, dt: float) -> np.ndarray:
        """Process noise along one axis, (k, k): the closed form of ``Q1_batch`` for one
        step (this runs per track and step; ``Q1_filterpy`` is the reference)."""
        q = self.q
        if self.order == 2:
            d2 = dt * dt
            return q * np.array([[d2 * dt / 3.0, d2 / 2.0], [d2 / 2.0, dt]])
        return self.Q1_batch(np.array([dt]))[0]

    def Q1_filterpy(self, dt: float) -> np.ndarray:
        """The same matrix from ``filterpy.common.Q_continuous_white_noise``."""
        return np.asarray(Q_continuous_white_noise(self.order, dt=dt, spectral_density=self.q))

    # --- one axis, many steps at once (the batched tracks) -------------------------------
    def F1_batch(self, dt: np.ndarray) -> np.ndarray:
        """F1 for each dt, (M, k, k)."""
        dt = np.asarray(dt, dtype=float)
        k = self.order
        out = np.zeros(dt.shape + (k, k))
        for i in range(k):
            for j in range(i, k):
                out[..., i, j] = dt ** (j - i) / factorial(j - i)
        return out

    def Q1_batch(self, dt: np.ndarray) -> np.ndarray:
        """Q1 for each dt (closed form, equal to ``Q1``), (M, k, k)."""
        dt = np.asarray(dt, dtype=float)
        k = self.order
        out = np.empty(dt.shape + (k, k))
        for i in range(k):
            for j in range(k):
                p = 2 * k - 1 - i - j
                out[..., i, j] = dt**p / (factorial(k - 1 - i) * factorial(k - 1 - j) * p)
        return self.q * out

    # --- full n-dimensional state ordered by derivative ----------------------------------
    def F(self, dt: float, n: int) -> np.ndarray:
        """kron(F1, I_n), (k n, k n)."""
        return _kron_eye(self.F1(dt), n)

    def Q(self, dt: float, n: int) -> np.ndarray:
        """kron(Q1, I_n), (k n, k n)."""
        return _kron_eye(self.Q1(dt), n)

    def H(self, n: int) -> np.ndarray:
        """Position measurement, (n, k n)."""
        H = np.zeros((n, self.order * n))
        H[:, :n] = np.eye(n)
        return H

    def initial_P1(self, sigma: float, sigma_v: float, sigma_a: float) -> np.ndarray:
        """Covariance of a track started from one position measurement: the position is
        known to the sensor noise, the derivatives only to a large prior."""
        diag = [sigma**2, sigma_v**2, sigma_a**2][: self.order]
        return np.diag(diag)


def _kron_eye(A: np.ndarray, n: int) -> np.ndarray:
    """kron(A, I_n) without np.kron's overhead (this runs per track and step)."""
    k = A.shape[0]
    out = np.zeros((k, n, k, n))
    for i in range(n):
        out[:, i, :, i] = A
    return out.reshape(k * n, k * n)


# --- steady state: what the filter can know --------------------------------------------
def _H1(order: int) -> np.ndarray:
    H = np.zeros((1, order))
    H[0, 0] = 1.0
    return H


def steady_state(model: KinematicModel, dt: float, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state prior covariance and gain of the filter sampled every ``dt``.

    Returns (P_prior (k, k), K (k,)) along one axis, from the discrete
    algebraic Riccati equation P = F P Fᵀ − F P Hᵀ (H P Hᵀ + R)⁻¹ H P Fᵀ + Q.
    """
    F, Q, H = model.F1(dt), model.Q1(dt), _H1(model.order)
    R = np.array([[sigma**2]])
    P = solve_discrete_are(F.T, H.T, Q, R)
    K = (P @ H.T / (H @ P @ H.T + R)).ravel()
    return P, K


def steady_state_error(
    model: KinematicModel,
    dt: float,
    sigma: float,
    q_true: float = 0.0,
    accel: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Posterior error covariance and bias, per axis, of ``model``'s steady-state filter
    on a truth that is CV with white-noise acceleration ``q_true`` plus a constant
    (unmodelled for CV) acceleration ``accel``.

    With A = (I − K H) F the posterior error obeys e⁺ = A e + (I − K H)(w + b) − K v,
    so its covariance solves Σ = A Σ Aᵀ + (I−KH) Q_true (I−KH)ᵀ + K R Kᵀ and its
    mean solves e = A e + (I − K H) b, b the state increment the model misses.
    Returns (Σ (k, k), bias (k,)); the velocity entries are [1, 1] and [1].
    """
    k = model.order
    _, K = steady_state(model, dt, sigma)
    H = _H1(k)
    F = model.F1(dt)
    IKH = np.eye(k) - np.outer(K, H)
    A = IKH @ F
    Qt = np.zeros((k, k))
    if q_true > 0.0 and k != 2:
        raise ValueError("q_true > 0 (a white-noise acceleration truth) is modelled for CV only")
    if q_true > 0.0:
        Qt[:2, :2] = KinematicModel(2, q_true).Q1(dt)
    W = IKH @ Qt @ IKH.T + np.outer(K, K) * sigma**2
    Sigma = solve_discrete_lyapunov(A, W)
    b = np.zeros(k)
    if k == 2:
        b[:] = [0.5 * accel * dt**2, accel * dt]  # what CV's F misses each step
    bias = np.linalg.solve(np.eye(k) - A, IKH @ b)
    return Sigma, bias


def velocity_error_bound(
    model: KinematicModel, dt: float, sigma: float, q_true: float = 0.0, accel: float = 0.0
) -> float:
    """Steady-state RMS velocity error along one axis: sqrt(Σ_vv + bias_v²)."""
    Sigma, bias = steady_state_error(model, dt, sigma, q_true, accel)
    return float(np.sqrt(Sigma[1, 1] + bias[1] ** 2))


def tune_q(dt: float, sigma: float, accel: float, order: int = 2) -> float:
    """The q of a CV model that minimises the steady-state RMS velocity error per axis
    on a target with measurement noise ``sigma`` sampled every ``dt`` and an
    unmodelled acceleration of magnitude ``accel`` (a manoeuvre, e.g. v²/r of a turn)."""
    if order != 2:
        raise ValueError("tune_q handles the CV model (order 2)")
    if accel <= 0.0:
        raise ValueError("accel must be > 0: without a manoeuvre the best q is 0")

    def cost(logq: float) -> float:
        return velocity_error_bound(KinematicModel(2, float(np.exp(logq))), dt, sigma, 0.0, accel)

    res = minimize_scalar(cost, bounds=(np.log(1e-6), np.log(1e6)), method="bounded")
    return float(np.exp(res.x))
