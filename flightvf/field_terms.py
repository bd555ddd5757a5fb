"""The intermediates of a field evaluation, shared by every method (safe, baseline)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["FieldTerms", "field_terms_squeeze", "curve_terms"]


@dataclass(kw_only=True)
class FieldTerms:
    """F and every intermediate, for logging and plots; built by keyword only.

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


def curve_terms(cf) -> dict:
    """The curve field's share of :class:`FieldTerms`, from its CurveFieldTerms ``cf``
    (Φ and its parts, the witness c(s*) and s*, the distance to the curve)."""
    return {
        "Phi": cf.Phi,
        "witness_curve": cf.witness,
        "s_star": cf.s_star,
        "curve_distance": cf.d,
        "Phi_S": cf.Phi_S,
        "Phi_T": cf.Phi_T,
        "eta_Phi": cf.eta,
    }


def field_terms_squeeze(ft: FieldTerms) -> FieldTerms:
    """The single-point view of P = 1 terms: floats and (n,) vectors."""
    for name, value in list(ft.__dict__.items()):
        if isinstance(value, np.ndarray):
            v = value[0]
            setattr(ft, name, float(v) if v.ndim == 0 else v)
    return ft
