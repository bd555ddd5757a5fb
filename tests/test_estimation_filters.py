"""Point filters against synthetic truth: accuracy bounds derived from the noise, and
consistency (NEES inside the χ² 95 % interval over Monte Carlo runs)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2

from flightvf.estimation import (
    KinematicModel,
    ObstacleTracker,
    TrackerConfig,
    steady_state_error,
    tune_q,
    velocity_error_bound,
)

DT, SIGMA = 0.01, 0.01


def _run(tracker, times, truth_pos, rng, sigma=SIGMA):
    """Feed noisy positions; return posterior (points, velocities, cov) per step."""
    M = truth_pos.shape[1]
    ids = list(range(M))
    out_p, out_v, out_c = [], [], []
    for k, t in enumerate(times):
        z = truth_pos[k] + sigma * rng.standard_normal(truth_pos[k].shape)
        tracker.update_points(t, ids, z)
        e = tracker.estimate(t)
        out_p.append(e.points)
        out_v.append(e.velocities)
        out_c.append(e.cov)
    return np.array(out_p), np.array(out_v), np.array(out_c)


@pytest.mark.parametrize("batched,M", [(True, 40), (False, 6)])
def test_constant_velocity_rmse_matches_the_steady_state_bound(batched, M):
    rng = np.random.default_rng(1)
    q = 0.5
    tr = ObstacleTracker(dimension=3, q=q, sigma=SIGMA, batched=batched)
    times = np.arange(400) * DT
    p0 = rng.uniform(-2, 2, size=(M, 3))
    v = rng.uniform(-1, 1, size=(M, 3))
    truth = p0[None] + times[:, None, None] * v[None]
    _, vel, _ = _run(tr, times, truth, rng)
    err = (vel - v[None])[100:]  # after 1 s: ~10 filter time constants
    rmse = np.sqrt(np.mean(err**2))
    bound = velocity_error_bound(KinematicModel(2, q), DT, SIGMA)
    assert 0.85 * bound < rmse < 1.15 * bound, (rmse, bound)


def test_constant_turn_error_is_the_predicted_noise_plus_lag():
    """A 2-D turn (radius 0.5 m, 1 m/s: 2 m/s² centripetal) with q tuned for it."""
    rng = np.random.default_rng(2)
    r, speed = 0.5, 1.0
    w = speed / r
    accel = speed**2 / r
    q = tune_q(DT, SIGMA, accel)
    M = 30
    tr = ObstacleTracker(dimension=2, q=q, sigma=SIGMA)
    times = np.arange(600) * DT
    ph = rng.uniform(0, 2 * np.pi, M)
    ang = w * times[:, None] + ph[None]
    truth = r * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    vtrue = r * w * np.stack([-np.sin(ang), np.cos(ang)], axis=-1)
    _, vel, _ = _run(tr, times, truth, rng)
    e = (vel - vtrue)[100:]
    rms_norm = np.sqrt(np.mean(np.sum(e**2, axis=-1)))
    Sigma, bias = steady_state_error(KinematicModel(2, q), DT, SIGMA, accel=accel)
    bound = np.sqrt(2 * Sigma[1, 1] + bias[1] ** 2)
    assert 0.75 * bound < rms_norm < 1.2 * bound, (rms_norm, bound)
    # the tuned CV filter is far better than a sluggish one on the same turn
    slow = ObstacleTracker(dimension=2, q=q / 1000, sigma=SIGMA)
    _, vel_s, _ = _run(slow, times, truth, np.random.default_rng(2))
    assert np.sqrt(np.mean(np.sum((vel_s - vtrue)[100:] ** 2, axis=-1))) > 2 * rms_norm


def test_accelerating_target_ca_is_unbiased_and_cv_lags_as_predicted():
    rng = np.random.default_rng(4)
    M = 40
    a = np.array([1.0, 0.0, -0.5])
    times = np.arange(500) * DT
    p0 = rng.uniform(-1, 1, size=(M, 3))
    truth = p0[None] + 0.5 * times[:, None, None] ** 2 * a
    vtrue = times[:, None, None] * a * np.ones((1, M, 1))

    q_ca = 1.0
    ca = ObstacleTracker(dimension=3, model="ca", q=q_ca, sigma=SIGMA)
    _, vel, _ = _run(ca, times, truth, rng)
    err = (vel - vtrue)[150:]
    assert np.abs(err.mean(axis=(0, 1))).max() < 0.1 * np.sqrt(np.mean(err**2))
    bound = velocity_error_bound(KinematicModel(3, q_ca), DT, SIGMA)
    assert 0.85 * bound < np.sqrt(np.mean(err**2)) < 1.15 * bound

    q_cv = 0.5
    cv = ObstacleTracker(dimension=3, model="cv", q=q_cv, sigma=SIGMA)
    _, vel_cv, _ = _run(cv, times, truth, rng)
    lag = (vel_cv - vtrue)[150:].mean(axis=(0, 1))
    _, bias = steady_state_error(KinematicModel(2, q_cv), DT, SIGMA, accel=1.0)
    # the CV filter lags by bias(a) along each axis: e = x_true - x_hat > 0 for a > 0
    np.testing.assert_allclose(-lag, bias[1] * a, rtol=0.1, atol=0.01 * bias[1])


def _nees_fractions(order, q_filter, q_true, batched, M, K, seed):
    """Monte Carlo runs (one point track per run) on truth drawn from the model itself,
    at irregular steps. Returns (fraction of steps with ANEES in the 95 % interval,
    mean ANEES, dof)."""
    rng = np.random.default_rng(seed)
    n, k = 3, order
    sv0, sa0 = 1.0, 2.0
    cfg = TrackerConfig(
        dimension=n,
        model={2: "cv", 3: "ca"}[order],
        q=q_filter,
        sigma=SIGMA,
        sigma_v0=sv0,
        sigma_a0=sa0,
        batched=batched,
        gate_probability=1.0,
    )
    tr = ObstacleTracker(cfg)
    true_model = KinematicModel(order, q_true)
    x = np.zeros((M, n, k))  # truth drawn from the filter's prior
    x[:, :, 0] = rng.uniform(-1, 1, (M, n))
    x[:, :, 1] = sv0 * rng.standard_normal((M, n))
    if k == 3:
        x[:, :, 2] = sa0 * rng.standard_normal((M, n))
    ids = list(range(M))
    dof = 2 * n
    nees = []
    t = 0.0
    for step in range(K):
        if step:
            dt = rng.uniform(0.005, 0.03)
            t += dt
            F = true_model.F1(dt)
            L = np.linalg.cholesky(true_model.Q1(dt))
            x = x @ F.T + rng.standard_normal((M, n, k)) @ L.T
        z = x[:, :, 0] + SIGMA * rng.standard_normal((M, n))
        tr.update_points(t, ids, z)
        e = tr.estimate(t)
        err = np.concatenate([x[:, :, 0] - e.points, x[:, :, 1] - e.velocities], axis=1)
        nees.append(np.einsum("mi,mi->m", err, np.linalg.solve(e.cov, err[..., None])[..., 0]))
    anees = np.array(nees)[10:].mean(axis=1)
    lo, hi = chi2.ppf([0.025, 0.975], M * dof) / M
    return np.mean((anees > lo) & (anees < hi)), anees.mean(), dof


@pytest.mark.parametrize(
    "order,batched,M,K", [(2, True, 100, 300), (3, True, 100, 300), (2, False, 25, 150)]
)
def test_nees_is_inside_the_chi2_interval(order, batched, M, K):
    q = 1.0 if order == 2 else 5.0
    inside, mean, dof = _nees_fractions(order, q, q, batched, M, K, seed=10 + order)
    assert inside > 0.88, (inside, mean)
    assert abs(mean - dof) < 0.1 * dof


def test_nees_detects_over_and_underconfident_filters():
    # q 100x too small: the filter believes the target is smoother than it is
    inside, mean, dof = _nees_fractions(2, 0.01, 1.0, True, 100, 200, seed=7)
    assert inside < 0.3 and mean > 1.5 * dof
    # q 10x too large: covariances too big, NEES below the interval
    inside, mean, dof = _nees_fractions(2, 10.0, 1.0, True, 100, 200, seed=7)
    assert inside < 0.3 and mean < 0.8 * dof


def test_batched_and_filterpy_backends_agree_with_dropouts():
    rng = np.random.default_rng(5)
    kw = dict(dimension=3, q=0.8, sigma=0.02, max_silence=10.0)
    a, b = ObstacleTracker(batched=True, **kw), ObstacleTracker(batched=False, **kw)
    t = 0.0
    for _ in range(120):
        t += rng.uniform(0.005, 0.04)
        ids = [i for i in range(8) if rng.random() > 0.3]  # each point misses ~30 % of frames
        z = rng.normal(size=(len(ids), 3)) * 0.02 + np.array(ids)[:, None] * 0.1 + 0.3 * t
        a.update_points(t, ids, z)
        b.update_points(t, ids, z)
    ea, eb = a.estimate(t + 0.05), b.estimate(t + 0.05)
    order = [eb.ids.index(i) for i in ea.ids]
    np.testing.assert_allclose(ea.points, eb.points[order], atol=1e-10)
    np.testing.assert_allclose(ea.velocities, eb.velocities[order], atol=1e-10)
    np.testing.assert_allclose(ea.cov, eb.cov[order], atol=1e-12)
    assert a.stats == b.stats


@settings(max_examples=60, deadline=None)
@given(
    st.sampled_from(["cv", "ca"]),
    st.integers(2, 3),
    st.integers(1, 30),
    st.integers(0, 2**31 - 1),
    st.floats(-0.05, 0.5),
    st.booleans(),
)
def test_compiled_batched_estimate_equals_the_numpy_reference(model, n, M, seed, ahead, mixed):
    """BatchedPointTracks.estimate's compiled pass gives the numpy path's numbers: tracks
    updated together (one dt) or at different times (a dt per row), ahead of the newest
    data or behind it (no process noise backwards), with the joint covariance, its
    position block only, or none."""
    from flightvf.estimation import BatchedPointTracks

    rng = np.random.default_rng(seed)
    km = KinematicModel.named(model, float(rng.uniform(0.1, 5.0)))
    tr = BatchedPointTracks(n, km, 0.01, 5.0, 10.0, 1e9, 5)
    ids = list(range(M))
    tr.initiate(0.0, ids, rng.normal(size=(M, n)))
    t = 0.0
    for _ in range(4):
        t += float(rng.uniform(0.01, 0.05))
        some = [i for i in ids if not mixed or rng.random() > 0.4] or ids[:1]
        tr.update(t, some, rng.normal(size=(len(some), n)) * 0.01 + 0.2 * t)
    for with_cov in (True, False, "position"):
        fast = tr.estimate(t + ahead, with_cov)
        ref = tr.estimate(t + ahead, with_cov, compiled=False)
        assert fast[0] == ref[0]
        for a, b in zip(fast[1:], ref[1:]):
            if b is None:
                assert a is None
                continue
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)
        assert fast[1].flags.c_contiguous and fast[2].flags.c_contiguous
        if with_cov == "position":
            assert fast[3].shape == (M, n, n) and fast[3].flags.c_contiguous
        # the tracker's ages from the same pass: t − the last times, to the bit
        with_ages = tr.estimate_ages(t + ahead, with_cov)
        np.testing.assert_array_equal(with_ages[4], (t + ahead) - ref[4])
        for a, b in zip(with_ages[1:4], fast[1:4]):
            np.testing.assert_array_equal(a, b)
    # a state that is not C-contiguous (the kernel's layout) is read through a copy
    tr.x = np.asfortranarray(tr.x)
    np.testing.assert_allclose(tr.estimate(t)[1], tr.estimate(t, compiled=False)[1], rtol=1e-12)


@settings(max_examples=80, deadline=None)
@given(
    st.sampled_from(["cv", "ca"]),
    st.integers(2, 3),
    st.integers(1, 40),
    st.integers(0, 2**31 - 1),
    st.booleans(),
    st.sampled_from([math.inf, 2.0, 0.3]),
)
def test_compiled_batched_update_equals_the_numpy_reference(model, n, M, seed, mixed, vmax):
    """BatchedPointTracks.update's compiled pass gives the numpy path's masks exactly
    and its states to rounding: tracks measured together (one dt) or at different times
    (a dt per row), outliers the gate refuses, updates the speed gate refuses, refusals
    in a row that restart a track, and a measurement of no time since the last one."""
    from flightvf.estimation import BatchedPointTracks

    rng = np.random.default_rng(seed)
    km = KinematicModel.named(model, float(rng.uniform(0.1, 5.0)))
    gate = float(chi2.ppf(0.99, n))
    fast = BatchedPointTracks(n, km, 0.01, 5.0, 10.0, gate, 2, max_speed=vmax)
    ref = BatchedPointTracks(n, km, 0.01, 5.0, 10.0, gate, 2, max_speed=vmax)
    ids = list(range(M))
    z0 = rng.normal(size=(M, n))
    fast.initiate(0.0, ids, z0)
    ref.initiate(0.0, ids, z0)
    t = 0.0
    seen = np.zeros(3, dtype=int)
    for _ in range(6):
        t += float(rng.choice([0.0, rng.uniform(0.01, 0.05)]))
        some = [i for i in ids if not mixed or rng.random() > 0.4] or ids[:1]
        z = rng.normal(size=(len(some), n)) * 0.01 + 0.2 * t
        z[rng.random(len(some)) < 0.2] += rng.normal(size=n) * 3.0  # outliers
        a = fast.update(t, some, z)
        b = ref.update(t, some, z, compiled=False)
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
        seen += [int((~b[0]).sum()), int(b[1].sum()), int(b[2].sum())]
        for name in ("x", "P"):
            # To rounding of the array's scale: BLAS may fuse the numpy path's products,
            # and a CA track's acceleration (a second difference of positions over a
            # few 10 ms) carries that rounding ~1e3 times (1.6e-12 relative seen).
            want = getattr(ref, name)
            np.testing.assert_allclose(getattr(fast, name), want, rtol=1e-12,
                                       atol=1e-12 * float(np.abs(want).max()))  # fmt: skip
        np.testing.assert_array_equal(fast.t, ref.t)
        np.testing.assert_array_equal(fast.rejections, ref.rejections)
        assert fast.oldest() == ref.oldest()
        assert np.isfinite(fast.x).all() and np.isfinite(fast.P).all()
    assert seen.min() >= 0


def test_compiled_batched_update_exercises_every_branch():
    """The refusals of the property test do happen: gated, speed gated, restarted."""
    from flightvf.estimation import BatchedPointTracks

    km = KinematicModel.named("cv", 1.0)
    tracks = {c: BatchedPointTracks(3, km, 0.01, 5.0, 10.0, 16.0, 2, max_speed=2.0)
              for c in (True, False)}  # fmt: skip
    out = {}
    for c, tr in tracks.items():
        tr.initiate(0.0, [0, 1, 2], np.zeros((3, 3)))
        tr.update(0.02, [0, 1], np.array([[0.001, 0, 0], [0.0, 0, 0]]), compiled=c)
        # 1: far (gated); 2, never updated (its velocity prior wide): 0.3 m in 40 ms
        # passes the gate but makes a 7 m/s track (speed gated); twice: a restart
        z = np.array([[0.002, 0, 0], [50.0, 0, 0], [0.3, 0, 0]])
        first = tr.update(0.04, [0, 1, 2], z, compiled=c)
        second = tr.update(0.06, [0, 1, 2], z, compiled=c)
        out[c] = (first, second, tr.x.copy(), tr.P.copy())
    (f1, f2, fx, fP), (r1, r2, rx, rP) = out[True], out[False]
    for a, b in zip(f1 + f2, r1 + r2):
        np.testing.assert_array_equal(a, b)
    assert r1[0].tolist() == [True, False, False] and r1[2].tolist() == [False, False, True]
    assert r2[1].tolist() == [False, True, True]  # the second refusal in a row restarts
    np.testing.assert_allclose(fx, rx, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(fP, rP, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("batched", [True, False])
def test_position_only_estimate_is_the_position_block_of_the_joint_one(batched):
    """``estimate(t, with_cov="position")``: the same points and velocities, and the
    position block of the joint covariance as a C-contiguous (N, n, n) array, also with
    a rigid body's surface points after the point tracks."""
    rng = np.random.default_rng(3)
    body = rng.normal(size=(7, 3)) * 0.2
    tr = ObstacleTracker(dimension=3, q=0.5, sigma=0.02, batched=batched, bodies={"b": body})
    for k in range(5):
        t = 0.03 * k
        tr.update_points(t, list(range(6)), rng.normal(size=(6, 3)) * 0.02 + t)
        tr.update_pose(t + 0.01, "b", np.array([1.0, 0.0, 0.5]) + t, np.array([0, 0, 0, 1.0]))
    full, pos = tr.estimate(0.2), tr.estimate(0.2, with_cov="position")
    assert pos.cov is None and pos.pos_cov.flags.c_contiguous
    assert pos.ids == full.ids
    np.testing.assert_array_equal(pos.points, full.points)
    np.testing.assert_array_equal(pos.velocities, full.velocities)
    np.testing.assert_allclose(pos.position_cov, full.position_cov, rtol=1e-13, atol=1e-18)
    assert pos.position_cov.shape == (6 + 7, 3, 3)
    with pytest.raises(ValueError, match="with_cov"):
        tr.estimate(0.2, with_cov="velocity")
