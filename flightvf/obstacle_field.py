"""The obstacle (avoidance) field Ψ^h (spec §3, (17)–(25)).

Ψ^h makes the boundary of the smoothed safe set S^h = {B ≥ 0},
B = D^h − λ²/2 (13), attractive and circulates along it:

    D^{h,λ} = B·∇D^h/‖∇D^h‖                                       (17)
    T_O = M·∇D^h, M skew-symmetric (18)–(19)  ⇒ T_O ⊥ ∇D^h
    G = (2/π)·atan(k_G·‖D^{h,λ}‖), H = √(1 − G²)                   (23)
    Ψ_S = −G·D^{h,λ}/‖D^{h,λ}‖ + H·T_O/‖T_O‖                       (22)
    Ψ_T = −∇D^h/‖∇D^h‖² · ∂D^h/∂t                                 (22)
    η = −Ψ_S·Ψ_T + √((Ψ_S·Ψ_T)² + v_r² − ‖Ψ_T‖²)                  (25)
    Ψ^h = η·Ψ_S + Ψ_T                                             (24)

Ψ_T cancels the motion of the obstacles: ∇D^h·Ψ_T = −∂D^h/∂t, so with
C^h(p, v, t) = ∇D^h·v + ∂D^h/∂t (26), at B = 0 the first term of Ψ_S is
0, T_O ⊥ ∇D^h, and C^h(p, Ψ^h, t) = 0 (Lemma 3, (27)).

Degenerate cases, all finite: ∇D^h = 0 (Assumption 1 fails) gives Ψ_S = H·0
and Ψ_T = 0; T_O = 0 (odd n, ∇D^h in the kernel of M: Assumption 2 fails;
tested relative to ‖M‖·‖∇D^h‖, so the scale of a valid M never matters)
drops the circulation term, so ‖Ψ_S‖ = G < 1; ‖Ψ_T‖ > v_r (Assumption 3
fails) sets η = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flightvf.params import FieldParams
from flightvf.smooth_distance import smooth_distance

__all__ = ["obstacle_field", "obstacle_field_from_distance", "ObstacleFieldTerms"]

_TWO_OVER_PI = 2.0 / np.pi
_GRAD_FLOOR = 1e-150  # below this ‖∇D^h‖ the normal direction is undefined
_TO_REL_FLOOR = 1e-12  # ‖M̂·∇D^h‖ < 1e-12·‖M̂‖·‖∇D^h‖ counts as T_O = 0


def unit_skew(M: np.ndarray) -> tuple[np.ndarray, float]:
    """(M̂, ‖M̂‖_F) with M̂ = M / max|M_ij|: the direction T_O/‖T_O‖ without the scale of M.

    T_O/‖T_O‖ does not depend on the scale of M, and the test T_O = 0 must not
    either: for M = 1e-13·R the plain ‖T_O‖ falls below any absolute floor
    (and its square underflows for ‖M‖ ≲ 1e-154), silently dropping the circulation.
    """
    m = float(np.max(np.abs(M)))
    Mh = M * (1.0 / m) if m > 0.0 else M
    return Mh, math.sqrt(float(np.sum(Mh * Mh)))


@dataclass
class ObstacleFieldTerms:
    """Every intermediate of Ψ^h (spec §3); leading axis P for many query points."""

    Psi: np.ndarray
    Psi_S: np.ndarray
    Psi_T: np.ndarray
    eta: np.ndarray
    G: np.ndarray
    H: np.ndarray
    T_O: np.ndarray
    B: np.ndarray


def obstacle_field_from_distance(
    B: np.ndarray,
    grad_D_h: np.ndarray,
    dD_h_dt: np.ndarray,
    M: np.ndarray,
    params: FieldParams,
) -> ObstacleFieldTerms:
    """Ψ^h (24) from the barrier B (P,), ∇D^h (P, n), ∂D^h/∂t (P,) and the skew M."""
    # Directions from ∇D^h/max|∂_j D^h|: ‖∇D^h‖² overflows for points ≳ 1e154 away.
    m = np.max(np.abs(grad_D_h), axis=1)
    g = np.zeros_like(grad_D_h)
    np.divide(grad_D_h, m[:, None], out=g, where=(m > 0.0)[:, None])
    gs = np.sqrt(np.einsum("ij,ij->i", g, g))  # ∈ [1, √n] where ∇D^h ≠ 0
    gn = m * gs
    ok = gn > _GRAD_FLOOR
    n_hat = np.zeros_like(grad_D_h)
    np.divide(g, gs[:, None], out=n_hat, where=ok[:, None])
    with np.errstate(over="ignore"):
        T_O = np.einsum("ij,kj->ik", grad_D_h, M)  # rows M·∇D^h (18); einsum: no threaded BLAS
    Mh, Mh_norm = unit_skew(M)
    Th = np.einsum("ij,kj->ik", g, Mh)  # T_O up to a positive scale
    tn = np.sqrt(np.einsum("ij,ij->i", Th, Th))
    t_hat = np.zeros_like(T_O)
    circulate = ok & (tn > _TO_REL_FLOOR * Mh_norm * gs)
    np.divide(Th, tn[:, None], out=t_hat, where=circulate[:, None])
    G = _TWO_OVER_PI * np.arctan(params.k_G * np.abs(B))  # ‖D^{h,λ}‖ = |B|
    H = np.sqrt(np.maximum(1.0 - G * G, 0.0))
    # D^{h,λ}/‖D^{h,λ}‖ = sign(B)·n̂ (0 at B = 0, where G = 0 as well).
    Psi_S = -(G * np.sign(B))[:, None] * n_hat + H[:, None] * t_hat
    rate = np.zeros_like(gn)
    np.divide(dD_h_dt, gn, out=rate, where=ok)
    Psi_T = -n_hat * rate[:, None]  # −∇D^h/‖∇D^h‖²·∂D^h/∂t
    a = np.einsum("ij,ij->i", Psi_S, Psi_T)
    b2 = rate * rate
    v2 = params.v_r**2
    eta = np.where(b2 <= v2, -a + np.sqrt(np.maximum(a * a + v2 - b2, 0.0)), 0.0)
    Psi = eta[:, None] * Psi_S + Psi_T
    return ObstacleFieldTerms(Psi, Psi_S, Psi_T, eta, G, H, T_O, B)


def _obstacle_field_one(
    B: float, grad_D_h: np.ndarray, dD_h_dt: float, M: np.ndarray, params: FieldParams
) -> ObstacleFieldTerms:
    """Ψ^h for one query point in floats and (n,) arrays (same maths as the vectorised path)."""
    m = float(np.max(np.abs(grad_D_h)))
    g = grad_D_h * (1.0 / m) if m > 0.0 else grad_D_h  # ‖∇D^h‖² may overflow, ‖g‖² cannot
    gs = math.sqrt(float(g @ g))
    gn = m * gs
    with np.errstate(over="ignore"):
        T_O = M @ grad_D_h  # (18)
    G = _TWO_OVER_PI * math.atan(params.k_G * abs(B))
    H = math.sqrt(max(1.0 - G * G, 0.0))
    if gn > _GRAD_FLOOR:
        n_hat = g / gs
        Mh, Mh_norm = unit_skew(M)
        Th = Mh @ g  # T_O up to a positive scale
        tn = math.sqrt(float(Th @ Th))
        sign = (B > 0.0) - (B < 0.0)
        Psi_S = (-G * sign) * n_hat
        if tn > _TO_REL_FLOOR * Mh_norm * gs:
            Psi_S = Psi_S + (H / tn) * Th
        rate = dD_h_dt / gn
        Psi_T = -rate * n_hat
    else:
        Psi_S = np.zeros_like(grad_D_h)
        Psi_T = np.zeros_like(grad_D_h)
        rate = 0.0
    a = float(Psi_S @ Psi_T)
    b2 = rate * rate
    v2 = params.v_r**2
    eta = -a + math.sqrt(max(a * a + v2 - b2, 0.0)) if b2 <= v2 else 0.0
    return ObstacleFieldTerms(eta * Psi_S + Psi_T, Psi_S, Psi_T, eta, G, H, T_O, B)


def obstacle_field(
    p,
    points,
    velocities,
    params: FieldParams,
    *,
    terms: bool = False,
) -> np.ndarray | ObstacleFieldTerms:
    """Ψ^h(p, t) (24) for obstacle points o_i(t) moving with velocities ȯ_i(t).

    ``p`` is (n,) or (P, n); returns Ψ^h of the same shape, or
    :class:`ObstacleFieldTerms` if ``terms`` (floats and (n,) vectors for one point).
    ``velocities`` may be None (static obstacles).
    """
    P = np.asarray(p, dtype=float)
    M = params.skew(P.shape[-1])
    sd = smooth_distance(P, points, params.h, velocities)
    B = sd.D_h - 0.5 * params.lam**2  # (13)
    if P.ndim == 1:
        out = _obstacle_field_one(B, sd.grad, sd.dD_dt, M, params)
    else:
        out = obstacle_field_from_distance(B, sd.grad, sd.dD_dt, M, params)
    return out if terms else out.Psi
