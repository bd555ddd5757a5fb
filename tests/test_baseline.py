"""Baseline of [20] (spec §5): the branches, the norms, the shared signature."""

import numpy as np
import pytest

from flightvf.baseline import baseline_field
from flightvf.curve_field import curve_field
from flightvf.curves import Circle, paper_2d_dynamic_curve
from flightvf.params import FieldParams
from flightvf.safe_field import FieldTerms

PARAMS = FieldParams()  # λ = 0.1, D_in = √0.11 ≈ 0.332, D_in0 = √0.21 ≈ 0.458


def test_distance_thresholds_follow_the_paper_mapping():
    assert PARAMS.B_in_distance == pytest.approx(np.sqrt(2 * 0.05 + 0.01))
    assert PARAMS.B_in0_distance == pytest.approx(np.sqrt(2 * 0.1 + 0.01))


def test_inactive_far_away_or_heading_away():
    curve = Circle(1.0)
    p = np.array([1.0, 0.0])  # on the curve, Φ = (0, 1)
    Phi = curve_field(p, 0.0, curve, PARAMS)
    far = np.array([[1.0, 0.6]])
    assert np.allclose(baseline_field(p, 0.0, curve, far, None, PARAMS), Phi)
    behind = np.array([[1.0, -0.2]])  # within D_in0 but behind: (o − p)·Φ < 0
    assert np.allclose(baseline_field(p, 0.0, curve, behind, None, PARAMS), Phi)


def test_close_branch_is_the_avoidance_field():
    curve = Circle(1.0)
    p = np.array([1.0, 0.0])
    o = np.array([[1.05, 0.2]])  # ahead, D_o < D_in
    ft = baseline_field(p, 0.0, curve, o, None, PARAMS, terms=True)
    assert isinstance(ft, FieldTerms) and ft.Theta == 0.0
    assert np.allclose(ft.F, ft.Psi)
    # D₂ = (p − o)(1 − ε/D_o): outside the ε-sphere, G₂ pulls toward it.
    D_o = np.linalg.norm(p - o[0])
    u = (p - o[0]) / D_o
    G2 = -(2 / np.pi) * np.arctan(PARAMS.k_G * (D_o - PARAMS.lam))
    assert ft.F @ u == pytest.approx(PARAMS.v_r * G2)
    assert np.linalg.norm(ft.F) == pytest.approx(PARAMS.v_r)
    # Inside the ε-sphere it pushes out.
    inside = baseline_field(p, 0.0, curve, np.array([[1.0, 0.05]]), None, PARAMS)
    assert inside[1] < 0


def test_head_on_is_the_known_null_tangent_degeneracy():
    # Φ ∥ (o − p): T₂ = 0, so Φ_o = v_r·G₂·u only (finite, shorter than v_r).
    curve = Circle(1.0)
    p = np.array([1.0, 0.0])
    F = baseline_field(p, 0.0, curve, np.array([[1.0, 0.2]]), None, PARAMS)
    G2 = (2 / np.pi) * np.arctan(PARAMS.k_G * (0.2 - PARAMS.lam))
    assert np.all(np.isfinite(F)) and np.allclose(F, [0.0, PARAMS.v_r * G2])


def test_blend_branch_has_norm_v_r_and_is_between():
    curve = Circle(1.0)
    p = np.array([1.0, 0.0])
    o = np.array([[1.05, 0.4]])  # D_in < D_o < D_in0, ahead
    ft = baseline_field(p, 0.0, curve, o, None, PARAMS, terms=True)
    D_o = np.linalg.norm(p - o[0])
    assert PARAMS.B_in_distance < D_o < PARAMS.B_in0_distance
    theta = (D_o - PARAMS.B_in_distance) / (PARAMS.B_in0_distance - PARAMS.B_in_distance)
    assert ft.Theta == pytest.approx(theta)
    assert np.linalg.norm(ft.F) == pytest.approx(PARAMS.v_r)
    mix = theta * ft.Phi + (1 - theta) * ft.Psi
    assert np.allclose(ft.F, PARAMS.v_r * mix / np.linalg.norm(mix))


def test_ignores_obstacle_velocity():
    curve = paper_2d_dynamic_curve()
    p = np.array([1.0, 0.3])
    o = np.array([[1.0, 0.5], [1.2, 0.5]])
    a = baseline_field(p, 2.0, curve, o, np.zeros((2, 2)), PARAMS)
    b = baseline_field(p, 2.0, curve, o, np.full((2, 2), 5.0), PARAMS)
    assert np.allclose(a, b)


def test_vectorised_and_degenerate_points():
    curve = Circle(1.0)
    o = np.array([[1.0, 0.2], [0.9, 0.25]])
    X = np.array([[1.0, 0.0], [1.0, 0.2], [1.0, 0.1], [0.95, 0.225], [0.0, 0.0]])
    F = baseline_field(X, 0.0, curve, o, None, PARAMS)
    assert F.shape == (5, 2) and np.all(np.isfinite(F))
    for x, f in zip(X, F):
        assert np.allclose(baseline_field(x, 0.0, curve, o, None, PARAMS), f)
    assert np.all(np.linalg.norm(F, axis=1) <= PARAMS.v_r + 1e-12)


def test_no_obstacles():
    curve = Circle(1.0)
    p = np.array([0.3, 0.2])
    F = baseline_field(p, 0.0, curve, np.zeros((0, 2)), None, PARAMS)
    assert np.allclose(F, curve_field(p, 0.0, curve, PARAMS))
