"""Smooth distance D^h (spec §2): Lemma 1, derivatives, log-domain robustness."""

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flightvf.smooth_distance import euclidean_distance, smooth_distance

DIMS = st.sampled_from([2, 3, 4, 6])
SETTINGS = settings(max_examples=30, deadline=None, derandomize=True)


def point_cloud(n, seed, N=None, scale=1.0):
    rng = np.random.default_rng(seed)
    N = N or int(rng.integers(1, 60))
    return rng.normal(size=(N, n)) * scale, rng.normal(size=(N, n)), rng


@SETTINGS
@given(n=DIMS, seed=st.integers(0, 10_000), h=st.floats(0.01, 2.0))
def test_lemma_1_bounds(n, seed, h):
    O, _, rng = point_cloud(n, seed)
    P = rng.normal(size=(6, n)) * 2.0
    sd = smooth_distance(P, O, h)
    D_O = 0.5 * np.min(np.sum((P[:, None] - O[None]) ** 2, axis=2), axis=1)
    assert np.allclose(sd.D_O, D_O)
    assert np.all(sd.D_h >= 0.0) and np.all(sd.D_h <= sd.D_O)
    # D^h = D_O·S^(−h) with S ∈ [1, N]: D^h ≥ D_O·N^(−h).
    assert np.all(sd.D_h >= D_O * O.shape[0] ** (-h) * (1 - 1e-12))


@SETTINGS
@given(n=DIMS, seed=st.integers(0, 10_000))
def test_lemma_1_convergence_as_h_to_zero(n, seed):
    O, _, rng = point_cloud(n, seed)
    p = rng.normal(size=n) * 2.0
    D_O = smooth_distance(p, O, 1.0).D_O
    errors = [D_O - smooth_distance(p, O, h).D_h for h in (1.0, 0.3, 0.1, 0.03, 0.01, 0.001)]
    assert all(e >= 0 for e in errors)
    assert all(b <= a * (1 + 1e-9) + 1e-300 for a, b in zip(errors, errors[1:]))
    assert errors[-1] <= D_O * (1 - O.shape[0] ** (-0.001)) * (1 + 1e-9)


def test_matches_the_direct_formula_where_it_does_not_overflow():
    O, V, rng = point_cloud(3, 7, N=25)
    p = rng.normal(size=3)
    for h in (0.5, 1.0, 2.0):
        d = 0.5 * np.sum((p - O) ** 2, axis=1)
        assert smooth_distance(p, O, h).D_h == pytest.approx(
            np.sum(d ** (-1 / h)) ** (-h), rel=1e-12
        )


@SETTINGS
@given(n=DIMS, seed=st.integers(0, 10_000), h=st.floats(0.05, 2.0))
def test_gradient_and_time_derivative_match_finite_differences(n, seed, h):
    O, V, rng = point_cloud(n, seed)
    p = rng.normal(size=n) * 1.5
    sd = smooth_distance(p, O, h, V)
    assert np.allclose(sd.witness, p - sd.grad)
    scale = sd.D_h
    eps = 1e-6 * max(1.0, np.linalg.norm(p))
    fd_grad = np.array(
        [
            (smooth_distance(p + eps * e, O, h).D_h - smooth_distance(p - eps * e, O, h).D_h)
            / (2 * eps)
            for e in np.eye(n)
        ]
    )
    tol = 1e-5 * (scale / np.sqrt(scale + 1e-300) + np.linalg.norm(sd.grad)) + 1e-9
    assert np.allclose(sd.grad, fd_grad, atol=tol)
    dt = 1e-6
    fd_t = (smooth_distance(p, O + dt * V, h).D_h - smooth_distance(p, O - dt * V, h).D_h) / (
        2 * dt
    )
    assert sd.dD_dt == pytest.approx(fd_t, abs=1e-5 * (abs(fd_t) + np.linalg.norm(sd.grad)) + 1e-9)


@SETTINGS
@given(n=DIMS, seed=st.integers(0, 10_000), h=st.floats(0.01, 2.0))
def test_vectorised_equals_single(n, seed, h):
    O, V, rng = point_cloud(n, seed)
    P = rng.normal(size=(7, n))
    sd = smooth_distance(P, O, h, V)
    for k, p in enumerate(P):
        one = smooth_distance(p, O, h, V)
        assert one.D_h == pytest.approx(sd.D_h[k], rel=1e-12, abs=1e-300)
        assert np.allclose(one.grad, sd.grad[k], rtol=1e-9, atol=1e-12)
        assert one.dD_dt == pytest.approx(sd.dD_dt[k], rel=1e-9, abs=1e-12)
        assert one.nearest == sd.nearest[k]


def test_single_point_reduces_to_the_half_squared_distance():
    o = np.array([[1.0, 2.0, 3.0]])
    p = np.array([0.0, 0.5, 1.0])
    sd = smooth_distance(p, o, 0.2, np.array([[0.1, 0.0, -0.2]]))
    assert sd.D_h == pytest.approx(0.5 * np.sum((p - o[0]) ** 2))
    assert np.allclose(sd.grad, p - o[0]) and np.allclose(sd.witness, o[0])
    assert sd.dD_dt == pytest.approx(-(p - o[0]) @ [0.1, 0.0, -0.2])


def _finite(sd):
    return all(np.all(np.isfinite(x)) for x in (sd.D_h, sd.grad, sd.dD_dt, sd.witness))


@pytest.mark.parametrize("h", [0.01, 0.05, 0.2, 1.0, 2.0])
@pytest.mark.parametrize("scale", [1e-6, 1e-3, 1.0, 1e3])
def test_robust_over_distances_and_h(h, scale):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with np.errstate(over="raise", invalid="raise", divide="raise"):
            O, V, rng = point_cloud(3, 1, N=200, scale=scale)
            P = np.vstack([rng.normal(size=(5, 3)) * scale, O[:3], O[:1] * 0.5 + O[1:2] * 0.5])
            for sd in [smooth_distance(P, O, h, V)] + [smooth_distance(p, O, h, V) for p in P]:
                assert _finite(sd)
                assert np.all(sd.D_h >= 0) and np.all(sd.D_h <= sd.D_O)


def test_at_an_obstacle_point_and_equidistant():
    O = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    V = np.ones_like(O)
    sd = smooth_distance(O[1], O, 0.2, V)
    assert sd.D_h == 0.0 and np.allclose(sd.grad, 0.0) and _finite(sd)
    sym = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    sd = smooth_distance(np.zeros(2), sym, 0.2, V[:1].repeat(4, 0))
    assert np.allclose(sd.grad, 0.0, atol=1e-15) and sd.D_h == pytest.approx(0.5 * 4**-0.2)
    mid = smooth_distance(np.array([0.5, 0.0]), O[:2], 0.2)
    assert mid.grad[0] == pytest.approx(0.0, abs=1e-15) and _finite(mid)


def test_many_points():
    O, V, rng = point_cloud(3, 3, N=100_000)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sd = smooth_distance(rng.normal(size=3), O, 0.2, V)
        assert _finite(sd) and 0.0 <= sd.D_h <= sd.D_O
        sd = smooth_distance(rng.normal(size=(3, 3)), O, 0.013, V)
        assert _finite(sd) and np.all(sd.D_h <= sd.D_O)


def test_euclidean_distance_is_the_nearest_point():
    O, _, rng = point_cloud(4, 9, N=50)
    P = rng.normal(size=(10, 4))
    eu = euclidean_distance(P, O)
    brute = np.linalg.norm(P[:, None] - O[None], axis=2)
    assert np.allclose(eu.distance, brute.min(axis=1))
    assert np.array_equal(eu.index, brute.argmin(axis=1)) and np.allclose(eu.witness, O[eu.index])
    one = euclidean_distance(P[0], O)
    assert one.distance == pytest.approx(eu.distance[0]) and one.index == eu.index[0]


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="empty"):
        smooth_distance(np.zeros(2), np.zeros((0, 2)), 0.2)
    with pytest.raises(ValueError, match="shape"):
        smooth_distance(np.zeros(2), np.zeros((3, 3)), 0.2)
    with pytest.raises(ValueError, match="h"):
        smooth_distance(np.zeros(2), np.zeros((3, 2)), 0.0)


@pytest.mark.parametrize("far", [2e154, 1e200, 1e300])
def test_points_beyond_the_square_root_of_the_largest_float_are_finite(far):
    # Issue 14 item 7: ‖p − o‖² overflows for ‖p − o‖ ≳ 1.3e154.
    p = np.array([0.0, 0.0, 0.0])
    for O in (np.array([[far, 0.0, 0.0]]), np.array([[far, 0.0, 0.0], [0.0, -far, far]])):
        V = np.ones_like(O)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            with np.errstate(over="raise", invalid="raise", divide="raise"):
                for sd in (smooth_distance(p, O, 0.2, V), smooth_distance(p[None], O, 0.2, V)):
                    assert _finite(sd) and np.all(np.isfinite(sd.D_O))
                    assert float(np.squeeze(sd.D_h)) <= float(np.squeeze(sd.D_O))
                    assert float(np.squeeze(sd.D_h)) > 1e300


def test_euclidean_distance_to_points_beyond_1e154_is_finite_and_exact():
    # The baseline's nearest point: ‖p − o‖² overflowed (RuntimeWarning, inf distance).
    p = np.array([0.0, 0.0])
    O = np.array([[3e154, 4e154], [1e200, 0.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with np.errstate(over="raise", invalid="raise"):
            one = euclidean_distance(p, O)
            many = euclidean_distance(p[None], O)
    assert one.index == 0 and one.distance == pytest.approx(5e154, rel=1e-15)
    assert many.index[0] == 0 and many.distance[0] == pytest.approx(5e154, rel=1e-15)
