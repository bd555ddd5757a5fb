"""Baseline of reference [20]: avoidance of the Euclidean closest point (spec §5).

For comparison only. With o the nearest obstacle point, D_o = ‖p − o‖,
ε = λ and the distance thresholds D_in = √(2·B_in + λ²),
D_in0 = √(2·B_in0 + λ²) (B = ½D_o² − λ²/2 mapped to distances):

* inactive (F = Φ) unless D_o < D_in0 and (o − p)·Φ > 0 (heading toward o);
* D₂ = (p − o)(1 − ε/D_o), u = D₂/‖D₂‖, G₂ = −(2/π)·atan(k_G·‖D₂‖),
  H₂ = √(1 − G₂²), V = Φ/v_r, T₂ = unit(V − (V·u)·u),
  Φ_o = v_r·(G₂·u + H₂·T₂): converge to the sphere ‖p − o‖ = ε while
  sliding along it in the direction the curve field wanted;
* D_o < D_in: F = Φ_o; otherwise θ = (D_o − D_in)/(D_in0 − D_in) and
  F = v_r·unit(θ·Φ + (1 − θ)·Φ_o).

It ignores the obstacle velocity and switches between branches (on/off,
nearest point jumping between faces), which is what the paper's comparison
shows: λ is slightly violated in the dynamic cases and ‖dF/dt‖ spikes.

The returned :class:`~flightvf.safe_field.FieldTerms` use Theta for the
blend weight of Φ (1 inactive, θ blending, 0 pure Φ_o), Psi for Φ_o, and
report B, D^h, ∇D^h, C^h from the *smooth* distance with the same h so that
the two methods' logs are comparable; witness_obstacle is the Euclidean
nearest point.
"""

from __future__ import annotations

import math

import numpy as np

from flightvf.curve_field import _curve_field_one, curve_field
from flightvf.curves import Curve
from flightvf.field_terms import FieldTerms, curve_terms, field_terms_squeeze
from flightvf.params import FieldParams
from flightvf.smooth_distance import euclidean_distance, prepare_inputs, smooth_distance

__all__ = ["baseline_field"]

_TWO_OVER_PI = 2.0 / np.pi


def _unit(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    norm = np.sqrt(np.einsum("ij,ij->i", X, X))
    out = np.zeros_like(X)
    np.divide(X, norm[:, None], out=out, where=(norm > 1e-300)[:, None])
    return out, norm


def _unit1(x: np.ndarray) -> tuple[np.ndarray, float]:
    norm = math.sqrt(float(x @ x))
    return (x / norm if norm > 1e-300 else np.zeros_like(x)), norm


def _baseline_one(p, t, curve, O, V, params, reverse, s_prev, terms):
    """The baseline for one query point (floats and (n,) arrays), N ≥ 1."""
    cf = _curve_field_one(p, t, curve, params, reverse, s_prev)
    Phi = cf.Phi
    v_r = params.v_r
    eu = euclidean_distance(p, O)
    D_o, o = eu.distance, eu.witness
    D_in, D_in0 = params.B_in_distance, params.B_in0_distance
    active = D_o < D_in0 and float((o - p) @ Phi) > 0.0
    theta = 1.0
    F = Phi
    Phi_o = None
    if active or terms:
        n_hat, _ = _unit1(p - o)
        gap = D_o - params.lam  # D₂ = n̂·(D_o − ε), ‖D₂‖ = |D_o − ε|
        u = n_hat * ((gap > 0.0) - (gap < 0.0))
        G2 = -_TWO_OVER_PI * math.atan(params.k_G * abs(gap))
        H2 = math.sqrt(max(1.0 - G2 * G2, 0.0))
        V_hat = Phi / v_r
        T2, _ = _unit1(V_hat - float(V_hat @ n_hat) * n_hat)
        Phi_o = v_r * (G2 * u + H2 * T2)
    if active:
        if D_o < D_in:
            theta, F = 0.0, Phi_o
        else:
            theta = min(max((D_o - D_in) / (D_in0 - D_in), 0.0), 1.0)
            blend, norm = _unit1(theta * Phi + (1.0 - theta) * Phi_o)
            F = v_r * blend if norm > 1e-300 else Phi_o
    F = F.copy()
    if not terms:
        return F
    sd = smooth_distance(p, O, params.h, V)
    B = sd.D_h - 0.5 * params.lam**2
    C_phi = float(sd.grad @ Phi) + sd.dD_dt
    return FieldTerms(
        **curve_terms(cf),
        F=F,
        Psi=Phi_o,
        Theta1=theta,
        Theta2=0.0,
        Theta=theta,
        B=B,
        D_h=sd.D_h,
        grad_D_h=sd.grad,
        dD_h_dt=sd.dD_dt,
        witness_obstacle=o,
        C_phi=C_phi,
        D_O=sd.D_O,
        method="baseline",
    )


def baseline_field(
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
):
    """The baseline field of [20] (spec §5), same signature as :func:`safe_field`.

    ``velocities`` is accepted for interface compatibility and only used for
    the logged ∂D^h/∂t; the baseline itself ignores obstacle motion.
    """
    single, P2, O, V = prepare_inputs(p, t, points, velocities, curve)
    P = P2[0] if single else P2
    if single and O.shape[0] > 0:
        return _baseline_one(P, float(t), curve, O, V, params, reverse, s_prev, terms)
    cf = curve_field(P2, t, curve, params, reverse=reverse, s_prev=s_prev, terms=True)
    Phi = cf.Phi
    v_r = params.v_r
    if O.shape[0] == 0:
        F = Phi.copy()
        Phi_o = np.zeros_like(Phi)
        theta = np.ones(P2.shape[0])
    else:
        eu = euclidean_distance(P2, O)
        D_o, o = eu.distance, eu.witness
        eps = params.lam
        D_in, D_in0 = params.B_in_distance, params.B_in0_distance
        n_hat, _ = _unit(P2 - o)
        heading_in = np.einsum("ij,ij->i", o - P2, Phi) > 0.0
        active = (D_o < D_in0) & heading_in
        gap = D_o - eps  # D₂ = n̂·(D_o − ε), ‖D₂‖ = |D_o − ε|
        u = n_hat * np.sign(gap)[:, None]
        G2 = -_TWO_OVER_PI * np.arctan(params.k_G * np.abs(gap))
        H2 = np.sqrt(np.maximum(1.0 - G2 * G2, 0.0))
        V_hat = Phi / v_r
        T2, _ = _unit(V_hat - np.einsum("ij,ij->i", V_hat, n_hat)[:, None] * n_hat)
        Phi_o = v_r * (G2[:, None] * u + H2[:, None] * T2)
        theta = np.clip((D_o - D_in) / (D_in0 - D_in), 0.0, 1.0)
        blend, blend_norm = _unit(theta[:, None] * Phi + (1.0 - theta)[:, None] * Phi_o)
        blended = np.where((blend_norm > 1e-300)[:, None], v_r * blend, Phi_o)
        theta = np.where(active, theta, 1.0)
        F = np.where(active[:, None], np.where((D_o < D_in)[:, None], Phi_o, blended), Phi)
    if not terms:
        return F[0] if single else F

    P_count = P2.shape[0]
    if O.shape[0] == 0:
        inf = np.full(P_count, np.inf)
        zeros = np.zeros(P_count)
        sd_D_h, sd_grad, sd_dt, sd_DO = inf, np.zeros_like(Phi), zeros, inf
        witness_o = np.full_like(Phi, np.inf)
    else:
        sd = smooth_distance(P2, O, params.h, V)
        sd_D_h, sd_grad, sd_dt, sd_DO = sd.D_h, sd.grad, sd.dD_dt, sd.D_O
        witness_o = o
    B = sd_D_h - 0.5 * params.lam**2
    C_phi = np.einsum("ij,ij->i", sd_grad, Phi) + sd_dt
    ft = FieldTerms(
        **curve_terms(cf),
        F=F,
        Psi=Phi_o,
        Theta1=theta.copy(),
        Theta2=np.zeros(P_count),
        Theta=theta,
        B=B,
        D_h=sd_D_h,
        grad_D_h=sd_grad,
        dD_h_dt=sd_dt,
        witness_obstacle=witness_o,
        C_phi=C_phi,
        D_O=sd_DO,
        method="baseline",
    )
    return field_terms_squeeze(ft) if single else ft
