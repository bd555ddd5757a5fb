"""The safe vector field F (spec §4, (26)–(32)): follow the curve, never leave S^h.

F blends the curve field Φ (spec §1) and the obstacle field Ψ^h (spec §3):

    C^h(p, v, t) = ∇D^h·v + ∂D^h/∂t   (= Ḃ when ṗ = v)            (26)
    Θ1 = sat_[0,1]((B − B_in)/(B_in0 − B_in))                      (29)
    Θ2 = sat_[0,1](k_B·C^h(p, Φ, t))                               (30)
    Θ  = sat_[0,1](Θ1 + Θ2)                                        (31)
    F  = Θ·Φ + (1 − Θ)·Ψ^h                                         (32)

Θ1 = 1 far from the obstacles (B ≥ B_in0): pure path following. Θ2 > 0
when following Φ would increase B anyway: then Φ is kept even near the
obstacle. Otherwise the field turns into Ψ^h, which keeps B ≥ 0.

Theorem 1: at B = 0, Θ1 = 0 and C^h(p, Ψ^h, t) = 0 (Lemma 3), so
Ḃ = Θ·C^h(p, Φ, t), which is ≥ 0 because Θ = Θ2 > 0 only where C^h(p, Φ, t)
> 0 — written out, Ḃ = k_B·(∇D^h·Φ − ∇D^h·Ψ^h)² ≥ 0 (37) in the unsaturated
range. S^h(t), hence S(t) (Lemma 2), is forward invariant.

With no obstacle points (N = 0) F = Φ and B = +inf.
"""

from __future__ import annotations

import math

import numpy as np

from flightvf import field_kernel
from flightvf.baseline import baseline_field
from flightvf.curve_field import _curve_field_one, curve_field
from flightvf.curves import Curve
from flightvf.field_terms import FieldTerms, curve_terms, field_terms_squeeze
from flightvf.obstacle_field import _obstacle_field_one, obstacle_field_from_distance
from flightvf.params import FieldParams
from flightvf.smooth_distance import _single as _smooth_distance_one
from flightvf.smooth_distance import prepare_inputs, smooth_distance

__all__ = [
    "FieldTerms",
    "safe_field",
    "blend_weights",
    "safe_blend_one",
    "terms_from_kernel",
    "METHODS",
    "field_terms_squeeze",
]


def blend_weights(B, C_phi, params: FieldParams):
    """Θ1 (29), Θ2 (30) and Θ = sat(Θ1 + Θ2) (31), the one place they are written.

    ``B`` and ``C_phi`` = C^h(p, Φ, t) (26) are floats (the control loop: plain
    ``min``/``max``, no numpy call overhead) or arrays of one shape.
    """
    x1 = (B - params.B_in) / (params.B_in0 - params.B_in)
    x2 = params.k_B * C_phi
    if isinstance(B, float) and isinstance(C_phi, float):
        Theta1 = min(max(x1, 0.0), 1.0)
        Theta2 = min(max(x2, 0.0), 1.0)
        return Theta1, Theta2, min(Theta1 + Theta2, 1.0)
    Theta1 = np.clip(x1, 0.0, 1.0)
    Theta2 = np.clip(x2, 0.0, 1.0)
    return Theta1, Theta2, np.clip(Theta1 + Theta2, 0.0, 1.0)


def safe_blend_one(Phi: np.ndarray, D_h: float, grad: np.ndarray, dD_dt: float, M, params):
    """(13), (26)–(32) for one point: the nominal field ``Phi`` made safe.

    Returns (F, B, C_phi, Θ1, Θ2, Θ, Ψ terms or None when Θ = 1). Theorem 1 uses
    nothing of Φ but that Θ2 > 0 only where C^h(p, Φ, t) > 0, so any bounded
    nominal field (the curve field, "stay here", "go down") keeps B >= 0
    forward invariant for ṗ = F.
    """
    B = D_h - 0.5 * params.lam**2  # (13)
    C_phi = float(grad @ Phi) + dD_dt  # (26)
    Theta1, Theta2, Theta = blend_weights(B, C_phi, params)
    if Theta >= 1.0:
        return Phi.copy(), B, C_phi, Theta1, Theta2, Theta, None
    of = _obstacle_field_one(B, grad, dD_dt, M, params)
    F = Theta * Phi + (1.0 - Theta) * of.Psi  # (32)
    return F, B, C_phi, Theta1, Theta2, Theta, of


def _safe_field_one(p, t, curve, O, V, M, params, reverse, s_prev, terms, compiled=False):
    """F for one query point (the control loop): floats and (n,) arrays throughout.

    ``compiled``: D^h from the compiled kernel (curves the kernel does not know);
    otherwise the numpy reference.
    """
    cf = _curve_field_one(p, t, curve, params, reverse, s_prev)
    Phi = cf.Phi
    sd_one = field_kernel.smooth_distance_one if compiled else _smooth_distance_one
    D_h, grad, dD_dt, D_O, _ = sd_one(p, O, V, params.h)
    F, B, C_phi, Theta1, Theta2, Theta, of = safe_blend_one(Phi, D_h, grad, dD_dt, M, params)
    if not terms:
        return F
    if of is None:  # Θ = 1: Ψ^h is not needed for F, but the terms report it
        of = _obstacle_field_one(B, grad, dD_dt, M, params)
    return FieldTerms(
        **curve_terms(cf),
        F=F,
        Psi=of.Psi,
        Theta1=Theta1,
        Theta2=Theta2,
        Theta=Theta,
        B=B,
        D_h=D_h,
        grad_D_h=grad,
        dD_h_dt=dD_dt,
        witness_obstacle=p - grad,
        C_phi=C_phi,
        Psi_S=of.Psi_S,
        Psi_T=of.Psi_T,
        eta_Psi=of.eta,
        D_O=D_O,
        method="safe",
    )


def _compiled_one(p, t, curve, points, velocities, params, reverse, s_prev, terms):
    """F for one point through `flightvf.field_kernel`, or None if the call is not its case.

    The kernel's case: p a finite C-contiguous float (n,) array, points (N ≥ 1, n) and
    velocities (None or the same shape) float arrays, a curve of dimension n. The
    finiteness of points and velocities is checked inside the kernel's pass over them.
    Anything else (lists, grids, N = 0, bad shapes) goes the general way, which
    validates and raises as before.
    """
    if not (
        field_kernel.AVAILABLE
        and type(p) is np.ndarray
        and p.ndim == 1
        and p.dtype == np.float64
        and p.flags.c_contiguous
        and type(points) is np.ndarray
        and points.dtype == np.float64
        and points.ndim == 2
        and points.shape[0] > 0
        and points.shape[1] == p.shape[0] == curve.n
        and (
            velocities is None
            or (
                type(velocities) is np.ndarray
                and velocities.dtype == np.float64
                and velocities.shape == points.shape
            )
        )
        and all(map(math.isfinite, p.tolist()))
    ):
        return None
    try:
        t = float(t)
    except TypeError:
        return None
    if not math.isfinite(t):
        return None
    n = p.shape[0]
    M = field_kernel.skew_matrix(params, n)
    data = field_kernel.curve_kernel_data(curve)
    if data is None:
        return _safe_field_one(
            p, t, curve, points, velocities, M, params, reverse, s_prev, terms, compiled=True
        )
    sc, vec = field_kernel.safe_field_one(
        p, t, data, points, velocities, M, params, reverse, s_prev
    )
    if not terms:
        return vec[0]
    return terms_from_kernel(p, sc, vec)


def terms_from_kernel(p: np.ndarray | None, sc: np.ndarray, vec: np.ndarray) -> FieldTerms:
    """The :class:`FieldTerms` of one point from the compiled kernel's scalars and vectors
    (`flightvf.field_kernel.safe_field_one`); the vectors are views of ``vec``.

    The witness obstacle point is o*^h = p − ∇D^h; a kernel that computed it already
    (`flightvf.tick_kernel.tick_pass`) hands it as a tenth row, and ``p`` may be None."""
    # Rows and slots in the order of field_kernel.VECTORS and field_kernel.SCALARS.
    F, Phi, Psi, grad, c, Phi_S, Phi_T, Psi_S, Psi_T = vec[:9]
    witness = vec[9] if len(vec) > 9 else p - grad
    Theta1, Theta2, Theta, B, D_h, dD_dt, s_star, d, C_phi, eta_Phi, eta_Psi, D_O = sc.tolist()
    return FieldTerms(
        F=F,
        Phi=Phi,
        Psi=Psi,
        Theta1=Theta1,
        Theta2=Theta2,
        Theta=Theta,
        B=B,
        D_h=D_h,
        grad_D_h=grad,
        dD_h_dt=dD_dt,
        witness_obstacle=witness,
        witness_curve=c,
        s_star=s_star,
        curve_distance=d,
        C_phi=C_phi,
        Phi_S=Phi_S,
        Phi_T=Phi_T,
        Psi_S=Psi_S,
        Psi_T=Psi_T,
        eta_Phi=eta_Phi,
        eta_Psi=eta_Psi,
        D_O=D_O,
        method="safe",
    )


def safe_field(
    p,
    t: float,
    curve: Curve,
    points,
    velocities,
    params: FieldParams,
    *,
    reverse: bool = False,
    s_prev=None,
    terms: bool = False,
) -> np.ndarray | FieldTerms:
    """The safe field F(p, t) (32) for the curve c(s, t) and obstacle points o_i(t).

    Parameters
    ----------
    p : (n,) or (P, n)
        One query point (the control loop) or many (grids); F has the same shape.
    t : float
        Time.
    curve : Curve
        The closed curve to follow (its dimension must equal n).
    points, velocities : (N, n)
        Obstacle sample points o_i(t) and velocities ȯ_i(t) (velocities may be None).
    params : FieldParams
        Gains; ``params.skew(n)`` supplies M.
    reverse : bool
        Circulate along decreasing s.
    s_prev : float or (P,), optional
        Previous witness parameter (warm start, always globally checked).
    terms : bool
        Return :class:`FieldTerms` with every intermediate instead of F.

    One query point goes through the compiled kernel (`flightvf.field_kernel`) when
    numba is available; grids, and the reference, through numpy.
    """
    out = _compiled_one(p, t, curve, points, velocities, params, reverse, s_prev, terms)
    if out is not None:
        return out
    return safe_field_reference(
        p, t, curve, points, velocities, params, reverse=reverse, s_prev=s_prev, terms=terms
    )


def safe_field_reference(
    p,
    t: float,
    curve: Curve,
    points,
    velocities,
    params: FieldParams,
    *,
    reverse: bool = False,
    s_prev=None,
    terms: bool = False,
) -> np.ndarray | FieldTerms:
    """:func:`safe_field` computed by the numpy code only (the readable reference)."""
    single, P2, O, V = prepare_inputs(p, t, points, velocities, curve)
    n = P2.shape[1]
    M = params.skew(n)
    if single and O.shape[0] > 0:
        return _safe_field_one(P2[0], float(t), curve, O, V, M, params, reverse, s_prev, terms)
    cf = curve_field(P2, t, curve, params, reverse=reverse, s_prev=s_prev, terms=True)
    Phi = cf.Phi
    if O.shape[0] == 0:
        inf = np.full(P2.shape[0], np.inf)
        zeros = np.zeros(P2.shape[0])
        ones = np.ones(P2.shape[0])
        if not terms:
            return Phi[0] if single else Phi
        ft = FieldTerms(
            **curve_terms(cf),
            F=Phi,
            Psi=np.zeros_like(Phi),
            Theta1=ones,
            Theta2=zeros,
            Theta=ones,
            B=inf,
            D_h=inf,
            grad_D_h=np.zeros_like(Phi),
            dD_h_dt=zeros,
            witness_obstacle=np.full_like(Phi, np.inf),
            C_phi=zeros,
            D_O=inf,
            method="safe",
        )
        return field_terms_squeeze(ft) if single else ft
    sd = smooth_distance(P2, O, params.h, V)
    B = sd.D_h - 0.5 * params.lam**2  # (13)
    C_phi = np.einsum("ij,ij->i", sd.grad, Phi) + sd.dD_dt  # (26)
    Theta1, Theta2, Theta = blend_weights(B, C_phi, params)  # (29)–(31)
    of = obstacle_field_from_distance(B, sd.grad, sd.dD_dt, M, params)
    F = Theta[:, None] * Phi + (1.0 - Theta)[:, None] * of.Psi  # (32)
    if not terms:
        return F[0] if single else F
    ft = FieldTerms(
        **curve_terms(cf),
        F=F,
        Psi=of.Psi,
        Theta1=Theta1,
        Theta2=Theta2,
        Theta=Theta,
        B=B,
        D_h=sd.D_h,
        grad_D_h=sd.grad,
        dD_h_dt=sd.dD_dt,
        witness_obstacle=sd.witness,
        C_phi=C_phi,
        Psi_S=of.Psi_S,
        Psi_T=of.Psi_T,
        eta_Psi=of.eta,
        D_O=sd.D_O,
        method="safe",
    )
    return field_terms_squeeze(ft) if single else ft


METHODS = {"safe": safe_field, "baseline": baseline_field}
