"""One per-step record of a flight (kinematic or flown) and the safety figures from it.

Every runner — the kinematic RK4 (``flightvf.runner``), the campaign modes and the
in-process quadrotor (``flightlab``) — appends its steps to a :class:`Trace` and
reads its figures from :func:`compute_metrics`, so a figure means the same thing
whichever way the run was flown.
"""

from __future__ import annotations

import math

import numpy as np

from flightvf.field_terms import FieldTerms

__all__ = ["Trace", "compute_metrics", "SCALARS", "VECTORS"]

SCALARS = (
    "B",
    "Theta",
    "Theta1",
    "Theta2",
    "D_h",
    "D_O",
    "dD_h_dt",
    "C_phi",
    "curve_distance",
    "s_star",
)
VECTORS = ("Phi", "Psi", "witness_obstacle", "witness_curve")


class Trace:
    """Steps appended one by one: time, position, field, true distance and the field terms.

    ``extra`` columns (e.g. the vehicle's velocity, the safety margin in force) are
    appended by name with :meth:`add`.
    """

    def __init__(self) -> None:
        self.t: list[float] = []
        self.p: list[np.ndarray] = []
        self.F: list[np.ndarray] = []
        self.true_distance: list[float] = []
        self._scalars: dict[str, list[float]] = {k: [] for k in SCALARS}
        self._vectors: dict[str, list] = {k: [] for k in VECTORS}
        self._extra: dict[str, list] = {}

    def __len__(self) -> int:
        return len(self.t)

    def append(
        self, t: float, p: np.ndarray, F: np.ndarray, true_distance: float, ft: FieldTerms | None
    ) -> None:
        self.t.append(float(t))
        self.p.append(np.array(p, dtype=float))
        self.F.append(np.array(F, dtype=float))
        self.true_distance.append(float(true_distance))
        n = len(self.p[-1])
        for name, col in self._scalars.items():
            v = getattr(ft, name, None) if ft is not None else None
            col.append(math.nan if v is None else float(np.asarray(v)))
        for name, col in self._vectors.items():
            v = getattr(ft, name, None) if ft is not None else None
            col.append(np.full(n, np.nan) if v is None else np.asarray(v, dtype=float))

    def add(self, name: str, value) -> None:
        """An extra column value for the step just appended."""
        self._extra.setdefault(name, []).append(value)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """(t (K,), P (K, n), F (K, n), series) with every scalar, vector and extra column."""
        t = np.asarray(self.t, dtype=float)
        P = np.asarray(self.p, dtype=float)
        F = np.asarray(self.F, dtype=float)
        series: dict[str, np.ndarray] = {k: np.asarray(v, float) for k, v in self._scalars.items()}
        for k, v in self._vectors.items():
            series[k] = np.asarray(v, dtype=float)
        for k, v in self._extra.items():
            series[k] = np.asarray(v)
        series["true_distance"] = np.asarray(self.true_distance, dtype=float)
        return t, P, F, series

    def metrics(self, lam: float, last: float = 10.0) -> dict:
        t, P, F, s = self.arrays()
        return compute_metrics(
            t, P, F, s["true_distance"], s["B"], s["curve_distance"], lam, D_O=s["D_O"], last=last
        )


def compute_metrics(
    t: np.ndarray,
    P: np.ndarray,
    F: np.ndarray,
    true_distance: np.ndarray,
    B: np.ndarray,
    curve_distance: np.ndarray,
    lam: float,
    D_O: np.ndarray | None = None,
    last: float = 10.0,
) -> dict[str, float]:
    """The run's figures from its time series.

    min true distance (and when), min distance to the sampled points (√(2 min D_O)),
    min B, time below λ, max ‖ΔF‖/Δt (and when), mean and max path error over the
    last ``last`` seconds, and the number of entries into the obstacles (collisions).
    """
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    d = np.asarray(true_distance, dtype=float)
    inside = d < 0.0
    entries = int(inside[0]) + int(np.sum(inside[1:] & ~inside[:-1])) if len(d) else 0
    below = d[:-1] < lam if len(d) > 1 else np.zeros(0, dtype=bool)
    dFdt = np.linalg.norm(np.diff(F, axis=0), axis=1) / dt if dt > 0 else np.zeros(0)
    tail = t >= t[-1] - last - 1e-9 if len(t) else np.zeros(0, dtype=bool)
    err = np.asarray(curve_distance)[tail]
    err = err[np.isfinite(err)]
    finite_B = np.asarray(B)[np.isfinite(B)]
    k_min = int(np.argmin(d)) if len(d) else 0
    D_O = np.asarray(D_O if D_O is not None else [], dtype=float)
    D_O = D_O[np.isfinite(D_O)]
    return {
        "min_true_distance": float(np.min(d)) if len(d) else math.inf,
        "min_true_distance_t": float(t[k_min]) if len(d) else math.nan,
        "min_sample_distance": float(np.sqrt(2.0 * np.min(D_O))) if D_O.size else math.inf,
        "min_B": float(np.min(finite_B)) if finite_B.size else math.inf,
        "time_below_lambda": float(np.sum(below) * dt),
        "max_dFdt": float(np.max(dFdt)) if dFdt.size else 0.0,
        "max_dFdt_t": float(t[int(np.argmax(dFdt))]) if dFdt.size else math.nan,
        "path_error_last10s": float(np.mean(err)) if err.size else math.nan,
        "path_error_last10s_max": float(np.max(err)) if err.size else math.nan,
        "collisions": entries,
        "final_position": [float(x) for x in P[-1]] if len(P) else [],
    }
