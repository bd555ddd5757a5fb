"""Rigid-body tracks: the paper's rotating square, a tumbling 3-D body, and the consistency
of the rotation filter."""

import numpy as np
import pytest
from scipy.stats import chi2

from flightvf.estimation import (
    KinematicModel,
    ObstacleTracker,
    RotationTrack,
    TrackerConfig,
    steady_state_error,
)
from flightvf.estimation import rotations as so
from flightvf.geometry import Box, Motion, Obstacle

DT = 0.01
SIG_P, SIG_TH = 0.005, 0.01


def _paper_square():
    # spec §4, 2-D dynamic: side 0.8 m centred at (cos(-t/5), sin(-t/5)), yaw = t
    motion = Motion(amplitude=(1.0, 1.0), omega=(-0.2, -0.2), phase=(np.pi / 2, 0.0), yaw_rate=1.0)
    return Obstacle("square", Box((0.8, 0.8)), motion, spacing=0.05)


def test_paper_square_rotating_at_1_rad_s_gets_correct_surface_velocities():
    obs = _paper_square()
    q_lin, q_om = 0.05, 0.05
    cfg = TrackerConfig(
        dimension=2,
        q=q_lin,
        sigma=SIG_P,
        q_omega=q_om,
        sigma_theta=SIG_TH,
        bodies={"square": obs.body_points},
    )
    tr = ObstacleTracker(cfg)
    rng = np.random.default_rng(0)
    errs, errs_translation_only, nees = [], [], []
    for k in range(800):
        t = k * DT
        c = obs.motion.center(t) + SIG_P * rng.standard_normal(2)
        yaw = obs.motion.yaw(t) + SIG_TH * rng.standard_normal()
        assert tr.update_pose(t, "square", c, so.yaw_to_quat(yaw)).accepted == 1
        if t < 3.0:
            continue
        e = tr.estimate(t)
        pts, vel = obs.sample(t)
        np.testing.assert_allclose(e.points, pts, atol=0.05)
        err = e.velocities - vel
        errs.append(err)
        errs_translation_only.append(tr.bodies["square"].state(t)["velocity"] - vel)
        C = e.velocity_cov
        nees.append(np.einsum("mi,mi->m", err, np.linalg.solve(C, err[..., None])[..., 0]))
    errs = np.array(errs)
    rms = np.sqrt(np.mean(np.sum(errs**2, axis=-1)))
    # bound from the noise: centre velocity (2 axes, CV on a 0.04 m/s² orbit) plus
    # lever arm times the angular-rate error (the 2-D rotation filter is CV on the angle)
    Sv, bv = steady_state_error(KinematicModel(2, q_lin), DT, SIG_P, accel=0.04)
    Sw, _ = steady_state_error(KinematicModel(2, q_om), DT, SIG_TH)
    r2 = np.mean(np.sum(obs.body_points**2, axis=1))
    bound = np.sqrt(2 * (Sv[1, 1] + bv[1] ** 2) + r2 * Sw[1, 1])
    assert rms < 1.3 * bound, (rms, bound)
    assert rms > 0.5 * bound  # the bound is the right size, not just loose
    # a translation-only model is wrong by ω × r: up to 0.57 m/s at the corners
    rms_t = np.sqrt(np.mean(np.sum(np.array(errs_translation_only) ** 2, axis=-1)))
    assert rms_t > 0.3 and rms < 0.1 * rms_t
    # the point velocity covariances are not overconfident (mean NEES below n = 2: the
    # truth here has no process noise, so a filter with q > 0 is conservative)
    assert 0.1 < np.mean(nees) < 2.0


def test_tumbling_3d_body_angular_velocity_and_surface_velocities():
    rng = np.random.default_rng(1)
    omega = np.array([0.3, -0.5, 1.0])
    v = np.array([0.2, 0.1, 0.0])
    body = np.array(
        [[sx, sy, sz] for sx in (-0.2, 0.2) for sy in (-0.2, 0.2) for sz in (-0.2, 0.2)]
    )
    q_lin, q_om = 0.01, 0.05
    cfg = TrackerConfig(
        dimension=3, q=q_lin, sigma=SIG_P, q_omega=q_om, sigma_theta=SIG_TH, bodies={7: body}
    )
    tr = ObstacleTracker(cfg)
    R0 = so.exp_map(np.array([0.5, 0.2, -0.3]))
    errs = []
    for k in range(600):
        t = k * DT
        R = so.exp_map(omega * t) @ R0
        Rm = so.exp_map(SIG_TH * rng.standard_normal(3)) @ R
        qm = so.matrix_to_quat(Rm) * rng.choice([-1.0, 1.0])  # q and -q are the same pose
        c = v * t + SIG_P * rng.standard_normal(3)
        assert tr.update_pose(t, 7, c, qm).accepted == 1
        if t < 3.0:
            continue
        e = tr.estimate(t)
        a = body @ R.T
        true_vel = v + np.cross(omega, a)
        np.testing.assert_allclose(e.points, v * t + a, atol=0.03)
        errs.append(e.velocities - true_vel)
    st = tr.bodies[7].state(t)
    P_om = tr.bodies[7].rotation.predicted(t)[2][3:, 3:]
    d2 = (st["omega"] - omega) @ np.linalg.solve(P_om, st["omega"] - omega)
    assert d2 < chi2.ppf(0.999, 3)
    Sv, _ = steady_state_error(KinematicModel(2, q_lin), DT, SIG_P)
    Sw, _ = steady_state_error(KinematicModel(2, q_om), DT, SIG_TH)
    r2 = np.mean(np.sum(body**2, axis=1))
    bound = np.sqrt(3 * Sv[1, 1] + 2 * r2 * Sw[1, 1])
    rms = np.sqrt(np.mean(np.sum(np.array(errs) ** 2, axis=-1)))
    assert 0.5 * bound < rms < 1.3 * bound, (rms, bound)


def test_rotation_filter_nees_over_monte_carlo_runs():
    """Truth: ω a random walk (white angular acceleration q_ω), R integrated finely."""
    rng = np.random.default_rng(2)
    M, K, q_om, sw0 = 40, 120, 0.5, 1.0
    lo, hi = chi2.ppf([0.025, 0.975], 6 * M) / M
    anees = []
    R = [so.exp_map(rng.normal(size=3)) for _ in range(M)]
    w = [sw0 * rng.standard_normal(3) for _ in range(M)]
    tracks = []
    t = 0.0
    for step in range(K):
        if step:
            dt = rng.uniform(0.005, 0.03)
            t += dt
            for m in range(M):
                for _ in range(5):  # Euler–Maruyama on ω, exact rotation per sub-step
                    h = dt / 5
                    w_new = w[m] + np.sqrt(q_om * h) * rng.standard_normal(3)
                    R[m] = so.exp_map(0.5 * (w[m] + w_new) * h) @ R[m]
                    w[m] = w_new
        nees = []
        for m in range(M):
            Rm = so.exp_map(SIG_TH * rng.standard_normal(3)) @ R[m]
            if step == 0:
                tracks.append(RotationTrack(t, Rm, q_om, SIG_TH, sw0))
            else:
                tracks[m].update(t, Rm)
            tr = tracks[m]
            err = np.concatenate([so.log_map(R[m] @ tr.R.T), w[m] - tr.omega])
            nees.append(err @ np.linalg.solve(tr.P, err))
        anees.append(np.mean(nees))
    anees = np.array(anees[10:])
    inside = np.mean((anees > lo) & (anees < hi))
    assert inside > 0.85, (inside, anees.mean())
    assert abs(anees.mean() - 6) < 0.6


def test_body_without_registered_points_is_its_origin_and_points_can_be_registered_later():
    tr = ObstacleTracker(dimension=3)
    tr.update_pose(0.0, "b", [1.0, 2.0, 3.0], [0, 0, 0, 1])
    np.testing.assert_allclose(tr.estimate(0.0).points, [[1.0, 2.0, 3.0]])
    tr.register_body("b", np.array([[0.1, 0, 0], [0, 0.1, 0]]))
    e = tr.estimate(0.0)
    np.testing.assert_allclose(e.points, [[1.1, 2, 3], [1, 2.1, 3]])
    with pytest.raises(ValueError, match="body_points"):
        tr.register_body("b", np.zeros((2, 2)))


def _turning_poses(rng: np.random.Generator, n: int, steps: int):
    """(t, centre, quaternion) of a body drifting and turning (yaw, and in 3-D a slow roll
    and pitch), with a little noise: ``steps`` poses DT apart."""
    for k in range(steps):
        t = k * DT
        yaw = 0.8 * t + 0.01 * rng.standard_normal()
        if n == 2:
            q = so.yaw_to_quat(yaw)
        else:
            q = so.matrix_to_quat(so.exp_map(np.array([0.2 * t, -0.1 * t, yaw])))
        c = np.r_[0.3 * t, np.sin(t), 0.1 * t][:n] + 0.005 * rng.standard_normal(n)
        yield t, c, q


@pytest.mark.parametrize("n", [2, 3])
def test_position_covariance_is_the_point_block_of_the_joint_one(n):
    """``with_cov="position"`` (what the commander's vehicle margin reads every tick) in
    closed form, Pc_pp + L P_θθ Lᵀ, is the point block of the full J Σ Jᵀ (the
    reference), for a body tracked through turns and extrapolated ahead of its data."""
    rng = np.random.default_rng(n)
    body = rng.uniform(-0.4, 0.4, size=(40, n))
    tr = ObstacleTracker(TrackerConfig(dimension=n, bodies={"b": body}))
    for t, c, q in _turning_poses(rng, n, 120):
        assert tr.update_pose(t, "b", c, q).accepted == 1
    track = tr.bodies["b"]
    for t in (track.t, track.t + 0.013, track.t + 0.4):
        p_full, v_full, full = track.estimate(t, True)
        p, v, pos = track.estimate(t, "position")
        np.testing.assert_array_equal(p, p_full)
        np.testing.assert_array_equal(v, v_full)
        assert pos.shape == (len(body), n, n)
        np.testing.assert_allclose(pos, full[:, :n, :n], rtol=1e-12, atol=1e-15)
        e = tr.estimate(t, with_cov="position")
        np.testing.assert_allclose(e.pos_cov, tr.estimate(t).cov[:, :n, :n], rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("n", [2, 3])
def test_speed_gate_reads_the_estimate_at_the_track_time(n):
    """The tracker's speed gate after each pose (max_point_speed2, from the state) is the
    largest squared point speed of ``estimate(t)`` at the track's time, exactly; and a
    pose gated then taken at one t predicts the rotation once, with the same result."""
    rng = np.random.default_rng(10 + n)
    body = rng.uniform(-0.5, 0.5, size=(60, n))
    tr = ObstacleTracker(TrackerConfig(dimension=n, bodies={"b": body}))
    accepted = 0
    for t, c, q in _turning_poses(rng, n, 80):
        accepted += tr.update_pose(t, "b", c, q).accepted
        track = tr.bodies["b"]
        _, vel, _ = track.estimate(track.t, with_cov=False)
        assert track.max_point_speed2() == np.einsum("ma,ma->m", vel, vel).max()
    assert accepted >= 70
    rot = track.rotation
    t1 = track.t + 0.03
    first = rot.predicted(t1)
    fresh = rot._predict(t1)
    for a, b in zip(first, rot.predicted(t1)):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(first, fresh):
        np.testing.assert_array_equal(a, b)
