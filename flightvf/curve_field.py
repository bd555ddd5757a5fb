"""The curve-following vector field Φ(p, t) of reference [19] (spec §1).

Given a closed curve c(s, t), the field Φ drives a point p to the curve and
then along it at speed v_r, even while the curve moves.

Witness point (7)–(8)
    s*(p, t) = argmin_s ‖p − c(s, t)‖², D = p − c(s*, t), d = ‖D‖.
    The first-order condition is g(s) = −(p − c)·c_s = 0, with
    g'(s) = ‖c_s‖² − (p − c)·c_ss. We search globally over K equally spaced
    samples f_k = ‖p − c(s_k)‖² and refine by safeguarded Newton steps
    s ← s − g/g' (clipped to one sample spacing, with the Gauss–Newton
    curvature ‖c_s‖² where g' is not safely positive) until |Δs| < 1e-12.
    Not only the best sample is refined: every coarse local minimum j with
    f_j − L_j/4 ≤ min_k f_k, L_j the largest second difference
    f_{k−1} − 2f_k + f_{k+1} ≈ f''·ds² at k = j−1, j, j+1, may hide the nearest
    point (a sample is within ds/2 of its basin's minimum, so it overestimates
    it by at most ≈ L_j/8; the factor 2 covers the estimate of f''), and the
    nearest refined one wins. Two branches 1e-3 m apart in distance
    (near the centre of an ellipse) are thus both refined; the first-found
    wins an exact tie.

Static part
    N = −D/d (toward the curve), T = c_s/‖c_s‖ (along increasing s),
    G = (2/π)·atan(k_G·d), H = √(1 − G²), Φ_S = G·N + H·T, ‖Φ_S‖ = 1.
    Far from the curve G → 1 (converge), on it G = 0 (circulate).

Feed-forward of a moving curve
    Φ_T = −∂D/∂t at fixed p = d/dt c(s*(p, t), t) = c_t + c_s·ṡ*, where
    implicit differentiation of g(s*, t) = 0 gives
    ṡ* = (c_t·c_s − D·c_st) / (D·c_ss − ‖c_s‖²).

Near a focal point: the condition number of the witness is capped
    The denominator −g'(s*) = D·c_ss − ‖c_s‖² vanishes where p is at a centre
    of curvature (the centre of a circle: every curve point is nearest). With
    the condition number κ = ‖c_s‖²/|D·c_ss − ‖c_s‖²| (κ = r/ρ for a circle
    of radius r, ρ = distance of p from its centre; κ < 1 outside a convex
    curve) the exact witness slides at ‖c_s·ṡ*‖ = κ·|c_t·T − D·c_st/‖c_s‖|,
    unbounded as ρ → 0: 383 m/s 1 mm from the centre of the paper's 2-D
    dynamic curve at t = 3. We use ṡ* with |D·c_ss − ‖c_s‖²| floored at
    ‖c_s‖²/κ_max, κ_max = :data:`KAPPA_MAX` = 10 (sign kept), so that

    * Φ_T is exact wherever κ ≤ κ_max (a circle: ρ ≥ r/10, 99 % of its disc;
      everywhere outside a convex curve), and the spec's central-difference
      check holds there;
    * everywhere ‖Φ_T‖ ≤ ‖c_t‖ + κ_max·|c_t·T − D·c_st/‖c_s‖|, a bound set
      by the curve's own motion (the paper's 2-D dynamic curve at t = 3:
      ‖Φ_T‖ ≤ 11·0.256 m/s, reached 2.3 m/s for ρ < 0.15 m);
    * convergence is untouched: the term changed is along c_s ⊥ D, and
      V̇ = D·(ṗ − c_t − c_s·ṡ*) = D·(ṗ − c_t) for any ṡ* (D·c_s = 0 at the
      witness), so V̇ = −η·G·d (Proposition 2) still holds exactly;
    * ‖Φ‖ = v_r wherever the Φ_T used is ≤ v_r (η is computed from it); the
      static test vectors (Φ_T = 0) do not change.

    Inside the capped region the exact ṡ* had no physical meaning anyway: the
    distance profile along the curve is nearly flat and the witness is an
    ill-conditioned argmin. Where the bounded ‖Φ_T‖ still exceeds v_r, η = 0
    (spec §1.6): Φ = Φ_T chases the curve at up to the bound above, and the
    outer loop clamps it to max_speed and flags `saturated`.

Normalisation
    η = −Φ_S·Φ_T + √((Φ_S·Φ_T)² + v_r² − ‖Φ_T‖²) is the positive root of
    ‖η·Φ_S + Φ_T‖ = v_r, so Φ = η·Φ_S + Φ_T has ‖Φ‖ = v_r whenever
    ‖Φ_T‖ ≤ v_r; otherwise η = 0 (the robot can only chase the curve).
    With V = ½‖D‖², V̇ = −η·G·d ≤ 0 (Proposition 2 of [19]).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flightvf.curves import TWO_PI, Curve
from flightvf.params import FieldParams

__all__ = ["witness_parameter", "curve_field", "CurveFieldTerms", "coarse_samples", "KAPPA_MAX"]

_NEWTON_TOL = 1e-12
_NEWTON_MAX_ITER = 40
_NEWTON_ACCEPT = 1e-7  # a true Newton step this small leaves an error ~1e-14
_TWO_OVER_PI = 2.0 / np.pi
KAPPA_MAX = 10.0  # cap of the witness condition number in ṡ* (module docstring)


def coarse_samples(curve: Curve, t: float, K: int | None = None):
    """(s_k, c(s_k, t), ‖c(s_k, t)‖²) for the global witness search.

    Cached on the curve for the last t (for every t if the curve is static),
    so repeated evaluations at one t (a logging call after the control call,
    a second method at the same instant) sample the curve once.
    """
    K = int(curve.coarse_samples if K is None else K)
    t = float(t)
    cache = curve.__dict__.get("_flightvf_coarse")
    if cache is not None and cache[1] == K:
        if curve.static or cache[0] == t:
            return cache[2], cache[3], cache[4]
        s = cache[2]
    else:
        s = np.linspace(0.0, TWO_PI, K, endpoint=False)
    C = curve._value_grid(s, t)
    C2 = np.einsum("ij,ij->i", C, C)
    curve.__dict__["_flightvf_coarse"] = (t, K, s, C, C2)
    return s, C, C2


def _newton(P: np.ndarray, t: float, curve: Curve, s: np.ndarray, step_max: float):
    """Safeguarded Newton on g(s) = −(p − c)·c_s; returns (s, ‖p − c(s)‖²).

    Falls back to the start where the last iterate is farther than the start
    (Newton may wander to another stationary point near a focal point).
    """
    s0 = s
    s = s.copy()
    phi0 = None
    for _ in range(_NEWTON_MAX_ITER):
        c, c_s, c_ss = curve._jet(s, t)
        D = P - c
        phi = np.einsum("ij,ij->i", D, D)
        if phi0 is None:
            phi0 = phi
        g = -np.einsum("ij,ij->i", D, c_s)
        cs2 = np.einsum("ij,ij->i", c_s, c_s)
        gp = cs2 - np.einsum("ij,ij->i", D, c_ss)
        gp = np.where(gp > 1e-3 * cs2, gp, cs2)
        step = np.zeros_like(s)
        np.divide(-g, gp, out=step, where=gp > 1e-300)
        np.clip(step, -step_max, step_max, out=step)
        if np.all(np.abs(step) < _NEWTON_TOL):
            break
        s += step
    worse = phi > phi0
    return np.where(worse, s0, s), np.where(worse, phi0, phi)


def _newton1(p: np.ndarray, t: float, curve: Curve, s: float, step_max: float):
    """Scalar version of :func:`_newton` for one query point (the control loop)."""
    s0, phi0 = s, None
    for _ in range(_NEWTON_MAX_ITER):
        A = curve._jet1(s, t)  # rows c, c_s, c_ss
        D = p - A[0]
        phi = float(D @ D)
        if phi0 is None:
            phi0 = phi
        D_cs, D_css = A[1:] @ D
        c_s = A[1]
        cs2 = float(c_s @ c_s)
        gp = cs2 - D_css
        newton = gp > 1e-3 * cs2
        if not newton:
            gp = cs2
        if gp <= 1e-300:
            break
        step = min(max(D_cs / gp, -step_max), step_max)  # −g/g' with g = −D·c_s
        if abs(step) < _NEWTON_TOL:
            break
        if newton and abs(step) < _NEWTON_ACCEPT:
            # Quadratic convergence: the error after this step is O(step²) ≪ 1e-12.
            return s + step, phi
        s += step
    return (s0, phi0) if phi > phi0 else (s, phi)


def _parabola(dist: np.ndarray, r: np.ndarray, k: np.ndarray, ds: float):
    """Vertex offsets of the parabolas through the samples k−1, k, k+1 (periodic) of rows r."""
    K = dist.shape[-1]
    f_m = dist[r, (k - 1) % K]
    f_0 = dist[r, k]
    f_p = dist[r, (k + 1) % K]
    curv = f_m - 2.0 * f_0 + f_p
    delta = np.zeros_like(curv)
    np.divide(0.5 * ds * (f_m - f_p), curv, out=delta, where=curv > 0)
    return np.clip(delta, -0.5 * ds, 0.5 * ds)


def _grid_bounds(curve: Curve, C: np.ndarray) -> tuple[np.ndarray, float, float]:
    """(c̄, max a, max‖b‖) of the samples C, a = Δ²‖c − c̄‖², b = Δ²c; cached with C."""
    cache = curve.__dict__.get("_flightvf_grid_bounds")
    if cache is not None and cache[0] is C:
        return cache[1]
    c_bar = C.mean(axis=0)
    Cc = C - c_bar
    a = np.einsum("ij,ij->i", Cc, Cc)
    a = np.roll(a, 1) + np.roll(a, -1) - 2.0 * a
    b = np.roll(C, 1, axis=0) + np.roll(C, -1, axis=0) - 2.0 * C
    out = (c_bar, max(float(np.max(a)), 0.0), math.sqrt(float(np.max(np.einsum("ij,ij->i", b, b)))))
    curve.__dict__["_flightvf_grid_bounds"] = (C, out)
    return out


def _candidates(dist: np.ndarray, best: np.ndarray, tol: np.ndarray, P: np.ndarray, bounds):
    """Coarse local minima the grid's error bound cannot rule out: (rows, samples, margins).

    Rows of ``dist`` (P, K) are the samples f_k = ‖p − c(s_k)‖² − ‖p‖² of the query
    points ``P`` (P, n), ``best`` (P,) their minima, ``tol`` (P,) the rounding
    tolerance, ``bounds`` from :func:`_grid_bounds`. Near a local minimum s_m of f
    the nearest sample s_j is within ds/2, so f(s_j) − f(s_m) ≤ ½·f''(ξ)·(ds/2)²
    ≈ L_j/8 with L_j the largest second difference f_{k−1} − 2f_k + f_{k+1} ≈ f''·ds²
    at k = j−1, j, j+1. The sample j can hide a point nearer than the best sample
    only if f_j − margin_j ≤ min_k f_k, margin_j = L_j/4 + tol (a factor 2 for the
    estimate of f''): those are refined, the others ruled out. Returned in row-major
    order (ascending j within a row).
    """
    K = dist.shape[1]
    # First cut without a (P, K) pass: the second difference is a_k − 2(p − c̄)·b_k with
    # a = Δ²‖c − c̄‖², b = Δ²c (`_grid_bounds`), so L_j ≤ max a + 2‖p − c̄‖·max‖b‖.
    c_bar, a_max, b_max = bounds
    Pc = P - c_bar
    L_bound = a_max + 2.0 * np.sqrt(np.einsum("ij,ij->i", Pc, Pc)) * b_max
    limit = best + 0.25 * L_bound * (1.0 + 1e-9) + 2.0 * tol
    r, j = np.nonzero(dist <= limit[:, None])  # few per row
    e = [dist[r, (j + o) % K] for o in (-2, -1, 0, 1, 2)]
    local = (e[2] <= e[1]) & (e[2] <= e[3])
    r, j, e = r[local], j[local], [x[local] for x in e]
    L = np.maximum(
        np.maximum(e[0] + e[2] - 2.0 * e[1], e[1] + e[3] - 2.0 * e[2]), e[2] + e[4] - 2.0 * e[3]
    )
    margin = 0.25 * np.maximum(L, 0.0) + tol[r]
    keep = e[2] - margin <= best[r]
    return r[keep], j[keep], margin[keep]


def _vertex(dist: np.ndarray, k: int, ds: float) -> float:
    """Offset of the parabola vertex through the samples k−1, k, k+1 (periodic), |δ| ≤ ds/2."""
    K = dist.shape[0]
    f_m, f_0, f_p = float(dist[(k - 1) % K]), float(dist[k]), float(dist[(k + 1) % K])
    curv = f_m - 2.0 * f_0 + f_p
    if curv > 0:
        return min(max(0.5 * ds * (f_m - f_p) / curv, -0.5 * ds), 0.5 * ds)
    return 0.0


def _same_basin(s_a, s_b, ds: float):
    """|s_a − s_b| ≤ ds on the circle: a coarse sample in the basin of a refined point."""
    return np.abs((np.asarray(s_a) - s_b + np.pi) % TWO_PI - np.pi) <= ds


def _witness_one(p: np.ndarray, t: float, curve: Curve, s_prev, K) -> float:
    s_grid, C, C2 = coarse_samples(curve, t, K)
    ds = TWO_PI / s_grid.shape[0]
    dist = C2 - 2.0 * (C @ p)  # ‖p − c_k‖² − ‖p‖²
    k = int(np.argmin(dist))
    p2 = float(p @ p)
    # dist = ‖c‖² − 2p·c loses ~1e-16·(‖p‖² + ‖c‖²) to cancellation.
    tol = 1e-12 * (p2 + float(C2[k]))
    bounds = _grid_bounds(curve, C)
    _, cand, margin = _candidates(
        dist[None, :], dist[k : k + 1], np.array([tol]), p[None, :], bounds
    )
    s_best, phi_best = math.nan, math.inf
    if s_prev is not None and math.isfinite(s_prev):
        # Warm start: kept unless a candidate outside its basin is better (the global
        # check: the nearest branch can jump); ties keep the warm branch.
        s_best, phi_best = _newton1(p, t, curve, float(s_prev), ds)
        keep = ~_same_basin(s_grid[cand], s_best, ds) & (dist[cand] + p2 - margin < phi_best)
        cand = cand[keep]
        phi_best -= tol
    for j in cand.tolist():
        s_j, phi_j = _newton1(p, t, curve, float(s_grid[j]) + _vertex(dist, j, ds), ds)
        if phi_j < phi_best or s_best != s_best:  # the first one also if phi overflowed
            s_best, phi_best = s_j, phi_j
    return s_best % TWO_PI


def witness_parameter(
    p,
    t: float,
    curve: Curve,
    *,
    s_prev=None,
    K: int | None = None,
) -> float | np.ndarray:
    """Parameter s* of the nearest curve point, s* = argmin_s ‖p − c(s, t)‖² (7).

    Global: every coarse local minimum of the K samples that the grid's error
    bound cannot rule out is refined by Newton to |Δs| < 1e-12, and the nearest
    wins. ``s_prev`` (previous s*, float or (P,)) is a warm start, refined first
    and kept unless a candidate outside its basin refines to a nearer point (the
    global check: the nearest branch can jump); ties keep the warm branch.

    ``p`` is (n,) -> float, or (P, n) -> (P,). Result in [0, 2π).
    """
    P = np.asarray(p, dtype=float)
    if P.ndim == 1:
        return _witness_one(P, float(t), curve, s_prev, K)
    P2 = P
    s_grid, C, C2 = coarse_samples(curve, t, K)
    step_max = TWO_PI / s_grid.shape[0]
    # ‖p − c_k‖² = ‖p‖² − 2 p·c_k + ‖c_k‖²; ‖p‖² does not change the argmin.
    # Outer products per coordinate rather than a BLAS matrix product: a threaded
    # BLAS leaves its workers spinning and doubles the cost on a busy 2-core machine.
    Cm2 = -2.0 * C.T
    dist = np.add.outer(np.zeros(P2.shape[0]), C2)
    for j in range(P2.shape[1]):
        dist += np.multiply.outer(P2[:, j], Cm2[j])
    k = np.argmin(dist, axis=1)
    p2 = np.einsum("ij,ij->i", P2, P2)
    tol = 1e-12 * (p2 + C2[k])
    best = dist[np.arange(k.shape[0]), k]
    r, j, margin = _candidates(dist, best, tol, P2, _grid_bounds(curve, C))  # row-major
    if s_prev is not None and np.all(np.isfinite(s_prev)):
        s_prev = np.broadcast_to(np.asarray(s_prev, float), k.shape)
        s_star, phi_star = _newton(P2, t, curve, s_prev, step_max)
        keep = ~_same_basin(s_grid[j], s_star[r], step_max)
        keep &= dist[r, j] - margin + p2[r] < phi_star[r]
        r, j = r[keep], j[keep]
        phi_star = phi_star - tol  # ties keep the warm branch
    else:
        s_star = np.full(k.shape, np.nan)
        phi_star = np.full(k.shape, np.inf)
    if r.size:
        s0 = s_grid[j] + _parabola(dist, r, j, step_max)
        s_c, phi_c = _newton(P2[r], t, curve, s0, step_max)
        # The first best candidate of each row (stable sort), if it beats the warm start.
        order = np.lexsort((phi_c, r))
        first = order[np.r_[True, r[order][1:] != r[order][:-1]]]
        win = (phi_c[first] < phi_star[r[first]]) | np.isnan(s_star[r[first]])
        s_star = s_star.copy()
        s_star[r[first][win]] = s_c[first][win]
    return np.mod(s_star, TWO_PI)


@dataclass
class CurveFieldTerms:
    """Every intermediate of Φ (spec §1); leading axis P for many query points."""

    Phi: np.ndarray
    Phi_S: np.ndarray
    Phi_T: np.ndarray
    eta: np.ndarray | float
    G: np.ndarray | float
    H: np.ndarray | float
    N: np.ndarray
    T: np.ndarray
    D: np.ndarray
    d: np.ndarray | float
    s_star: np.ndarray | float
    witness: np.ndarray


def _unit_rows(X: np.ndarray, norm: np.ndarray, floor: float = 0.0) -> np.ndarray:
    out = np.zeros_like(X)
    np.divide(X, norm[:, None], out=out, where=(norm > floor)[:, None])
    return out


def _curve_field_one(
    p: np.ndarray, t: float, curve: Curve, params: FieldParams, reverse: bool, s_prev
) -> CurveFieldTerms:
    """Φ for one query point in floats and (n,) arrays (same maths as the vectorised path)."""
    s_star = _witness_one(p, t, curve, s_prev, None)
    c, c_s, c_ss = curve._jet1(s_star, t)
    D = p - c  # (8)
    d = math.sqrt(float(D @ D))
    N = -D / d if d > 0.0 else np.zeros_like(D)
    cs2 = float(c_s @ c_s)
    T = c_s / math.sqrt(cs2) if cs2 > 0.0 else np.zeros_like(c_s)
    if reverse:
        T = -T
    G = _TWO_OVER_PI * math.atan(params.k_G * d)
    H = math.sqrt(max(1.0 - G * G, 0.0))
    Phi_S = G * N + H * T
    if curve.static:
        Phi_T = np.zeros_like(Phi_S)
    else:
        c_t, c_st = curve._tjet1(s_star, t)
        num = float(c_t @ c_s) - float(D @ c_st)
        den = float(D @ c_ss) - cs2
        floor = cs2 / KAPPA_MAX  # condition number ‖c_s‖²/|den| at most κ_max
        if abs(den) < floor:
            den = floor if den > 0.0 else -floor
        s_dot = num / den if den != 0.0 else 0.0
        Phi_T = c_t + s_dot * c_s
    a = float(Phi_S @ Phi_T)
    b2 = float(Phi_T @ Phi_T)
    v2 = params.v_r**2
    eta = -a + math.sqrt(max(a * a + v2 - b2, 0.0)) if b2 <= v2 else 0.0
    Phi = eta * Phi_S + Phi_T
    return CurveFieldTerms(Phi, Phi_S, Phi_T, eta, G, H, N, T, D, d, s_star, c)


def curve_field(
    p,
    t: float,
    curve: Curve,
    params: FieldParams,
    *,
    reverse: bool = False,
    s_prev=None,
    terms: bool = False,
) -> np.ndarray | CurveFieldTerms:
    """The curve field Φ(p, t) = η·Φ_S + Φ_T of [19] (spec §1).

    ``p`` is (n,) or (P, n); returns Φ of the same shape, or
    :class:`CurveFieldTerms` if ``terms``. ``reverse`` flips the tangent
    (circulate toward decreasing s).
    """
    P = np.asarray(p, dtype=float)
    t = float(t)
    if P.ndim == 1:
        out = _curve_field_one(P, t, curve, params, reverse, s_prev)
        return out if terms else out.Phi
    P2 = P
    s_star = witness_parameter(P2, t, curve, s_prev=s_prev)
    c, c_s, c_ss = curve._jet(s_star, t)
    D = P2 - c  # (8)
    d = np.sqrt(np.einsum("ij,ij->i", D, D))
    N = -_unit_rows(D, d)
    cs2 = np.einsum("ij,ij->i", c_s, c_s)
    T = _unit_rows(c_s, np.sqrt(cs2))
    if reverse:
        T = -T
    G = _TWO_OVER_PI * np.arctan(params.k_G * d)
    H = np.sqrt(np.maximum(1.0 - G * G, 0.0))
    Phi_S = G[:, None] * N + H[:, None] * T
    if curve.static:
        Phi_T = np.zeros_like(Phi_S)
    else:
        c_t = curve._c_t(s_star, t)
        c_st = curve._c_st(s_star, t)
        num = np.einsum("ij,ij->i", c_t, c_s) - np.einsum("ij,ij->i", D, c_st)
        den = np.einsum("ij,ij->i", D, c_ss) - cs2
        # den = −g'(s*) < 0 at a strict minimum; it vanishes at a focal point
        # (p at the centre of curvature), where s* is not smooth: the condition
        # number ‖c_s‖²/|den| is capped at κ_max (see the module docstring).
        floor = cs2 / KAPPA_MAX
        den = np.where(np.abs(den) < floor, np.where(den > 0.0, floor, -floor), den)
        s_dot = np.zeros_like(num)
        np.divide(num, den, out=s_dot, where=den != 0.0)
        Phi_T = c_t + c_s * s_dot[:, None]
    a = np.einsum("ij,ij->i", Phi_S, Phi_T)
    b2 = np.einsum("ij,ij->i", Phi_T, Phi_T)
    v2 = params.v_r**2
    eta = np.where(b2 <= v2, -a + np.sqrt(np.maximum(a * a + v2 - b2, 0.0)), 0.0)
    Phi = eta[:, None] * Phi_S + Phi_T
    if not terms:
        return Phi
    return CurveFieldTerms(Phi, Phi_S, Phi_T, eta, G, H, N, T, D, d, s_star, c)
