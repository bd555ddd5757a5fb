"""Kinematic models: the discretisation, filterpy's Q, the steady-state error formulas."""

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise

from flightvf.estimation import KinematicModel, steady_state_error, tune_q, velocity_error_bound
from flightvf.estimation import rotations as so


@pytest.mark.parametrize("order", [2, 3])
def test_closed_form_Q_is_filterpys_continuous_white_noise(order):
    m = KinematicModel(order, q=0.7)
    dts = np.array([1e-3, 0.01, 0.037, 0.5])
    for dt, Qb in zip(dts, m.Q1_batch(dts)):
        ref = Q_continuous_white_noise(order, dt=dt, spectral_density=0.7)
        np.testing.assert_allclose(Qb, ref, rtol=1e-12)
        np.testing.assert_allclose(m.Q1(dt), ref, rtol=1e-12)
        np.testing.assert_allclose(m.Q1_filterpy(dt), ref, rtol=1e-12)
        np.testing.assert_allclose(m.F1(dt), m.F1_batch(np.array([dt]))[0], rtol=1e-15)


@pytest.mark.parametrize("order", [2, 3])
def test_discretisation_composes_so_irregular_steps_are_exact(order):
    m = KinematicModel(order, q=2.0)
    a, b = 0.013, 0.029
    np.testing.assert_allclose(m.F1(a) @ m.F1(b), m.F1(a + b), atol=1e-15)
    composed = m.F1(b) @ m.Q1(a) @ m.F1(b).T + m.Q1(b)
    np.testing.assert_allclose(composed, m.Q1(a + b), rtol=1e-12, atol=1e-18)


def test_full_state_is_ordered_by_derivative():
    m = KinematicModel(2, q=1.0)
    F = m.F(0.1, 3)
    x = np.array([1.0, 2.0, 3.0, 0.5, -1.0, 2.0])
    np.testing.assert_allclose(F @ x, [1.05, 1.9, 3.2, 0.5, -1.0, 2.0])
    np.testing.assert_array_equal(m.H(3) @ x, x[:3])


def test_invalid_models_are_refused():
    with pytest.raises(ValueError, match="order"):
        KinematicModel(4, 1.0)
    with pytest.raises(ValueError, match="q"):
        KinematicModel(2, float("nan"))
    with pytest.raises(ValueError, match="model"):
        KinematicModel.named("singer", 1.0)


def test_steady_state_bias_grows_with_acceleration_and_shrinks_with_q():
    m_lo, m_hi = KinematicModel(2, 0.1), KinematicModel(2, 10.0)
    _, b1 = steady_state_error(m_lo, 0.01, 0.01, accel=1.0)
    _, b2 = steady_state_error(m_lo, 0.01, 0.01, accel=2.0)
    _, b3 = steady_state_error(m_hi, 0.01, 0.01, accel=1.0)
    assert b2[1] == pytest.approx(2 * b1[1])
    assert 0 < b3[1] < b1[1]
    # a CA model has no lag on a constant acceleration
    _, bca = steady_state_error(KinematicModel(3, 1.0), 0.01, 0.01, accel=1.0)
    np.testing.assert_allclose(bca, 0.0, atol=1e-15)


def test_tune_q_minimises_the_velocity_error():
    dt, sigma, a = 0.01, 0.005, 0.6
    q = tune_q(dt, sigma, a)
    best = velocity_error_bound(KinematicModel(2, q), dt, sigma, accel=a)
    for f in (0.3, 3.0):
        assert velocity_error_bound(KinematicModel(2, q * f), dt, sigma, accel=a) > best


def test_rotation_maps_round_trip_and_jacobian():
    rng = np.random.default_rng(3)
    for _ in range(20):
        phi = rng.normal(size=3) * 1.2
        if np.linalg.norm(phi) > 3.0:
            continue
        R = so.exp_map(phi)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(so.log_map(R), phi, atol=1e-9)
        np.testing.assert_allclose(so.quat_to_matrix(so.matrix_to_quat(R)), R, atol=1e-12)
        # Exp(φ + δ) ≈ Exp(J_l δ) Exp(φ)
        d = rng.normal(size=3) * 1e-6
        lhs = so.log_map(so.exp_map(phi + d) @ R.T)
        np.testing.assert_allclose(lhs, so.left_jacobian(phi) @ d, atol=1e-11)
    # near π the log still finds the axis
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    np.testing.assert_allclose(
        so.log_map(so.exp_map(axis * (np.pi - 1e-6))), axis * (np.pi - 1e-6), atol=1e-5
    )
    # 2-D: yaw from a quaternion about z
    R2 = so.quat_to_rotation(so.yaw_to_quat(2.5), 2)
    assert so.log_map(R2)[0] == pytest.approx(2.5)


def test_lever_is_the_derivative_of_a_small_rotation():
    a = np.array([[0.3, -0.2, 0.5], [1.0, 0.0, 0.0]])
    L = so.lever(a)
    phi = np.array([1e-7, -2e-7, 3e-7])
    for i in range(2):
        moved = so.exp_map(phi) @ a[i] - a[i]
        np.testing.assert_allclose(moved, L[i] @ phi, atol=1e-13)
    a2 = np.array([[0.4, 0.4]])
    moved2 = so.exp_map(np.array([1e-7])) @ a2[0] - a2[0]
    np.testing.assert_allclose(moved2, (so.lever(a2)[0] @ [1e-7]), atol=1e-13)
