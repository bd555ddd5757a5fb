"""The columns of a result row from a run's trace (kinematic and quadrotor modes alike)."""

from __future__ import annotations

import numpy as np

from flightlab.campaign.sampling import RunSample

# Θ below this counts as "avoidance active" for the Assumption 3 measurement.
ACTIVE_THETA = 1.0 - 1e-9


def build_scenario(sample: RunSample):
    """The run's scenario (flightvf.scenario), named after campaign and index."""
    from flightvf.scenario import scenario_from_dict

    return scenario_from_dict(sample.scenario, file=f"{sample.campaign}#{sample.index}")


def kinematic_metrics(scenario, result) -> dict:
    """Reduce a ``flightvf.runner.RunResult`` to the safety columns of a row."""
    return metric_columns(
        result.metrics,
        steps=len(result.t),
        max_speed=float(np.sqrt((np.asarray(result.F) ** 2).sum(axis=1)).max()),
        psi_T=psi_T_max(result.p, result.series),
        v_r=scenario.params.v_r,
    )


def metric_columns(m: dict, *, steps: int, max_speed: float, psi_T: float, v_r: float) -> dict:
    """The safety columns of a row from ``flightvf.runner.compute_metrics`` figures ``m``,
    the step count, the largest speed and :func:`psi_T_max` (Assumption 3: ‖Ψ_T^h‖ <= v_r)."""
    return {
        "min_true_distance": float(m["min_true_distance"]),
        "min_point_distance": float(m["min_sample_distance"]),
        "min_B": float(m["min_B"]),
        "time_below_lambda": float(m["time_below_lambda"]),
        "path_error": float(m["path_error_last10s"]),
        "max_dFdt": float(m["max_dFdt"]),
        "steps": int(steps),
        "max_speed": float(max_speed),
        "psi_T_max": psi_T,
        "assumption3_measured": "broken" if psi_T > v_r else "held",
    }


def psi_T_max(P: np.ndarray, series: dict) -> float:
    """max ‖Ψ_T^h‖ (22) over the steps with Θ < 1 (avoidance active); 0 if never active.

    ‖Ψ_T^h‖ = |∂D^h/∂t| / ‖∇D^h‖, and ∇D^h = p − o*^h (16) from the logged witness.
    """
    theta = np.asarray(series["Theta"], dtype=float)
    grad = np.asarray(P, dtype=float) - np.asarray(series["witness_obstacle"], dtype=float)
    gnorm = np.sqrt((grad * grad).sum(axis=1))
    ddt = np.abs(np.asarray(series["dD_h_dt"], dtype=float))
    active = (theta < ACTIVE_THETA) & np.isfinite(gnorm) & (gnorm > 0.0) & np.isfinite(ddt)
    if not active.any():
        return 0.0
    return float((ddt[active] / gnorm[active]).max())
