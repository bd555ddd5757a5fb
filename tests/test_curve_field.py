"""Curve field Φ (spec §1): witness search, ‖Φ‖ = v_r, Φ_T, convergence, test vectors."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from flightvf.curve_field import KAPPA_MAX, curve_field, witness_parameter
from flightvf.curves import (
    Circle,
    Ellipse,
    FigureEight,
    FunctionCurve,
    PeriodicSpline,
    paper_2d_dynamic_curve,
    paper_3d_dynamic_curve,
)
from flightvf.params import FieldParams

TWO_PI = 2 * np.pi
DIMS = st.sampled_from([2, 3, 4, 6])
SETTINGS = settings(max_examples=25, deadline=None, derandomize=True)


def moving_curve(n, seed, a=1.2, b=1.0, speed=0.1):
    """A closed curve in R^n that translates, and (n ≥ 3) breathes out of its plane."""
    rng = np.random.default_rng(seed)
    Q = np.linalg.qr(rng.normal(size=(n, n)))[0]
    e1, e2 = Q[:, 0], Q[:, 1]
    e3 = Q[:, 2] if n >= 3 else np.zeros(n)
    w = speed * rng.normal(size=n)
    c0 = rng.normal(size=n)

    def f(s, t):
        s = s[:, None]
        return (
            c0 + w * np.sin(t) + a * np.cos(s) * e1 + b * np.sin(s) * e2
            + 0.2 * np.cos(2 * s) * np.cos(0.5 * t) * e3
        )  # fmt: skip

    return FunctionCurve(f, n)


def brute_force_distance(p, t, curve, K=200_000):
    s = np.linspace(0, TWO_PI, K, endpoint=False)
    return np.min(np.linalg.norm(curve.value(s, t) - p, axis=1))


@SETTINGS
@given(n=DIMS, seed=st.integers(0, 10_000), t=st.floats(0, 20))
def test_witness_is_global_and_first_order_accurate(n, seed, t):
    curve = moving_curve(n, seed)
    rng = np.random.default_rng(seed + 1)
    p = curve.value(rng.uniform(0, TWO_PI), t) + rng.normal(size=n) * rng.choice([0.01, 0.5, 3.0])
    s = witness_parameter(p, t, curve)
    D = p - curve.value(s, t)
    assert np.linalg.norm(D) <= brute_force_distance(p, t, curve) + 1e-9
    assert abs(D @ curve.c_s(s, t)) < 1e-9  # first-order condition (p − c)·c_s = 0
    # A bad warm start is caught by the global check.
    s_bad = witness_parameter(p, t, curve, s_prev=(s + np.pi) % TWO_PI)
    assert np.linalg.norm(p - curve.value(s_bad, t)) <= np.linalg.norm(D) + 1e-9


def test_witness_vectorised_equals_single_and_warm_start():
    curve = paper_3d_dynamic_curve()
    rng = np.random.default_rng(5)
    X = rng.normal(size=(200, 3)) * 1.5 + [0, 0, 1]
    s_vec = witness_parameter(X, 3.0, curve)
    s_one = np.array([witness_parameter(x, 3.0, curve) for x in X])
    d_vec = np.linalg.norm(X - curve.value(s_vec, 3.0), axis=1)
    d_one = np.linalg.norm(X - curve.value(s_one, 3.0), axis=1)
    assert np.allclose(d_vec, d_one, atol=1e-12)
    s_warm = witness_parameter(X, 3.0, curve, s_prev=s_vec + 0.01)
    d_warm = np.linalg.norm(X - curve.value(s_warm, 3.0), axis=1)
    assert np.allclose(d_warm, d_vec, atol=1e-12)
    s_bad = witness_parameter(X, 3.0, curve, s_prev=s_vec + np.pi)
    assert np.allclose(np.linalg.norm(X - curve.value(s_bad, 3.0), axis=1), d_vec, atol=1e-12)


@pytest.mark.parametrize(
    "curve",
    [
        FigureEight(2.0, 1.0),
        PeriodicSpline([[0, 0], [3, 0], [3, 1], [0.5, 0.6], [0.2, 3.0]]),
        Ellipse(3.0, 0.3),
    ],
    ids=["figure-eight", "spline", "flat-ellipse"],
)
def test_witness_global_on_hard_curves(curve):
    rng = np.random.default_rng(1)
    for p in rng.uniform(-3, 3, size=(40, 2)):
        s = witness_parameter(p, 0.0, curve)
        assert np.linalg.norm(p - curve.value(s)) <= brute_force_distance(p, 0.0, curve) + 1e-9


def test_spec_test_vectors():
    curve = Circle(2.0, (0.0, 0.0, 0.0))
    params = FieldParams(v_r=0.5, k_G=5.0)
    Phi = curve_field(np.array([3.0, 0, 0]), 0, curve, params)
    assert np.allclose(Phi, [-0.43717, 0.24266, 0], atol=5e-6)
    Phi = curve_field(np.array([0, 2.0, 0]), 0, curve, params)
    assert np.allclose(Phi, [-0.5, 0, 0], atol=1e-12)
    ft = curve_field(np.array([3.0, 0, 0]), 0, curve, params, terms=True)
    assert ft.d == pytest.approx(1.0) and np.allclose(ft.Phi_T, 0.0)
    rev = curve_field(np.array([0, 2.0, 0]), 0, curve, params, reverse=True)
    assert np.allclose(rev, [0.5, 0, 0], atol=1e-12)


@SETTINGS
@given(n=DIMS, seed=st.integers(0, 10_000), t=st.floats(0, 20), v_r=st.floats(0.3, 3.0))
def test_norm_is_v_r_and_lyapunov_decreases(n, seed, t, v_r):
    curve = moving_curve(n, seed)
    params = FieldParams(v_r=v_r, k_G=2.0)
    rng = np.random.default_rng(seed)
    X = curve.value(rng.uniform(0, TWO_PI, 8), t) + rng.normal(size=(8, n)) * 0.8
    ft = curve_field(X, t, curve, params, terms=True)
    ok = np.linalg.norm(ft.Phi_T, axis=1) <= v_r
    assume(np.any(ok))
    assert np.allclose(np.linalg.norm(ft.Phi[ok], axis=1), v_r, rtol=1e-10)
    assert np.allclose(np.linalg.norm(ft.Phi_S, axis=1), 1.0)
    # V = ½d², V̇ along ṗ = Φ equals −η·G·d (Proposition 2 of [19]).
    delta = 1e-5
    for x, phi, eta, G, d, good in zip(X, ft.Phi, ft.eta, ft.G, ft.d, ok):
        if not good:
            continue

        def V(q, tt):
            s = witness_parameter(q, tt, curve)
            return 0.5 * np.sum((q - curve.value(s, tt)) ** 2)

        V_dot = (V(x + delta * phi, t + delta) - V(x - delta * phi, t - delta)) / (2 * delta)
        assert V_dot == pytest.approx(-eta * G * d, abs=1e-6 * (1 + d))
        assert V_dot <= 1e-6


@SETTINGS
@given(n=DIMS, seed=st.integers(0, 10_000), t=st.floats(0, 20), r=st.floats(0.0, 0.4))
def test_feed_forward_is_the_witness_point_velocity(n, seed, t, r):
    curve = moving_curve(n, seed, speed=0.5)
    rng = np.random.default_rng(seed)
    u = rng.normal(size=n)
    p = curve.value(rng.uniform(0, TWO_PI), t) + r * u / np.linalg.norm(u)
    ft = curve_field(p, t, curve, FieldParams(), terms=True)
    delta = 1e-4

    def witness_point(tt):
        return curve.value(witness_parameter(p, tt, curve), tt)

    fd = (witness_point(t + delta) - witness_point(t - delta)) / (2 * delta)
    assert np.allclose(ft.Phi_T, fd, atol=2e-6 * (1 + np.linalg.norm(fd)))


def test_feed_forward_of_the_paper_curves():
    params = FieldParams()
    for curve in (paper_2d_dynamic_curve(), paper_3d_dynamic_curve()):
        rng = np.random.default_rng(2)
        for t in (0.0, 1.0, 5.5):
            p = curve.value(rng.uniform(0, TWO_PI), t) + 0.2 * rng.normal(size=curve.n)
            ft = curve_field(p, t, curve, params, terms=True)
            w = [curve.value(witness_parameter(p, tt, curve), tt) for tt in (t + 1e-5, t - 1e-5)]
            fd = (w[0] - w[1]) / 2e-5
            assert np.allclose(ft.Phi_T, fd, atol=1e-6)


def test_curve_faster_than_robot_sets_eta_zero():
    # A circle translating at 2 m/s with v_r = 1: Φ = Φ_T only.
    curve = FunctionCurve(lambda s, t: np.column_stack([np.cos(s) + 2 * t, np.sin(s)]), 2)
    ft = curve_field(np.array([0.3, 0.1]), 0.0, curve, FieldParams(v_r=1.0), terms=True)
    assert ft.eta == 0.0 and np.allclose(ft.Phi, ft.Phi_T)
    assert np.linalg.norm(ft.Phi_T) > 1.0


def test_on_curve_and_at_centre_are_finite():
    curve = Circle(1.0)
    params = FieldParams()
    on = curve_field(np.array([1.0, 0.0]), 0.0, curve, params)
    assert np.allclose(on, [0.0, 1.0])
    centre = curve_field(np.array([0.0, 0.0]), 0.0, curve, params)
    assert np.all(np.isfinite(centre)) and np.linalg.norm(centre) == pytest.approx(1.0)
    dyn = paper_2d_dynamic_curve()
    for p in (np.array([1.5 * np.cos(0.25), 0.0]), np.array([0.0, 0.0])):
        assert np.all(np.isfinite(curve_field(p, 1.0, dyn, params)))


def test_warm_start_keeps_the_branch_at_a_tie():
    # At the centre of an ellipse both ends of the minor axis are nearest (a tie):
    # a warm start keeps its branch, so the witness does not flicker.
    curve = Ellipse(2.0, 1.0)
    p = np.array([0.0, 0.0])
    for s_prev in (np.pi / 2 + 0.01, 3 * np.pi / 2 - 0.01):
        s = witness_parameter(p, 0.0, curve, s_prev=s_prev)
        assert s == pytest.approx(round(s_prev / (np.pi / 2)) * np.pi / 2, abs=1e-9)
    X = np.array([[0.0, 0.0], [0.0, 1e-3]])
    s = witness_parameter(X, 0.0, curve, s_prev=np.array([3 * np.pi / 2, 3 * np.pi / 2]))
    assert s[0] == pytest.approx(3 * np.pi / 2, abs=1e-9)  # tie: kept
    assert s[1] == pytest.approx(np.pi / 2, abs=1e-9)  # not a tie: the global check wins


def test_non_finite_warm_start_is_ignored():
    curve = Circle(1.0)
    p = np.array([0.5, 0.5])
    for bad in (np.nan, np.inf):
        assert witness_parameter(p, 0.0, curve, s_prev=bad) == pytest.approx(np.pi / 4)
        s = witness_parameter(np.array([p, -p]), 0.0, curve, s_prev=np.array([bad, 0.0]))
        assert np.allclose(s, [np.pi / 4, 5 * np.pi / 4])


def _focal_ellipse():
    """The ellipse of issue 14 (2 × 1, shifted by 0.03 in s) as a user function."""
    return FunctionCurve(
        lambda s, t: np.column_stack([2 * np.cos(s + 0.03), np.sin(s + 0.03)]), 2, static=True
    )


def test_witness_refines_every_branch_the_grid_cannot_rule_out():
    # Issue 14 item 6: near the centre the two ends of the minor axis are ~2e-4 m apart
    # in distance; the best coarse sample lies on the farther one.
    curve = _focal_ellipse()
    p = np.array([0.05, 1e-4])
    best = brute_force_distance(p, 0.0, curve)
    s = witness_parameter(p, 0.0, curve)
    assert np.linalg.norm(p - curve.value(s, 0.0)) == pytest.approx(best, abs=1e-9)
    s_vec = witness_parameter(np.array([p, -p]), 0.0, curve)
    for q, sv in zip((p, -p), s_vec):
        d = np.linalg.norm(q - curve.value(sv, 0.0))
        assert d == pytest.approx(brute_force_distance(q, 0.0, curve), abs=1e-9)
    # A warm start on the farther branch is not accepted either.
    s_far = 4.7157296
    s_w = witness_parameter(p, 0.0, curve, s_prev=s_far)
    assert np.linalg.norm(p - curve.value(s_w, 0.0)) == pytest.approx(best, abs=1e-9)
    s_wv = witness_parameter(p[None], 0.0, curve, s_prev=np.array([s_far]))
    assert np.linalg.norm(p - curve.value(s_wv[0], 0.0)) == pytest.approx(best, abs=1e-9)


def _near_centre_of_paper_2d(t, r):
    return np.array([1.5 * np.cos(t / 4), r])


def test_feed_forward_is_bounded_at_the_centre_of_a_moving_curve():
    # Issue 14 item 5: the exact witness velocity grows like 1/ρ at the centre of
    # curvature (‖Φ‖ = 1.66, 7.4, 38, 383 m/s at ρ = 0.2 … 0.001 m, t = 3).
    curve = paper_2d_dynamic_curve()
    params = FieldParams()
    t = 3.0
    c_t = 0.375 * abs(np.sin(t / 4))  # ‖c_t‖ of the paper's curve
    bound = c_t * (1 + KAPPA_MAX)  # ‖c_t‖ + κ_max·|c_t·T| (c_st = 0)
    for r in (0.2, 0.05, 0.01, 0.001, 1e-9, 0.0):
        for sign in (1.0, -1.0):
            p = _near_centre_of_paper_2d(t, sign * r)
            ft = curve_field(p, t, curve, params, terms=True)
            many = curve_field(p[None], t, curve, params, terms=True)
            assert np.linalg.norm(ft.Phi_T) <= bound + 1e-12, (r, ft.Phi_T)
            assert np.linalg.norm(many.Phi_T[0]) <= bound + 1e-12
            if r >= 1e-3:  # closer, every curve point is nearest to ~r²: s* is a near-tie
                assert np.allclose(many.Phi[0], ft.Phi, atol=1e-12)
            # Proposition 2 is untouched: the witness slides along c_s ⊥ D.
            assert float(ft.D @ (ft.Phi - curve.c_t(ft.s_star, t))) == pytest.approx(
                -ft.eta * ft.G * ft.d, abs=1e-9
            )


def test_feed_forward_is_exact_where_the_witness_is_well_conditioned():
    # κ = ‖c_s‖²/|D·c_ss − ‖c_s‖²| = r/ρ for a circle: exact for ρ ≥ r/κ_max.
    curve = paper_2d_dynamic_curve()
    params = FieldParams()
    t = 3.0
    rho = 1.5 / KAPPA_MAX * 1.05
    p = _near_centre_of_paper_2d(t, rho)
    ft = curve_field(p, t, curve, params, terms=True)
    w = [curve.value(witness_parameter(p, tt, curve), tt) for tt in (t + 1e-6, t - 1e-6)]
    fd = (w[0] - w[1]) / 2e-6
    assert np.allclose(ft.Phi_T, fd, atol=1e-5)
    assert np.linalg.norm(ft.Phi_T) > params.v_r  # the exact Φ_T already exceeds v_r here
