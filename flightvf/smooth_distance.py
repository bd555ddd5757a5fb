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
    Since exp(x_i − m) = (D_O/d_i)^(1/h) ∈ (0, 1], this is evaluated as
    D^h = D_O·S^(−h), S = Σ_i (D_O/d_i)^(1/h) ∈ [1, N] — the proof's form
    of Lemma 1 — which needs no log/exp at all when 1/h is an integer
    (h = 0.2: five multiplications per point) and exp(log(·)/h) otherwise.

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

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "SmoothDistance",
    "EuclideanDistance",
    "smooth_distance",
    "euclidean_distance",
    "prepare_inputs",
]

_TINY = np.finfo(float).tiny
_HUGE = np.finfo(float).max
_BLOCK = 1 << 16  # query rows × points per block of the vectorised path (stays in cache)
_CHUNK = 1 << 20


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


def _all_finite(X: np.ndarray) -> bool:
    # min and max propagate NaN and expose ±inf; cheaper than isfinite().all(), never overflow.
    if X.size == 0:
        return True
    return math.isfinite(float(X.min())) and math.isfinite(float(X.max()))


def prepare_inputs(p, t, points, velocities, curve=None):
    """Validate the common arguments of the fields; returns (single, P (P, n), O, V).

    ``p`` is (n,) or (P, n) and finite, ``t`` finite, ``points`` (N, n) finite
    (N may be 0), ``velocities`` None or the shape of ``points``, ``curve`` (if given)
    of dimension n.
    """
    P = np.asarray(p, dtype=float)
    if P.ndim not in (1, 2) or P.shape[-1] < 1:
        raise ValueError(f"p must be (n,) or (P, n), got shape {P.shape}")
    if not (all(map(math.isfinite, P.tolist())) if P.ndim == 1 else _all_finite(P)):
        raise ValueError("p must be finite (no NaN or inf)")
    try:
        t_ok = math.isfinite(t)
    except TypeError:
        t_ok = False
    if not t_ok:
        raise ValueError(f"t must be finite, got {t!r}")
    P2 = P if P.ndim == 2 else P[None, :]
    n = P2.shape[1]
    O = np.asarray(points, dtype=float)
    if O.size == 0:
        O = O.reshape(0, n)
    if O.ndim != 2 or O.shape[1] != n:
        raise ValueError(f"points must have shape (N, {n}), got {O.shape}")
    if not _all_finite(O):
        raise ValueError("points must be finite (no NaN or inf)")
    V = None
    if velocities is not None:
        V = np.asarray(velocities, dtype=float)
        if V.size == 0 and O.shape[0] == 0:
            V = V.reshape(0, n)
        if V.shape != O.shape:
            raise ValueError(f"velocities shape {V.shape} differs from points shape {O.shape}")
        if not _all_finite(V):
            raise ValueError("velocities must be finite (no NaN or inf)")
    if curve is not None and curve.n != n:
        raise ValueError(f"curve dimension {curve.n} differs from p dimension {n}")
    return P.ndim == 1, P2, O, V


def _power_inv_h(r: np.ndarray, h: float) -> np.ndarray:
    """r^(1/h) in place for r ∈ (0, 1]: exp(log(r)/h), or repeated squaring if 1/h is an integer.

    This is the max-shifted exponential of the log-sum-exp: with
    x_i = −(1/h)·log d_i and m = max_i x_i = −(1/h)·log D_O,
    exp(x_i − m) = (D_O/d_i)^(1/h) ∈ (0, 1]; nothing can overflow, and the
    far points underflow harmlessly to 0.
    """
    k = 1.0 / h
    ki = round(k)
    if abs(k - ki) < 1e-12 and 1 <= ki <= 64:
        base = r.copy() if ki > 1 else r
        ki -= 1
        while ki:
            if ki & 1:
                r *= base
            ki >>= 1
            if ki:
                base *= base
        return r
    np.maximum(r, _TINY, out=r)  # r underflows to 0 only for d_i/D_O > 1e308
    np.log(r, out=r)
    r *= k
    return np.exp(r, out=r)


def _block(Pc: np.ndarray, Oc: np.ndarray, V: np.ndarray | None, ov: np.ndarray | None, h: float):
    """Rows of Pc (B, n) against all points Oc (N, n) (both relative to one reference point).

    Uses (15) rearranged to matrix products:
    ∇D^h = p·Σ_i a_i − Σ_i a_i·o_i and ∂D^h/∂t = −p·Σ_i a_i·ȯ_i + Σ_i a_i·(o_i·ȯ_i).
    """
    n = Pc.shape[1]
    OcT = Oc.T.copy()  # contiguous coordinate rows
    q = None  # q_i = ‖p − o_i‖² = 2·d_i; the factor 2 is folded into the scalars below
    with np.errstate(over="ignore"):
        for j in range(n):
            qj = np.subtract.outer(Pc[:, j], OcT[j])
            qj *= qj
            q = qj if q is None else np.add(q, qj, out=q)
    np.minimum(q, _HUGE, out=q)  # ‖p − o_i‖ ≳ 1.3e154 overflows: see _single
    rows = np.arange(Pc.shape[0])
    nearest = np.argmin(q, axis=1)
    q_O = q[rows, nearest]
    D_O = 0.5 * q_O
    if q_O.min() < 2 * _TINY:  # at an obstacle point: floor the zero distances
        np.maximum(q, 2 * _TINY, out=q)
    q_Oc = np.maximum(q_O, 2 * _TINY)
    e = _power_inv_h(np.divide(q_Oc[:, None], q), h)  # exp(x_i − m) = (D_O/d_i)^(1/h)
    S = e.sum(axis=1)  # Σ exp(x_i − m) ∈ [1, N]
    D_h = 0.5 * q_Oc * S ** (-h)  # exp(−h·(m + log S))
    e *= (2.0 * D_h / S)[:, None]  # scale before dividing: a_i stays ≤ 1 even at q_i ≈ 0
    a = np.divide(e, q, out=e)  # a_i = w_i·D^h/d_i ∈ [0, 1]
    grad = Pc * a.sum(axis=1)[:, None] - a @ Oc
    if V is None:
        dD_dt = np.zeros(Pc.shape[0])
    else:
        dD_dt = a @ ov - np.einsum("ij,ij->i", Pc, a @ V)
    return np.minimum(D_h, D_O), grad, dD_dt, D_O, nearest


def _single(p: np.ndarray, O: np.ndarray, V: np.ndarray | None, h: float):
    """One query point. Works on the transposed (n, N) differences: numpy's inner
    loops then run over the N points instead of over n = 2..6 coordinates."""
    dT = np.subtract(O.T, p[:, None], order="C")  # rows o_i,j − p_j, (n, N), contiguous
    with np.errstate(over="ignore"):
        d = dT[0] * dT[0]
        for j in range(1, dT.shape[0]):
            d += dT[j] * dT[j]
    # ‖p − o_i‖² overflows for ‖p − o_i‖ ≳ 1.3e154: cap it at the largest float. The capped
    # d_i is smaller than the true one, so D^h ≤ D_O (Lemma 1) stays conservative, and a
    # point that far has B ≈ 1e307, Θ1 = 1: F = Φ.
    np.minimum(d, _HUGE, out=d)
    d *= 0.5
    nearest = int(np.argmin(d))
    D_O = float(d[nearest])
    if D_O < _TINY:  # at an obstacle point: floor the zero distances
        np.maximum(d, _TINY, out=d)
    D_Oc = max(D_O, _TINY)
    e = _power_inv_h(np.divide(D_Oc, d), h)  # exp(x_i − m)
    S = float(e.sum())
    D_h = D_Oc * S ** (-h)
    b = np.divide(e, d, out=e)  # a_i = b_i·D^h/S
    scale = D_h / S
    grad = (dT @ b) * -scale  # Σ a_i·(p − o_i)
    if V is None:
        dD_dt = 0.0
    else:
        dT *= b
        dD_dt = float(np.einsum("ij,ji->", dT, V)) * scale  # −Σ a_i·(p − o_i)·ȯ_i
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
    # Coordinates relative to one obstacle point keep p·Σa − Σa·o free of cancellation.
    ref = O[0]
    Oc = O - ref
    Pc = P - ref
    ov = None if V is None else np.einsum("ij,ij->i", Oc, V)
    rows = max(1, _BLOCK // O.shape[0])
    parts = [_block(Pc[i : i + rows], Oc, V, ov, h) for i in range(0, P.shape[0], rows)]
    D_h, grad, dD_dt, D_O, nearest = (np.concatenate(x) for x in zip(*parts))
    return SmoothDistance(D_h, grad, dD_dt, P - grad, D_O, nearest)


def euclidean_distance(p, points) -> EuclideanDistance:
    """Euclidean distance ‖p − o‖ to the nearest point o of ``points`` (for comparison).

    ‖p − o‖² overflows for ‖p − o‖ ≳ 1.3e154: the ranking then uses the differences
    scaled by their largest magnitude, and the distance is a hypot (no overflow).
    """
    P = np.asarray(p, dtype=float)
    n = P.shape[-1]
    O = _check_points(points, n)
    if P.ndim == 1:
        dT = np.subtract(O.T, P[:, None], order="C")
        with np.errstate(over="ignore"):
            d2 = dT[0] * dT[0]
            for j in range(1, n):
                d2 += dT[j] * dT[j]
        i = int(np.argmin(d2))
        if not math.isfinite(float(d2[i])):
            dT = dT / float(np.max(np.abs(dT)))
            i = int(np.argmin(np.einsum("ji,ji->i", dT, dT)))
        return EuclideanDistance(float(np.hypot.reduce(O[i] - P)), O[i].copy(), i)
    rows = max(1, _CHUNK // max(1, O.shape[0] * n))
    idx = []
    for s in range(0, P.shape[0], rows):
        diff = P[s : s + rows, None, :] - O[None, :, :]
        with np.errstate(over="ignore"):
            d2 = np.einsum("bij,bij->bi", diff, diff)
        far = ~np.isfinite(np.min(d2, axis=1))
        if np.any(far):
            sc = diff[far] / np.max(np.abs(diff[far]), axis=(1, 2))[:, None, None]
            d2[far] = np.einsum("bij,bij->bi", sc, sc)
        idx.append(np.argmin(d2, axis=1))
    index = np.concatenate(idx)
    W = O[index]
    return EuclideanDistance(np.hypot.reduce(P - W, axis=1), W, index)
