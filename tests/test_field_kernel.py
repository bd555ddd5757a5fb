"""The compiled single-point F (flightvf.field_kernel) equals the numpy reference.

Tolerances: both compute the same formulas in a different order (the kernel sums in
one pass with reassociation allowed, one reciprocal per point), so they agree to
rounding: vectors to 1e-9 absolute (‖F‖ ≤ v_r ≤ 2), D^h, B and D_O to 1e-12
relative, s* to 1e-9 (Newton converges to |Δs| < 1e-12 in both).
"""

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flightvf import field_kernel
from flightvf.curves import (
    Circle,
    Ellipse,
    FigureEight,
    FunctionCurve,
    paper_2d_dynamic_curve,
    paper_3d_dynamic_curve,
)
from flightvf.params import FieldParams
from flightvf.safe_field import safe_field, safe_field_reference
from flightvf.smooth_distance import _single as smooth_distance_single

pytestmark = pytest.mark.skipif(not field_kernel.AVAILABLE, reason="numba not installed")

VECTORS = ("F", "Phi", "Psi", "grad_D_h", "witness_obstacle", "witness_curve", "Phi_S")
VECTORS += ("Phi_T", "Psi_S", "Psi_T")
SCALARS = ("Theta1", "Theta2", "Theta", "C_phi", "eta_Phi", "eta_Psi", "curve_distance")
SCALARS += ("dD_h_dt",)


def _skew(n, rng):
    A = rng.normal(size=(n, n))
    return A - A.T


def _curve(kind, n, rng):
    if kind == "paper3d":
        return paper_3d_dynamic_curve()
    if kind == "paper2d":
        return paper_2d_dynamic_curve()
    Q = np.linalg.qr(rng.normal(size=(n, n)))[0]
    center = rng.normal(size=n) * 0.3
    if kind == "ellipse":
        return Ellipse(1.5, 0.8, center, basis=Q[:, :2].T)
    if kind == "circle":
        return Circle(1.2, center, basis=Q[:, :2].T)
    return FigureEight(1.5, 1.0, center, basis=Q[:, :2].T)


def assert_terms_equal(one, ref):
    for name in VECTORS:
        a, b = getattr(one, name), getattr(ref, name)
        assert np.allclose(a, b, rtol=0, atol=1e-9), (name, a, b)
    for name in SCALARS:
        a, b = getattr(one, name), getattr(ref, name)
        assert a == pytest.approx(b, abs=1e-9), (name, a, b)
    for name in ("D_h", "B", "D_O"):
        a, b = getattr(one, name), getattr(ref, name)
        assert a == pytest.approx(b, rel=1e-12, abs=1e-300), (name, a, b)
    assert math.cos(one.s_star - ref.s_star) == pytest.approx(1.0, abs=1e-15)


@settings(max_examples=120, deadline=None, derandomize=True)
@given(
    n=st.sampled_from([2, 3, 4, 6]),
    kind=st.sampled_from(["ellipse", "circle", "eight", "paper"]),
    seed=st.integers(0, 100_000),
    h=st.one_of(st.just(0.2), st.just(0.5), st.just(0.25), st.floats(0.01, 2.0)),
    reverse=st.booleans(),
    moving=st.booleans(),
    warm=st.booleans(),
    near=st.booleans(),
)
def test_compiled_equals_numpy_reference(n, kind, seed, h, reverse, moving, warm, near):
    rng = np.random.default_rng(seed)
    if kind == "paper":
        if n not in (2, 3):
            n = 2 + seed % 2
        kind = "paper2d" if n == 2 else "paper3d"
    curve = _curve(kind, n, rng)
    t = float(rng.uniform(0, 20))
    N = int(rng.integers(1, 400))
    anchor = curve.value(rng.uniform(0, 2 * np.pi), t)
    O = rng.normal(size=(N, n)) * 0.3 + anchor
    V = rng.normal(size=(N, n)) * 0.3 if moving else None
    params = FieldParams(h=h, k_B=40.0, M=_skew(n, rng), v_r=float(rng.uniform(0.5, 2.0)))
    scale = 0.15 if near else 1.0
    p = O[int(rng.integers(N))] + rng.normal(size=n) * scale
    s_prev = float(rng.uniform(0, 2 * np.pi)) if warm else None
    one = safe_field(p, t, curve, O, V, params, reverse=reverse, s_prev=s_prev, terms=True)
    ref = safe_field_reference(
        p, t, curve, O, V, params, reverse=reverse, s_prev=s_prev, terms=True
    )
    assert_terms_equal(one, ref)
    F = safe_field(p, t, curve, O, V, params, reverse=reverse, s_prev=s_prev)
    assert np.array_equal(F, one.F)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    n=st.sampled_from([2, 3, 4, 6]),
    seed=st.integers(0, 100_000),
    h=st.one_of(st.just(0.2), st.floats(0.01, 2.0)),
    log_dist=st.floats(-6, 3),
)
def test_compiled_smooth_distance_equals_reference(n, seed, h, log_dist):
    rng = np.random.default_rng(seed)
    N = int(rng.integers(1, 300))
    O = rng.normal(size=(N, n))
    V = rng.normal(size=(N, n))
    u = rng.normal(size=n)
    p = O[0] + 10.0**log_dist * u / np.linalg.norm(u)
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        a = field_kernel.smooth_distance_one(p, O, V, h)
        b = smooth_distance_single(p, O, V, h)
    assert a[0] == pytest.approx(b[0], rel=1e-12)  # D^h
    g = max(np.abs(b[1]).max(), 1e-300)
    assert np.allclose(a[1], b[1], rtol=0, atol=1e-12 * g)  # ∇D^h
    assert a[2] == pytest.approx(b[2], rel=1e-11, abs=1e-12 * g * np.abs(V).max())  # ∂D^h/∂t
    assert a[3] == pytest.approx(b[3], rel=1e-15) and a[4] == b[4]  # D_O, nearest


def test_at_an_obstacle_point_and_far_away_no_nan():
    curve = paper_3d_dynamic_curve()
    params = FieldParams(M=[[0, -1, 0], [1, 0, 0], [0, 0, 0]], h=0.2)
    O = np.array([[1.0, 0.0, 1.0], [1.0, 0.1, 1.0], [1e3, 1e3, 1e3]])
    V = np.ones_like(O)
    # At an obstacle point, equidistant from two (∇D^h is rounding residue there, so its
    # direction is not compared: Assumption 1 fails) and far from everything.
    for p, compare in ((O[0].copy(), True), (np.array([1.0, 0.05, 1.0]), False),
                       (np.array([1e3, -1e3, 0.0]), True)):  # fmt: skip
        with np.errstate(over="raise", invalid="raise", divide="raise"):
            ft = safe_field(p, 1.0, curve, O, V, params, terms=True)
        ref = safe_field_reference(p, 1.0, curve, O, V, params, terms=True)
        values = [ft.F, ft.Phi, ft.Psi, ft.grad_D_h, ft.B, ft.Theta, ft.dD_h_dt]
        assert all(np.all(np.isfinite(x)) for x in values)
        if compare:
            assert_terms_equal(ft, ref)


def test_non_finite_points_and_velocities_are_refused():
    curve = paper_3d_dynamic_curve()
    params = FieldParams(M=[[0, -1, 0], [1, 0, 0], [0, 0, 0]])
    p = np.array([0.5, 0.0, 1.0])
    O = np.random.default_rng(0).normal(size=(50, 3))
    V = np.zeros_like(O)
    for bad in (np.nan, np.inf, -np.inf):
        Ob = O.copy()
        Ob[37, 1] = bad
        with pytest.raises(ValueError, match="points must be finite"):
            safe_field(p, 0.0, curve, Ob, V, params)
        Vb = V.copy()
        Vb[12, 2] = bad
        with pytest.raises(ValueError, match="velocities must be finite"):
            safe_field(p, 0.0, curve, O, Vb, params)
    # Finite but huge points (‖p − o‖² overflows) are valid input.
    Oh = O.copy()
    Oh[3] = 1e200
    F = safe_field(p, 0.0, curve, Oh, V, params)
    assert np.all(np.isfinite(F))
    with pytest.raises(ValueError, match="p must be finite"):
        safe_field(np.array([np.nan, 0.0, 1.0]), 0.0, curve, O, V, params)
    with pytest.raises(ValueError, match="t must be finite"):
        safe_field(p, np.inf, curve, O, V, params)


def test_other_curves_use_the_compiled_distance_and_agree():
    curve = FunctionCurve(lambda s, t: np.column_stack([np.cos(s), 0.5 * np.sin(s)]))
    assert field_kernel.curve_kernel_data(curve) is None

    class MyCircle(Circle):  # a subclass may change the geometry: not compiled
        pass

    assert field_kernel.curve_kernel_data(MyCircle(1.0)) is None
    rng = np.random.default_rng(4)
    O = rng.normal(size=(40, 2)) * 0.2 + [1.0, 0.0]
    V = rng.normal(size=(40, 2)) * 0.1
    params = FieldParams(k_B=40.0)
    for p in rng.normal(size=(10, 2)) * 0.5 + [1.0, 0.0]:
        one = safe_field(p, 0.3, curve, O, V, params, terms=True)
        ref = safe_field_reference(p, 0.3, curve, O, V, params, terms=True)
        assert_terms_equal(one, ref)


def test_read_only_and_non_contiguous_inputs():
    curve = paper_3d_dynamic_curve()
    params = FieldParams(M=[[0, -1, 0], [1, 0, 0], [0, 0, 0]])
    rng = np.random.default_rng(2)
    O = rng.normal(size=(30, 6))[:, ::2]  # not contiguous
    V = rng.normal(size=(30, 3))
    V.setflags(write=False)
    p = rng.normal(size=(3, 2))[:, 0]  # not contiguous
    one = safe_field(p, 0.7, curve, O, V, params, terms=True)
    ref = safe_field_reference(p, 0.7, curve, O, V, params, terms=True)
    assert_terms_equal(one, ref)


def test_static_obstacles_in_a_high_dimension():
    n = 20
    rng = np.random.default_rng(5)
    curve = Circle(1.0, np.zeros(n))
    O = rng.normal(size=(30, n)) * 0.2 + curve.value(0.3)
    params = FieldParams(k_B=40.0)
    p = O[0] + 0.1
    one = safe_field(p, 0.0, curve, O, None, params, terms=True)
    ref = safe_field_reference(p, 0.0, curve, O, None, params, terms=True)
    assert_terms_equal(one, ref)
    assert one.dD_h_dt == 0.0


def _shifted_ellipse():
    """The issue-14 ellipse 2·cos(s + 0.03), sin(s + 0.03) as an Ellipse the kernel knows."""
    curve = Ellipse(2.0, 1.0)
    c, s = math.cos(0.03), math.sin(0.03)
    curve._A = np.array([2 * c, s])
    curve._B = np.array([-2 * s, c])
    return curve


def test_compiled_witness_refines_every_branch_the_grid_cannot_rule_out():
    curve = _shifted_ellipse()
    params = FieldParams()
    O = np.array([[5.0, 5.0]])
    grid = np.linspace(0, 2 * np.pi, 400_000, endpoint=False)
    C = curve.value(grid, 0.0)
    for p in (np.array([0.05, 1e-4]), np.array([-0.05, -1e-4]), np.array([0.3, 2e-3])):
        best = np.min(np.linalg.norm(C - p, axis=1))
        for s_prev in (None, 4.7157296, 1.507):
            one = safe_field(p, 0.0, curve, O, None, params, s_prev=s_prev, terms=True)
            ref = safe_field_reference(p, 0.0, curve, O, None, params, s_prev=s_prev, terms=True)
            assert one.curve_distance == pytest.approx(best, abs=1e-9), (p, s_prev)
            assert_terms_equal(one, ref)


@pytest.mark.parametrize("r", [0.2, 0.05, 0.01, 1e-3, 1e-9, 0.0])
@pytest.mark.parametrize("t", [0.5, 3.0, 9.0])
def test_compiled_equals_reference_at_the_centre_of_a_moving_curve(r, t):
    for curve, centre in (
        (paper_2d_dynamic_curve(), np.array([1.5 * math.cos(t / 4), 0.0])),
        (paper_3d_dynamic_curve(), np.array([0.0, 0.0, 0.5 * math.cos(t / 2) + 1.0])),
    ):
        params = FieldParams(M=_skew(curve.n, np.random.default_rng(0)))
        O = centre + np.full(curve.n, 3.0)
        # Generic directions: the axes of the 3-D curve are planes of symmetry (exact ties).
        for u in np.eye(2) if curve.n == 2 else np.array([[0.6, 0.7, 0.39], [-0.8, 0.1, -0.59]]):
            p = centre + r * u / np.linalg.norm(u)
            one = safe_field(p, t, curve, O[None], None, params, terms=True)
            ref = safe_field_reference(p, t, curve, O[None], None, params, terms=True)
            if r >= 1e-3:  # closer, the nearest point is a near-tie between branches
                assert_terms_equal(one, ref)
            assert one.curve_distance == pytest.approx(ref.curve_distance, abs=1e-12)
            assert np.linalg.norm(one.Phi_T) < 5.0 and np.linalg.norm(ref.Phi_T) < 5.0


def test_compiled_circulation_does_not_depend_on_the_scale_of_M():
    curve = paper_2d_dynamic_curve()
    R = np.array([[0.0, -1.0], [1.0, 0.0]])
    p = np.array([0.2, 0.0])
    O = np.array([[0.0, 0.0]])
    ref = safe_field(p, 0.0, curve, O, None, FieldParams(M=R), terms=True)
    for scale in (1e-13, 1e-200):
        params = FieldParams(M=scale * R)
        one = safe_field(p, 0.0, curve, O, None, params, terms=True)
        assert_terms_equal(one, safe_field_reference(p, 0.0, curve, O, None, params, terms=True))
        assert np.allclose(one.Psi_S, ref.Psi_S, atol=1e-12) and abs(one.Psi_S[1]) > 0.5


@pytest.mark.parametrize("far", [2e154, 1e300])
def test_compiled_far_points_are_finite(far):
    curve = paper_3d_dynamic_curve()
    params = FieldParams(M=[[0, -1, 0], [1, 0, 0], [0, 0, 0]])
    p = np.array([1.0, 0.0, 1.0])
    for O in (np.array([[far, 0.0, 0.0]]), np.array([[far, far, 0.0], [-far, 0.0, far]])):
        V = np.ones_like(O)
        with np.errstate(over="raise", invalid="raise", divide="raise"):
            one = safe_field(p, 0.0, curve, O, V, params, terms=True)
            ref = safe_field_reference(p, 0.0, curve, O, V, params, terms=True)
        for ft in (one, ref):
            assert np.all(np.isfinite(ft.F)) and math.isfinite(ft.D_h) and math.isfinite(ft.B)
            assert np.allclose(ft.F, ft.Phi) and ft.D_h <= ft.D_O
        a, b = field_kernel.smooth_distance_one(p, O, V, 0.2), smooth_distance_single(p, O, V, 0.2)
        assert all(np.all(np.isfinite(x)) for x in a[:4])
        assert a[0] == pytest.approx(b[0], rel=1e-12) and a[3] == pytest.approx(b[3], rel=1e-12)


def test_a_query_point_beyond_the_square_root_of_the_largest_float_is_finite():
    # ‖p − c‖² overflows for p ≳ 1.3e154 from the curve; every candidate's distance is
    # then inf and the witness search must still return one of them (not NaN).
    curve = paper_3d_dynamic_curve()
    params = FieldParams(M=[[0, -1, 0], [1, 0, 0], [0, 0, 0]])
    O = np.zeros((1, 3))
    for x in (1e160, 1e300):
        p = np.array([x, 0.0, 1.0])
        assert np.all(np.isfinite(safe_field(p, 0.0, curve, O, None, params)))
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")  # the numpy reference overflows on the way
            for F in (safe_field_reference(p, 0.0, curve, O, None, params),
                      safe_field_reference(p[None], 0.0, curve, O, None, params)):  # fmt: skip
                assert np.all(np.isfinite(F))
