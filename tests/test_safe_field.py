"""The combined field F (spec §4): test vectors, shapes, Theorem 1."""

import numpy as np
import pytest

from flightvf.curves import Circle, paper_2d_dynamic_curve, paper_3d_dynamic_curve
from flightvf.params import FieldParams
from flightvf.safe_field import METHODS, FieldTerms, safe_field

M21 = [[0, -1, 0], [1, 0, 0], [0, 0, 0]]


def test_spec_test_vectors_far_from_obstacles():
    curve = Circle(2.0, (0.0, 0.0, 0.0))
    params = FieldParams(v_r=0.5, k_G=5.0, M=M21)
    far = np.array([[100.0, 100.0, 100.0]])
    for method in METHODS.values():
        F = method(np.array([3.0, 0.0, 0.0]), 0.0, curve, far, np.zeros((1, 3)), params)
        assert np.allclose(F, [-0.43717, 0.24266, 0.0], atol=5e-6)
        F = method(np.array([0.0, 2.0, 0.0]), 0.0, curve, far, np.zeros((1, 3)), params)
        assert np.allclose(F, [-0.5, 0.0, 0.0], atol=5e-6)


@pytest.mark.parametrize("name", ["safe", "baseline"])
def test_vectorised_equals_single(name):
    method = METHODS[name]
    curve = paper_3d_dynamic_curve()
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(300, 3)) * 0.2 + [1.0, 0.0, 1.0]
    vel = rng.normal(size=(300, 3)) * 0.1
    params = FieldParams(M=M21, k_B=40.0)
    X = rng.normal(size=(20, 3)) * 0.6 + [1.0, 0.0, 1.0]
    F = method(X, 2.0, curve, pts, vel, params)
    assert F.shape == (20, 3)
    for x, f in zip(X, F):
        assert np.allclose(method(x, 2.0, curve, pts, vel, params), f, atol=1e-12)
    ft = method(X[0], 2.0, curve, pts, vel, params, terms=True)
    assert isinstance(ft, FieldTerms)
    assert isinstance(ft.B, float) and ft.F.shape == (3,)


def test_field_terms_consistent():
    curve = paper_2d_dynamic_curve()
    pts = np.array([[0.5, 0.0], [0.5, 0.1], [0.6, 0.05]])
    vel = np.array([[0.1, 0.0]] * 3)
    params = FieldParams(k_B=40.0)
    ft = safe_field(np.array([0.3, 0.0]), 1.0, curve, pts, vel, params, terms=True)
    assert np.allclose(ft.F, ft.Theta * ft.Phi + (1 - ft.Theta) * ft.Psi)
    assert ft.B == pytest.approx(ft.D_h - params.lam**2 / 2)
    assert ft.C_phi == pytest.approx(ft.grad_D_h @ ft.Phi + ft.dD_h_dt)
    assert 0.0 <= ft.D_h <= ft.D_O
    assert np.allclose(ft.witness_obstacle, np.array([0.3, 0.0]) - ft.grad_D_h)
    assert np.linalg.norm(ft.F) <= params.v_r + 1e-12


def test_no_obstacles_gives_curve_field():
    curve = Circle(1.0)
    params = FieldParams()
    F = safe_field(np.array([0.2, -0.3]), 0.0, curve, np.zeros((0, 2)), np.zeros((0, 2)), params)
    assert np.linalg.norm(F) == pytest.approx(1.0)
    ft = safe_field(np.array([0.2, -0.3]), 0.0, curve, np.zeros((0, 2)), None, params, terms=True)
    assert ft.Theta == 1.0 and np.isinf(ft.B)
