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

from dataclasses import dataclass, field

import numpy as np

from flightvf.baseline import baseline_field
from flightvf.curve_field import _curve_field_one, curve_field
from flightvf.curves import Curve
from flightvf.obstacle_field import _obstacle_field_one, obstacle_field_from_distance
from flightvf.params import FieldParams
from flightvf.smooth_distance import _single as _smooth_distance_one
from flightvf.smooth_distance import prepare_inputs, smooth_distance

__all__ = ["FieldTerms", "safe_field", "METHODS", "field_terms_squeeze"]


@dataclass
class FieldTerms:
    """F and every intermediate, for logging and plots.

    For one query point scalars are floats and vectors (n,); for P points
    they carry a leading axis P.
    """

    F: np.ndarray
    Phi: np.ndarray
    Psi: np.ndarray
    Theta1: np.ndarray | float
    Theta2: np.ndarray | float
    Theta: np.ndarray | float
    B: np.ndarray | float
    D_h: np.ndarray | float
    grad_D_h: np.ndarray
    dD_h_dt: np.ndarray | float
    witness_obstacle: np.ndarray
    witness_curve: np.ndarray
    s_star: np.ndarray | float
    curve_distance: np.ndarray | float
    C_phi: np.ndarray | float
    Phi_S: np.ndarray | None = None
    Phi_T: np.ndarray | None = None
    Psi_S: np.ndarray | None = None
    Psi_T: np.ndarray | None = None
    eta_Phi: np.ndarray | float | None = None
    eta_Psi: np.ndarray | float | None = None
    D_O: np.ndarray | float | None = None
    method: str = field(default="safe")


def field_terms_squeeze(ft: FieldTerms) -> FieldTerms:
    """The single-point view of P = 1 terms: floats and (n,) vectors."""
    for name, value in list(ft.__dict__.items()):
        if isinstance(value, np.ndarray):
            v = value[0]
            setattr(ft, name, float(v) if v.ndim == 0 else v)
    return ft


def _sat(x: np.ndarray) -> np.ndarray:
    return np.clip(x, 0.0, 1.0)


def _safe_field_one(p, t, curve, O, V, M, params, reverse, s_prev, terms):
    """F for one query point (the control loop): floats and (n,) arrays throughout."""
    cf = _curve_field_one(p, t, curve, params, reverse, s_prev)
    Phi = cf.Phi
    D_h, grad, dD_dt, D_O, _ = _smooth_distance_one(p, O, V, params.h)
    B = D_h - 0.5 * params.lam**2  # (13)
    C_phi = float(grad @ Phi) + dD_dt  # (26)
    Theta1 = min(max((B - params.B_in) / (params.B_in0 - params.B_in), 0.0), 1.0)  # (29)
    Theta2 = min(max(params.k_B * C_phi, 0.0), 1.0)  # (30)
    Theta = min(Theta1 + Theta2, 1.0)  # (31)
    if Theta >= 1.0 and not terms:
        return Phi.copy()
    of = _obstacle_field_one(B, grad, dD_dt, M, params)
    F = Theta * Phi + (1.0 - Theta) * of.Psi  # (32)
    if not terms:
        return F
    return FieldTerms(
        F, Phi, of.Psi, Theta1, Theta2, Theta, B, D_h, grad, dD_dt, p - grad, cf.witness,
        cf.s_star, cf.d, C_phi, cf.Phi_S, cf.Phi_T, of.Psi_S, of.Psi_T, cf.eta, of.eta, D_O,
        "safe",
    )  # fmt: skip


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
    """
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
            Phi,
            Phi,
            np.zeros_like(Phi),
            ones,
            zeros,
            ones,
            inf,
            inf,
            np.zeros_like(Phi),
            zeros,
            np.full_like(Phi, np.inf),
            cf.witness,
            cf.s_star,
            cf.d,
            zeros,
            cf.Phi_S,
            cf.Phi_T,
            None,
            None,
            cf.eta,
            None,
            inf,
        )
        return field_terms_squeeze(ft) if single else ft
    sd = smooth_distance(P2, O, params.h, V)
    B = sd.D_h - 0.5 * params.lam**2  # (13)
    C_phi = np.einsum("ij,ij->i", sd.grad, Phi) + sd.dD_dt  # (26)
    Theta1 = _sat((B - params.B_in) / (params.B_in0 - params.B_in))  # (29)
    Theta2 = _sat(params.k_B * C_phi)  # (30)
    Theta = _sat(Theta1 + Theta2)  # (31)
    of = obstacle_field_from_distance(B, sd.grad, sd.dD_dt, M, params)
    F = Theta[:, None] * Phi + (1.0 - Theta)[:, None] * of.Psi  # (32)
    if not terms:
        return F[0] if single else F
    ft = FieldTerms(
        F, Phi, of.Psi, Theta1, Theta2, Theta, B, sd.D_h, sd.grad, sd.dD_dt, sd.witness,
        cf.witness, cf.s_star, cf.d, C_phi, cf.Phi_S, cf.Phi_T, of.Psi_S, of.Psi_T, cf.eta,
        of.eta, sd.D_O, "safe",
    )  # fmt: skip
    return field_terms_squeeze(ft) if single else ft


METHODS = {"safe": safe_field, "baseline": baseline_field}
