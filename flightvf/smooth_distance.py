"""The smooth half-squared distance D^h to a point set (spec §2, (10)–(16)).

For obstacle points o_i(t), i = 1..N, with d_i = ½‖p − o_i‖²,

    D^h = (Σ_i d_i^(−1/h))^(−h)                                   (10)

is a smooth under-approximation of the half-squared distance
D_O = min_i d_i: 0 ≤ D^h ≤ D_O and D^h → D_O as h → 0⁺ (Lemma 1, (11)–(12)).

Log domain
    d_i^(−1/h) overflows already for h = 0.2 at ordinary distances
    (0.01^(−5) = 1e10, 1e-6^(−50) = inf), so we compute
    log D^h = −h·L with L = logsumexp_i(x_i), x_i = −(1/h)·log d_i,
    L = m + log Σ_i exp(x_i − m), m = max_i x_i (every exponent ≤ 0).

Derivatives
    With the softmax weights w_i = exp(x_i − L) (Σ w_i = 1) and the
    coefficients a_i = w_i·D^h/d_i ∈ [0, 1] (because D^h ≤ d_i),

    ∇D^h = Σ_i a_i·(p − o_i)                                      (15)
    ∂D^h/∂t = −Σ_i a_i·(p − o_i)·ȯ_i
    o*^h = p − ∇D^h                                               (16)

    For a single point a = 1 and o*^h = o: the smoothed witness generalises
    the nearest point.

At an obstacle point (d_i = 0) the distance is 0 and the gradient is its
limit 0; d_i is floored at the smallest normal float so that no log(0) or
division by zero is ever evaluated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SmoothDistance", "EuclideanDistance", "smooth_distance", "euclidean_distance"]

_TINY = np.finfo(float).tiny
_CHUNK = 1 << 20  # query rows × points per block in the vectorised path


@dataclass
class SmoothDistance:
    """D^h and its derivatives; arrays have a leading axis P for many query points."""

    D_h: np.ndarray | float  # (10)
    grad: np.ndarray  # ∇D^h (15)
    dD_dt: np.ndarray | float  # ∂D^h/∂t
    witness: np.ndarray  # o*^h = p − ∇D^h (16)
    D_O: np.ndarray | float  # min_i d_i (the exact half-squared distance)
    nearest: np.ndarray | int  # argmin_i d_i


@dataclass
class EuclideanDistance:
    """Euclidean distance ‖p − o‖ to the nearest point o, the point and its index."""

    distance: np.ndarray | float
    witness: np.ndarray
    index: np.ndarray | int


def _check_points(points, n: int, name: str = "points") -> np.ndarray:
    O = np.asarray(points, dtype=float)
    if O.ndim == 1 and O.shape[0] == n:
        O = O[None, :]
    if O.ndim != 2 or O.shape[1] != n:
        raise ValueError(f"{name} must have shape (N, {n}), got {O.shape}")
    if O.shape[0] == 0:
        raise ValueError(f"{name} is empty: the smooth distance needs at least one point")
    return O


def _block(P: np.ndarray, O: np.ndarray, V: np.ndarray | None, h: float):
    """Rows of P (B, n) against all points O (N, n); returns the SmoothDistance fields."""
    diff = P[:, None, :] - O[None, :, :]  # (B, N, n)
    d = 0.5 * np.einsum("bij,bij->bi", diff, diff)
    nearest = np.argmin(d, axis=1)
    D_O = np.take_along_axis(d, nearest[:, None], axis=1)[:, 0]
    dc = np.maximum(d, _TINY)
    x = np.log(dc) * (-1.0 / h)
    m = np.max(x, axis=1, keepdims=True)
    e = np.exp(x - m)
    S = np.sum(e, axis=1, keepdims=True)
    L = m + np.log(S)
    D_h = np.exp(-h * L)  # (B, 1)
    a = (e / S) * (D_h / dc)  # w_i·D^h/d_i, in [0, 1]
    grad = np.einsum("bi,bij->bj", a, diff)
    if V is None:
        dD_dt = np.zeros(P.shape[0])
    else:
        dD_dt = -np.einsum("bi,bij,ij->b", a, diff, V)
    D_h = np.minimum(D_h[:, 0], D_O)  # Lemma 1 exactly, despite rounding
    return D_h, grad, dD_dt, D_O, nearest


def _single(p: np.ndarray, O: np.ndarray, V: np.ndarray | None, h: float):
    diff = p - O  # (N, n)
    d = 0.5 * np.einsum("ij,ij->i", diff, diff)
    nearest = int(np.argmin(d))
    D_O = float(d[nearest])
    dc = np.maximum(d, _TINY)
    x = np.log(dc)
    x *= -1.0 / h
    m = x[nearest]  # the nearest point has the largest exponent
    x -= m
    e = np.exp(x, out=x)
    S = float(e.sum())
    L = m + np.log(S)
    D_h = float(np.exp(-h * L))
    e *= D_h / S
    a = np.divide(e, dc, out=e)
    grad = a @ diff
    dD_dt = 0.0 if V is None else -float(a @ np.einsum("ij,ij->i", diff, V))
    return min(D_h, D_O), grad, dD_dt, D_O, nearest


def smooth_distance(p, points, h: float, velocities=None) -> SmoothDistance:
    """D^h(p, t) (10), ∇D^h (15), ∂D^h/∂t and the smoothed witness o*^h (16).

    Parameters
    ----------
    p : (n,) or (P, n)
        Query point(s).
    points : (N, n)
        Obstacle points o_i(t), N ≥ 1.
    h : float
        Smoothing, h > 0.
    velocities : (N, n), optional
        ȯ_i(t); without them ∂D^h/∂t = 0 (static obstacles).
    """
    h = float(h)
    if not (np.isfinite(h) and h > 0):
        raise ValueError(f"h must be finite and > 0, got {h}")
    P = np.asarray(p, dtype=float)
    n = P.shape[-1]
    O = _check_points(points, n)
    V = None if velocities is None else _check_points(velocities, n, "velocities")
    if V is not None and V.shape != O.shape:
        raise ValueError(f"velocities shape {V.shape} differs from points shape {O.shape}")
    if P.ndim == 1:
        D_h, grad, dD_dt, D_O, nearest = _single(P, O, V, h)
        return SmoothDistance(D_h, grad, dD_dt, P - grad, D_O, nearest)
    rows = max(1, _CHUNK // max(1, O.shape[0] * n))
    parts = [_block(P[i : i + rows], O, V, h) for i in range(0, P.shape[0], rows)]
    D_h, grad, dD_dt, D_O, nearest = (np.concatenate(x) for x in zip(*parts))
    return SmoothDistance(D_h, grad, dD_dt, P - grad, D_O, nearest)


def euclidean_distance(p, points) -> EuclideanDistance:
    """Euclidean distance ‖p − o‖ to the nearest point o of ``points`` (for comparison)."""
    P = np.asarray(p, dtype=float)
    n = P.shape[-1]
    O = _check_points(points, n)
    if P.ndim == 1:
        diff = P - O
        d2 = np.einsum("ij,ij->i", diff, diff)
        i = int(np.argmin(d2))
        return EuclideanDistance(float(np.sqrt(d2[i])), O[i].copy(), i)
    rows = max(1, _CHUNK // max(1, O.shape[0] * n))
    idx = []
    for s in range(0, P.shape[0], rows):
        diff = P[s : s + rows, None, :] - O[None, :, :]
        idx.append(np.argmin(np.einsum("bij,bij->bi", diff, diff), axis=1))
    index = np.concatenate(idx)
    W = O[index]
    return EuclideanDistance(np.linalg.norm(P - W, axis=1), W, index)
