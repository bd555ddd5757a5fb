"""Compiled per-point loops of the vehicle margin (flightvf.vehicle_model (L2)–(L4)).

The commander evaluates the margin every tick for every obstacle point (1 000 and
more): the numpy expressions of :mod:`flightvf.vehicle_model` cost 0.1–0.2 ms there in
a dozen array passes, these loops about a tenth of it in one. The numpy functions stay
the readable reference; ``tests/test_vehicle_model.py`` checks both give the same
numbers. Compiled at import for explicit signatures and cached on disk (numba
``cache=True``); without numba the loops run as plain Python.
"""

from __future__ import annotations

import math

import numpy as np

try:  # numba is a dependency; the plain-Python loops remain if it cannot be imported
    import numba
except ImportError:  # pragma: no cover
    numba = None

__all__ = ["displaced", "peak_speed", "point_margins", "radial_variances"]


def _jit(signature: str):
    """Eager compilation (cached on disk) of ``signature``, written with the names of
    `_TYPES`: at import, so that the commander's first tick does not compile (seconds)
    or load the cache (20 ms) inside the control loop."""

    def wrap(fn):
        if numba is None:  # pragma: no cover
            return fn
        sig = eval(signature, {}, _TYPES)  # noqa: S307 - our own constant strings
        return numba.njit(sig, cache=True, nogil=True, error_model="numpy")(fn)

    return wrap


if numba is not None:
    from numba import types as _t

    # Inputs read-only (frozen arrays are accepted, writable ones convert); the
    # covariances in any layout: the tracker's position block is a strided view of its
    # joint covariance, read in place instead of copied every tick.
    _TYPES = {
        "f8": _t.float64,
        "i8": _t.int64,
        "b1": _t.boolean,
        "void": _t.void,
        "Tuple": _t.Tuple,
        "R1": _t.Array(_t.float64, 1, "C", readonly=True),
        "R2": _t.Array(_t.float64, 2, "C", readonly=True),
        "A3": _t.Array(_t.float64, 3, "A", readonly=True),
        "W1": _t.float64[::1],
        "W2": _t.float64[:, ::1],
    }


@_jit("void(R1, R2, R2, R1, R1, f8, f8, f8, f8, f8, f8, f8, W2)")
def _point_margins(p, O, V, v, unc, c_lin, c_quad, sigma, reach0, base_w, k_w, lam, out):
    """Rows of ``out`` (N, 4): r_i, w_i (L2), width_i, ramped δ_i (L3) with unc_i added."""
    N, n = O.shape
    has_unc = unc.shape[0] == N
    for i in range(N):
        r2 = 0.0
        dv = 0.0
        s2 = 0.0
        for j in range(n):
            d = p[j] - O[i, j]
            r2 += d * d
            dv += d * v[j]
            s2 += V[i, j] * V[i, j]
        r = math.sqrt(r2)
        # as the numpy reference: at r = 0 the radial term is undefined and w is 0
        w = -dv / r + math.sqrt(s2) if r > 0.0 else 0.0
        if not (w > 0.0) or not math.isfinite(w):
            w = 0.0
        delta = w * c_lin + w * w * c_quad + sigma
        if has_unc and unc[i] > 0.0:
            delta += unc[i]
        width = max(base_w, k_w * w)
        ramp = (delta + reach0 + 2.0 * width - (r - lam)) / width
        ramp = min(max(ramp, 0.0), 1.0)
        out[i, 0] = r
        out[i, 1] = w
        out[i, 2] = width
        out[i, 3] = delta * ramp


@_jit("f8(A3, i8, f8, f8, f8, f8)")
def _radial_variance3(P, i, d0, d1, d2, r):
    """u_iᵀ P_i u_i for u_i = d / r in 3-D (the trace at r = 0): one division per point
    (u = d·(1/r)) instead of three, the quadratic form in registers, summed as the
    reference's einsum does, u_j P_jk u_k. The margin and the fused tick pass share it."""
    if r > 0.0:
        inv = 1.0 / r
        u0 = d0 * inv
        u1 = d1 * inv
        u2 = d2 * inv
        return (
            u0 * P[i, 0, 0] * u0 + u0 * P[i, 0, 1] * u1 + u0 * P[i, 0, 2] * u2
            + u1 * P[i, 1, 0] * u0 + u1 * P[i, 1, 1] * u1 + u1 * P[i, 1, 2] * u2
            + u2 * P[i, 2, 0] * u0 + u2 * P[i, 2, 1] * u1 + u2 * P[i, 2, 2] * u2
        )  # fmt: skip
    return P[i, 0, 0] + P[i, 1, 1] + P[i, 2, 2]


@_jit("void(R1, R2, A3, W1)")
def _radial_variances(p, O, P, out):
    """u_iᵀ P_i u_i (the trace at r_i = 0) into ``out``: u_i formed once per point and
    the quadratic form summed as the reference's einsum does, u_j P_jk u_k."""
    N, n = O.shape
    if n == 3:
        # The commander's case written out: one division per point (u = d·(1/r)) instead
        # of three, and the quadratic form in registers (the general loop below took 19 µs
        # for 1 000 points, more than the point margins and the peak speed together).
        p0, p1, p2 = p[0], p[1], p[2]
        for i in range(N):
            d0 = p0 - O[i, 0]
            d1 = p1 - O[i, 1]
            d2 = p2 - O[i, 2]
            r = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            out[i] = max(_radial_variance3(P, i, d0, d1, d2, r), 0.0)
        return
    u = np.empty(n)
    for i in range(N):
        r2 = 0.0
        for j in range(n):
            d = p[j] - O[i, j]
            u[j] = d
            r2 += d * d
        r = math.sqrt(r2)
        var = 0.0
        if r > 0.0:
            for j in range(n):
                u[j] = u[j] / r
            for j in range(n):
                for k in range(n):
                    var += u[j] * P[i, j, k] * u[k]
        else:
            for j in range(n):
                var += P[i, j, j]
        out[i] = max(var, 0.0)


@_jit("void(R1, R2, A3, f8, W1)")
def _radial_bounds(p, O, P, k, out):
    """k·√(u_iᵀ P_i u_i) into ``out``: the variances and their k σ in one call."""
    _radial_variances(p, O, P, out)
    for i in range(out.shape[0]):
        out[i] = k * math.sqrt(out[i])


@_jit("void(R1, R2, f8, R1, W2)")
def _displaced_points(p, O, delta, per_point, out):
    """o_i − ((δ − δ_i)⁺ / r_i)·(p − o_i) into ``out`` (L4); a point at r_i = 0 stays."""
    N, n = O.shape
    for i in range(N):
        r2 = 0.0
        for j in range(n):
            d = p[j] - O[i, j]
            r2 += d * d
        r = math.sqrt(r2)
        shift = max(delta - per_point[i], 0.0)
        scale = shift / r if r > 0.0 else 0.0
        for j in range(n):
            out[i, j] = O[i, j] - scale * (p[j] - O[i, j])


@_jit("f8(R2)")
def _peak_speed(V):
    """max_i ‖ȯ_i‖ (0 for no points); NaN if any speed is NaN, as numpy's max."""
    N, n = V.shape
    best = 0.0
    for i in range(N):
        s2 = 0.0
        for j in range(n):
            s2 += V[i, j] * V[i, j]
        s = math.sqrt(s2)
        if s > best or s != s:
            best = s
            if s != s:
                return s
    return best


def point_margins(
    p: np.ndarray,
    points: np.ndarray,
    velocities: np.ndarray,
    velocity: np.ndarray,
    uncertainty: np.ndarray | None,
    coefficients: tuple[float, float, float, float, float, float, float],
) -> np.ndarray:
    """(N, 4): r_i, w_i, width_i and the ramped δ_i of every point, in one pass.

    ``coefficients`` = (τ_e + T + t_s, 1/(2 a_e), σ, r_in − λ, r_in0 − r_in, 2 v_r/a_e, λ).
    """
    out = np.empty((len(points), 4))
    unc = np.zeros(0) if uncertainty is None else np.ascontiguousarray(uncertainty, float)
    O = np.ascontiguousarray(points, dtype=float)
    V = np.ascontiguousarray(velocities, dtype=float)
    p = np.ascontiguousarray(p, dtype=float)
    v = np.ascontiguousarray(velocity, dtype=float)
    n = O.shape[1] if O.ndim == 2 else -1
    # the loop reads V, p, v and the uncertainties by the points' rows and axes unchecked
    if V.shape != O.shape or p.shape != (n,) or v.shape != (n,) or len(unc) not in (0, len(O)):
        raise ValueError(
            f"point_margins: points {O.shape}, velocities {V.shape}, p {p.shape}, "
            f"velocity {v.shape}, uncertainty {unc.shape} do not match"
        )
    _point_margins(p, O, V, v, unc, *(float(c) for c in coefficients), out)
    return out


def radial_variances(
    p: np.ndarray, points: np.ndarray, position_cov: np.ndarray, k: float | None = None
) -> np.ndarray:
    """u_iᵀ P_i u_i per point (the trace where r_i = 0), in one pass; with ``k``, the
    bound k·σ_r,i = k·√(u_iᵀ P_i u_i) instead."""
    out = np.empty(len(points))
    P = position_cov
    if not (type(P) is np.ndarray and P.dtype == np.float64):
        P = np.asarray(P, dtype=float)
    p = np.ascontiguousarray(p, dtype=float)
    points = np.ascontiguousarray(points, dtype=float)
    n = points.shape[1] if points.ndim == 2 else -1
    if P.shape != (len(points), n, n) or p.shape != (n,):
        # the loop reads P[i] by the points' rows unchecked: refuse, do not read past it
        raise ValueError(
            f"position_cov: one (n, n) per point, got {P.shape} for points {points.shape}"
        )
    if k is None:
        _radial_variances(p, points, P, out)
    else:
        _radial_bounds(p, points, P, float(k), out)
    return out


def displaced(p: np.ndarray, points: np.ndarray, delta: float, per_point: np.ndarray) -> np.ndarray:
    """(N, n): every point moved away from p by (δ − δ_i)⁺ (L4), in one pass."""
    pts = np.ascontiguousarray(points, dtype=float)
    share = np.ascontiguousarray(per_point, dtype=float)
    if share.shape != (len(pts),):
        raise ValueError(f"per_point: one per point ({len(pts)}), got shape {share.shape}")
    out = np.empty_like(pts)
    _displaced_points(np.ascontiguousarray(p, dtype=float), pts, float(delta), share, out)
    return out


def peak_speed(velocities: np.ndarray) -> float:
    """The largest ‖ȯ_i‖ of (N, n) velocities, 0 for none, in one pass."""
    return float(_peak_speed(np.ascontiguousarray(velocities, dtype=float)))
