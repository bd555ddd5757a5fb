"""The combined field F (spec §4): test vectors, shapes, Theorem 1."""

import warnings

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from flightvf.curves import Circle, Ellipse, paper_2d_dynamic_curve, paper_3d_dynamic_curve
from flightvf.params import FieldParams
from flightvf.safe_field import METHODS, FieldTerms, safe_field
from flightvf.smooth_distance import smooth_distance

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


# --- Theorem 1 and robustness ---------------------------------------------------------


def _skew(n, rng):
    if n % 2 == 0:
        return None
    A = rng.normal(size=(n, n))
    return A - A.T


def _scene(n, seed):
    rng = np.random.default_rng(seed)
    Q = np.linalg.qr(rng.normal(size=(n, n)))[0]
    curve = Ellipse(1.5, 1.0, np.zeros(n), basis=Q[:, :2].T)
    N = int(rng.integers(1, 30))
    O = rng.normal(size=(N, n)) * 0.3 + curve.value(rng.uniform(0, 2 * np.pi))
    V = rng.normal(size=(N, n)) * 0.3
    return curve, O, V, rng


@settings(max_examples=30, deadline=None, derandomize=True)
@given(
    n=st.sampled_from([2, 3, 4, 6]),
    seed=st.integers(0, 10_000),
    k_B=st.floats(0.5, 50.0),
    h=st.floats(0.05, 1.0),
)
def test_theorem_1_barrier_never_decreases_on_the_boundary(n, seed, k_B, h):
    curve, O, V, rng = _scene(n, seed)
    p = O[0] + rng.normal(size=n) * 0.3
    D_h = smooth_distance(p, O, h, V).D_h
    assume(D_h > 1e-6)
    lam = np.sqrt(2 * D_h)  # p on the boundary B = 0
    params = FieldParams(lam=lam, B_in=0.05, B_in0=0.1, k_B=k_B, h=h, v_r=2.0, M=_skew(n, rng))
    t = float(rng.uniform(0, 10))
    ft = safe_field(p, t, curve, O, V, params, terms=True)
    assert abs(ft.B) < 1e-12 * (1 + D_h) and ft.Theta1 == 0.0
    B_dot = ft.grad_D_h @ ft.F + ft.dD_h_dt  # C^h(p, F, t) (26)
    scale = 1e-9 * (1 + np.linalg.norm(ft.grad_D_h) + abs(ft.dD_h_dt))
    assert B_dot >= -scale
    if 0.0 <= k_B * ft.C_phi <= 1.0:  # unsaturated: Ḃ = k_B·(∇D^h·Φ − ∇D^h·Ψ^h)² (37)
        assert B_dot == pytest.approx(
            k_B * (ft.grad_D_h @ ft.Phi - ft.grad_D_h @ ft.Psi) ** 2, abs=scale
        )
    # C^h is the true rate of change of B along ṗ = F with the points moving.
    dt = 1e-6
    B = lambda tt: smooth_distance(p + tt * ft.F, O + tt * V, h).D_h  # noqa: E731
    assert (B(dt) - B(-dt)) / (2 * dt) == pytest.approx(B_dot, abs=1e-6)


@pytest.mark.parametrize("name", ["safe", "baseline"])
@pytest.mark.parametrize("h", [0.01, 0.2, 2.0])
@pytest.mark.parametrize("scale", [1e-6, 1.0, 1e3])
def test_robust_finite_output(name, h, scale):
    method = METHODS[name]
    rng = np.random.default_rng(0)
    curve = paper_3d_dynamic_curve()
    params = FieldParams(M=M21, h=h, k_B=40.0)
    O = rng.normal(size=(50, 3)) * scale + [1.0, 0.0, 1.0]
    V = rng.normal(size=(50, 3))
    special = [
        O[0],  # at an obstacle point
        0.5 * (O[0] + O[1]),  # equidistant from two points
        curve.value(0.3, 1.0),  # on the curve
        np.array([0.0, 0.0, 1.0]),  # the curve's centre
        O[0] + [0.0, 0.0, 1e-6],  # ∇D^h along z: T_O = 0
        np.array([1e3, -1e3, 1e3]),
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with np.errstate(over="raise", invalid="raise", divide="raise"):
            F = method(np.array(special), 1.0, curve, O, V, params)
            assert np.all(np.isfinite(F))
            for p in special:
                ft = method(p, 1.0, curve, O, V, params, terms=True)
                assert np.all(np.isfinite(ft.F)) and np.isfinite(ft.B)


def test_many_obstacle_points_finite_and_matching():
    rng = np.random.default_rng(1)
    curve = paper_3d_dynamic_curve()
    params = FieldParams(M=M21)
    O = rng.normal(size=(100_000, 3)) * 0.2 + [1.0, 0.0, 1.0]
    V = np.zeros_like(O)
    X = np.array([[0.5, 0.0, 1.0], [1.0, 0.6, 1.0]])
    F = safe_field(X, 0.0, curve, O, V, params)
    assert np.all(np.isfinite(F))
    assert np.allclose(F[1], safe_field(X[1], 0.0, curve, O, V, params), atol=1e-12)


def test_bad_dimensions_raise():
    curve = Circle(1.0)
    with pytest.raises(ValueError, match="dimension"):
        safe_field(np.zeros(3), 0.0, curve, np.ones((2, 3)), None, FieldParams(M=M21))
    with pytest.raises(ValueError, match="velocities"):
        safe_field(np.zeros(2), 0.0, curve, np.ones((2, 2)), np.ones((3, 2)), FieldParams())


@pytest.mark.parametrize("name", ["safe", "baseline"])
def test_bad_inputs_are_rejected_with_a_clear_error(name):
    method = METHODS[name]
    curve = Circle(1.0)
    params = FieldParams()
    O = np.ones((4, 2))
    cases = [
        ((np.array([np.nan, 0.0]), 0.0, O, None), "p must be finite"),
        ((np.zeros(2), np.inf, O, None), "t must be finite"),
        ((np.zeros(2), 0.0, np.ones((2, 3)), None), "points must have shape"),
        ((np.zeros(2), 0.0, np.array([[0.0, np.nan]]), None), "points must be finite"),
        ((np.zeros(2), 0.0, O, np.ones((4, 3))), "velocities shape"),
        ((np.zeros((2, 2, 2)), 0.0, O, None), "p must be"),
    ]
    for (p, t, pts, vel), message in cases:
        with pytest.raises(ValueError, match=message):
            method(p, t, curve, pts, vel, params)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(
    n=st.sampled_from([2, 3, 4, 6]),
    seed=st.integers(0, 10_000),
    h=st.floats(0.01, 2.0),
    reverse=st.booleans(),
)
def test_single_point_path_equals_vectorised_path(n, seed, h, reverse):
    # The control loop and the grids use separate code paths: they must agree.
    curve, O, V, rng = _scene(n, seed)
    params = FieldParams(h=h, k_B=40.0, M=_skew(n, rng))
    X = np.vstack([O[:1], rng.normal(size=(6, n)) * 0.5 + O[0], curve.value(0.5)])
    t = float(rng.uniform(0, 10))
    for name, method in METHODS.items():
        many = method(X, t, curve, O, V, params, reverse=reverse, terms=True)
        for k, x in enumerate(X):
            one = method(x, t, curve, O, V, params, reverse=reverse, terms=True)
            assert np.allclose(one.F, many.F[k], atol=1e-10), name
            assert one.B == pytest.approx(many.B[k], abs=1e-12)
            assert one.Theta == pytest.approx(many.Theta[k], abs=1e-9)
            assert np.allclose(one.grad_D_h, many.grad_D_h[k], atol=1e-12)
            d_one = np.linalg.norm(x - curve.value(one.s_star, t))
            assert d_one == pytest.approx(many.curve_distance[k], abs=1e-9)


@pytest.mark.parametrize("method", sorted(METHODS))
def test_curve_of_another_dimension_is_refused(method):
    with pytest.raises(ValueError, match="curve dimension 2 differs from p dimension 3"):
        METHODS[method](np.zeros(3), 0.0, Circle(1.0), np.ones((1, 3)), None, FieldParams())
