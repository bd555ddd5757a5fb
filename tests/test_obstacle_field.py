"""Obstacle field Ψ^h (spec §3): ‖Ψ^h‖ = v_r, Lemma 3, degenerate cases."""

import warnings

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from flightvf.obstacle_field import obstacle_field
from flightvf.params import FieldParams, ParameterError
from flightvf.smooth_distance import smooth_distance

DIMS = st.sampled_from([2, 3, 4, 6])
SETTINGS = settings(max_examples=30, deadline=None, derandomize=True)
M21 = [[0, -1, 0], [1, 0, 0], [0, 0, 0]]


def skew_for(n, rng):
    if n % 2 == 0:
        return None
    A = rng.normal(size=(n, n))
    return A - A.T  # a generic skew M (singular for odd n)


def scene(n, seed, speed=0.2):
    rng = np.random.default_rng(seed)
    N = int(rng.integers(1, 40))
    O = rng.normal(size=(N, n)) * 0.5
    V = rng.normal(size=(N, n)) * speed
    return O, V, rng


@SETTINGS
@given(n=DIMS, seed=st.integers(0, 10_000), v_r=st.floats(0.5, 3.0), h=st.floats(0.05, 1.0))
def test_norm_is_v_r_under_assumption_3(n, seed, v_r, h):
    O, V, rng = scene(n, seed)
    params = FieldParams(v_r=v_r, h=h, M=skew_for(n, rng))
    P = rng.normal(size=(10, n))
    ft = obstacle_field(P, O, V, params, terms=True)
    ok = np.linalg.norm(ft.Psi_T, axis=1) <= v_r
    ok &= np.linalg.norm(ft.T_O, axis=1) > 1e-6  # Assumption 2
    assume(np.any(ok))
    assert np.allclose(np.linalg.norm(ft.Psi[ok], axis=1), v_r, rtol=1e-10)
    assert np.allclose(np.linalg.norm(ft.Psi_S[ok], axis=1), 1.0)
    for k, p in enumerate(P):
        assert np.allclose(obstacle_field(p, O, V, params), ft.Psi[k], atol=1e-12)


@SETTINGS
@given(n=DIMS, seed=st.integers(0, 10_000), h=st.floats(0.05, 1.0), k_G=st.floats(0.1, 10))
def test_lemma_3_boundary_is_invariant_under_psi(n, seed, h, k_G):
    O, V, rng = scene(n, seed, speed=1.0)
    p = rng.normal(size=n)
    D_h = smooth_distance(p, O, h, V).D_h
    assume(D_h > 1e-8)
    # Choose λ so that p is on the boundary B = D^h − λ²/2 = 0.
    params = FieldParams(lam=np.sqrt(2 * D_h), h=h, k_G=k_G, v_r=2.0, M=skew_for(n, rng))
    ft = obstacle_field(p, O, V, params, terms=True)
    assert abs(ft.B) < 1e-12 * (1 + D_h)
    sd = smooth_distance(p, O, h, V)
    C = sd.grad @ ft.Psi + sd.dD_dt  # (26)
    assert C == pytest.approx(0.0, abs=1e-9 * (1 + abs(sd.dD_dt) + np.linalg.norm(sd.grad)))
    # And C^h is the real rate of change of B along ṗ = Ψ^h with o_i moving at ȯ_i.
    dt = 1e-6
    B = lambda tt: smooth_distance(p + tt * ft.Psi, O + tt * V, h).D_h  # noqa: E731
    assert (B(dt) - B(-dt)) / (2 * dt) == pytest.approx(C, abs=1e-6)


def test_T_O_zero_in_odd_dimension_is_finite():
    # ∇D^h along z is in the kernel of M (21): T_O = 0 (Assumption 2 fails).
    params = FieldParams(M=M21)
    O = np.array([[0.0, 0.0, 0.0]])
    for p in (np.array([0.0, 0.0, 0.5]), np.array([0.0, 0.0, 0.05])):
        ft = obstacle_field(p, O, np.zeros((1, 3)), params, terms=True)
        assert np.allclose(ft.T_O, 0.0)
        assert np.all(np.isfinite(ft.Psi))
        n_hat = np.array([0.0, 0.0, 1.0])
        assert np.allclose(ft.Psi_S, -ft.G * np.sign(ft.B) * n_hat)


def test_zero_gradient_and_at_obstacle_point_are_finite():
    params = FieldParams()
    sym = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    V = np.full_like(sym, 0.3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for p in (np.zeros(2), sym[0], np.array([0.5, 0.5])):
            Psi = obstacle_field(p, sym, V, params)
            assert np.all(np.isfinite(Psi))
        Psi = obstacle_field(np.vstack([np.zeros(2), sym]), sym, V, params)
        assert np.all(np.isfinite(Psi))


def test_obstacle_faster_than_robot_sets_eta_zero():
    params = FieldParams(v_r=0.5)
    O = np.array([[1.0, 0.0]])
    V = np.array([[-3.0, 0.0]])  # approaching at 3 m/s
    ft = obstacle_field(np.array([0.0, 0.0]), O, V, params, terms=True)
    assert ft.eta == 0.0 and np.allclose(ft.Psi, ft.Psi_T)
    assert ft.Psi[0] < -2.9  # running away as fast as the obstacle comes


def test_circulates_on_the_boundary_and_converges_to_it():
    params = FieldParams(lam=0.5)
    O = np.array([[0.0, 0.0]])
    on = obstacle_field(np.array([0.5, 0.0]), O, None, params)
    assert np.allclose(on, [0.0, 1.0])  # M = 90° rotation: counter-clockwise
    outside = obstacle_field(np.array([2.0, 0.0]), O, None, params)
    inside = obstacle_field(np.array([0.2, 0.0]), O, None, params)
    assert outside[0] < 0 < inside[0]


def test_odd_dimension_needs_M():
    with pytest.raises(ParameterError, match="M"):
        obstacle_field(np.zeros(3), np.ones((1, 3)), None, FieldParams())


def test_circulation_does_not_depend_on_the_scale_of_M():
    # Issue 14 item 7: M = 1e-13·R is valid (skew, nonzero); T_O/‖T_O‖ is the same
    # direction as for R, so the field must circulate the same way.
    p = np.array([0.2, 0.0])
    O = np.array([[0.0, 0.0]])
    R = np.array([[0.0, -1.0], [1.0, 0.0]])
    ref = obstacle_field(p, O, None, FieldParams(M=R))
    for scale in (1e-13, 1e-200, 1e100):
        Psi = obstacle_field(p, O, None, FieldParams(M=scale * R))
        assert np.allclose(Psi, ref, atol=1e-12), (scale, Psi, ref)
    assert abs(ref[1]) > 0.5
