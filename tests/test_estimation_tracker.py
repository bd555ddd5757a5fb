"""ObstacleTracker life cycle and robustness: coast, drop, re-acquire; bad measurements are
refused with a reason, counted, and change nothing."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flightvf.estimation import REASONS, ObstacleTracker, TrackerConfig
from flightvf.estimation import rotations as so

V = np.array([0.4, -0.3, 0.2])


def _feed(tr, t0, t1, ids=(0, 1, 2), rng=None, sigma=0.01, dt=0.01):
    rng = rng or np.random.default_rng(0)
    base = np.arange(len(ids))[:, None] * np.array([1.0, 0.0, 0.0])
    t = t0
    while t < t1 - 1e-12:
        z = base + V * t + sigma * rng.standard_normal((len(ids), 3))
        tr.update_points(t, list(ids), z)
        t = round(t + dt, 10)
    return t


def _state(tr, t):
    e = tr.estimate(t)
    return e.points.copy(), e.velocities.copy(), e.cov.copy()


@pytest.fixture(params=[True, False], ids=["batched", "filterpy"])
def tracker(request):
    tr = ObstacleTracker(dimension=3, q=0.5, sigma=0.01, batched=request.param, max_silence=0.5)
    _feed(tr, 0.0, 1.0)
    return tr


def test_oldest_track_time_follows_every_change_of_the_tracks(tracker):
    """The silence test reads the oldest track time kept at each change (measurements,
    new tracks, restarts, drops): it must be min(times) after each of them."""
    pts = tracker.points

    def check() -> None:
        times = pts.times()
        assert pts.oldest() == (times.min() if len(times) else np.inf)

    check()
    t = _feed(tracker, 1.0, 1.45, ids=(0, 1))  # point 2 falls behind
    check()
    assert pts.oldest() == pytest.approx(0.99)
    tracker.update_points(t, [7], np.array([[5.0, 5.0, 5.0]]))  # a new track
    check()
    for _ in range(6):  # far off its prediction: gated, then restarted
        t += 0.01
        tracker.update_points(t, [0], np.array([[40.0, 0.0, 0.0]]))
        check()
    tracker.estimate(t + 0.2)  # point 2 silent for > 0.5 s: dropped
    check()
    assert 2 not in tracker.track_ages(t + 0.2)
    pts.remove(list(pts.ids))
    check()


def test_outlier_is_gated_and_the_track_is_untouched(tracker):
    before = _state(tracker, 1.05)
    z = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]) + V * 1.0
    z[1] += [0.3, 0.0, 0.0]  # 30 sigma off
    rep = tracker.update_points(1.0, [0, 1, 2], z)
    assert rep.rejected == [(1, "gated")]
    assert tracker.stats["gated"] == 1
    after = _state(tracker, 1.05)
    np.testing.assert_array_equal(after[0][1], before[0][1])
    np.testing.assert_array_equal(after[2][1], before[2][1])
    assert not np.array_equal(after[0][0], before[0][0])  # the good ones were used


def test_nan_inf_and_bad_time_are_refused_and_lose_nothing(tracker):
    before = _state(tracker, 1.02)
    z = np.full((3, 3), np.nan)
    z[2] = [np.inf, 0, 0]
    rep = tracker.update_points(1.0, [0, 1, 2], z)
    assert sorted(r for _, r in rep.rejected) == ["non_finite"] * 3
    rep = tracker.update_points(float("nan"), [0], [[0.0, 0.0, 0.0]])
    assert rep.rejected == [(0, "non_finite_time")]
    for a, b in zip(before, _state(tracker, 1.02)):
        np.testing.assert_array_equal(a, b)
    assert tracker.stats["non_finite"] == 3 and tracker.stats["non_finite_time"] == 1
    assert tracker.rejections[-1].reason == "non_finite_time"


def test_out_of_order_and_duplicate_timestamps_are_refused(tracker):
    before = _state(tracker, 1.0)
    z = np.array([[0.0, 0.0, 0.0]]) + V * 0.5
    assert tracker.update_points(0.5, [0], z).rejected == [(0, "out_of_order")]
    last = 0.99
    z = np.array([[0.0, 0.0, 0.0]]) + V * last
    assert tracker.update_points(last, [0], z).rejected == [(0, "duplicate_timestamp")]
    # the same id twice in one call: the second copy is the duplicate
    z2 = np.array([[0.0, 0, 0], [0.0, 0, 0]]) + V * 1.0
    rep = tracker.update_points(1.0, [0, 0], z2)
    assert rep.accepted == 1 and rep.rejected == [(0, "duplicate_timestamp")]
    s = tracker.stats
    assert s["out_of_order"] == 1 and s["duplicate_timestamp"] == 2
    np.testing.assert_array_equal(_state(tracker, 1.0)[0][1:], before[0][1:])


def test_coasting_extrapolates_and_the_covariance_grows(tracker):
    t_last = 0.99
    ages = tracker.track_ages(1.2)
    assert ages == pytest.approx({0: 1.2 - t_last, 1: 1.2 - t_last, 2: 1.2 - t_last})
    sig = []
    for t in (1.0, 1.1, 1.2, 1.3, 1.4):
        e = tracker.estimate(t)
        # the error stays within the filter's own (growing) uncertainty
        sd = np.sqrt(np.diag(e.position_cov[0]))
        assert np.all(np.abs(e.points[0] - V * t) < 4 * sd)
        np.testing.assert_allclose(e.ages, t - t_last)
        sig.append(e.position_cov[0, 0, 0])
    assert np.all(np.diff(sig) > 0)
    # after a 0.41 s dropout the next measurement is accepted (the gate widened)
    rep = tracker.update_points(1.4, [0], (V * 1.4)[None])
    assert rep.accepted == 1 and not rep.rejected


def test_silent_tracks_are_dropped_visibly_and_reacquired(tracker):
    # point 2 stops being seen at 1.0; the others continue
    t = _feed(tracker, 1.0, 1.45, ids=(0, 1))
    assert set(tracker.track_ages(t)) == {0, 1, 2}
    assert tracker.track_ages(t)[2] == pytest.approx(t - 0.99)
    _feed(tracker, t, 1.6, ids=(0, 1))
    assert 2 not in tracker.track_ages(1.6)
    assert tracker.stats["dropped"] == 1 and set(tracker.dropped) == {2}
    assert len(tracker.estimate(1.6).points) == 2
    # seen again: a fresh track with the large prior, counted as re-acquired
    rep = tracker.update_points(1.6, [2], (np.array([2.0, 0, 0]) + V * 1.6)[None])
    assert rep.created == [2]
    assert tracker.stats["reacquired"] == 1 and 2 not in tracker.dropped
    e = tracker.estimate(1.6)
    assert e.velocity_cov[e.ids.index(2), 0, 0] == pytest.approx(5.0**2)
    # and it converges again
    rng = np.random.default_rng(9)
    for k in range(1, 150):
        t = 1.6 + 0.01 * k
        tracker.update_points(
            t, [2], (np.array([2.0, 0, 0]) + V * t)[None] + 0.01 * rng.standard_normal((1, 3))
        )
    e = tracker.estimate(t)
    j = e.ids.index(2)
    sd = np.sqrt(np.diag(e.velocity_cov[j]))
    assert np.all(sd < 0.2) and np.all(np.abs(e.velocities[j] - V) < 4 * sd)


def test_a_track_that_keeps_failing_the_gate_restarts(tracker):
    # the point really jumped (re-association): refused max_rejections - 1 times, then taken
    t = 1.0
    for k in range(4):
        rep = tracker.update_points(t + 0.01 * k, [0], (np.array([0, 2.0, 0]) + V * t)[None])
        assert rep.rejected == [(0, "gated")] and not rep.restarted
    rep = tracker.update_points(t + 0.04, [0], (np.array([0, 2.0, 0]) + V * t)[None])
    assert rep.restarted == [0]
    assert tracker.stats["restarted"] == 1
    np.testing.assert_allclose(tracker.estimate(t + 0.04).points[0], [0, 2.0, 0] + V * t)


def test_bad_shapes_and_configs_raise_clear_errors():
    tr = ObstacleTracker(dimension=2)
    with pytest.raises(ValueError, match="shape"):
        tr.update_points(0.0, [0, 1], np.zeros((3, 2)))
    with pytest.raises(ValueError, match="position"):
        tr.update_pose(0.0, "b", np.zeros(3), [0, 0, 0, 1])
    with pytest.raises(ValueError, match="sigma"):
        TrackerConfig(sigma=-1.0)
    with pytest.raises(ValueError, match="dimension"):
        TrackerConfig(dimension=4)
    with pytest.raises(ValueError, match="batched"):
        TrackerConfig(R=np.eye(3))
    with pytest.raises(ValueError, match="bodies"):
        TrackerConfig(dimension=2, bodies={"sq": np.zeros((4, 3))})


def test_anisotropic_sensor_noise_with_filterpy_tracks():
    R = np.diag([1e-4, 1e-4, 4e-2])  # a camera: poor depth
    tr = ObstacleTracker(TrackerConfig(dimension=3, q=0.5, R=R, batched=False))
    iso = ObstacleTracker(TrackerConfig(dimension=3, q=0.5, sigma=0.01))
    rng = np.random.default_rng(1)
    for k in range(300):
        t = 0.01 * k
        z = V * t + rng.multivariate_normal(np.zeros(3), R)
        tr.update_points(t, ["p"], z[None])
        z_iso = z.copy()
        z_iso[2] = V[2] * t + 0.01 * rng.standard_normal()  # same x, y; a good depth
        iso.update_points(t, ["p"], z_iso[None])
    e, ei = tr.estimate(t), iso.estimate(t)
    assert e.position_cov[0, 2, 2] > 10 * e.position_cov[0, 0, 0]
    # a diagonal R decouples the axes: x and y are exactly the isotropic filter's
    np.testing.assert_allclose(
        e.cov[0][np.ix_([0, 1, 3, 4], [0, 1, 3, 4])],
        ei.cov[0][np.ix_([0, 1, 3, 4], [0, 1, 3, 4])],
        rtol=1e-9,
    )
    np.testing.assert_allclose(e.velocities[0, :2], ei.velocities[0, :2], rtol=1e-9)
    sd = np.sqrt(np.diag(e.velocity_cov[0]))
    assert np.all(np.abs(e.velocities[0] - V) < 4 * sd)


def test_pose_measurements_are_checked_like_points():
    sq = np.array([[0.4, 0.4], [-0.4, 0.4], [-0.4, -0.4], [0.4, -0.4]])
    tr = ObstacleTracker(TrackerConfig(dimension=2, bodies={"sq": sq}))
    assert tr.update_pose(0.0, "sq", [0.0, 0.0], so.yaw_to_quat(0.0)).accepted == 1
    assert tr.update_pose(0.01, "sq", [0.0, 0.0], [0, 0, 0, 0]).rejected[0][1] == "out_of_range"
    assert tr.update_pose(0.01, "sq", [np.nan, 0], [0, 0, 0, 1]).rejected[0][1] == "non_finite"
    assert tr.update_pose(0.0, "sq", [0.0, 0.0], [0, 0, 0, 1]).rejected[0][1] == (
        "duplicate_timestamp"
    )
    assert tr.update_pose(0.02, "sq", [0.0, 0.0], so.yaw_to_quat(0.02)).accepted == 1
    assert tr.update_pose(0.01, "sq", [0.0, 0.0], [0, 0, 0, 1]).rejected[0][1] == "out_of_order"
    assert tr.update_pose(0.03, "sq", [3.0, 0.0], [0, 0, 0, 1]).rejected[0][1] == "gated"
    assert tr.track_ages(0.1) == pytest.approx({("body", "sq"): 0.08})
    e = tr.estimate(0.03)
    assert e.ids == [("sq", j) for j in range(4)] and e.points.shape == (4, 2)


_value = st.one_of(
    st.floats(-5.0, 5.0),
    st.sampled_from([np.nan, np.inf, -np.inf, 1e300, -1e300, 0.0]),
)
_frame = st.tuples(
    st.one_of(st.floats(-1.0, 3.0), st.sampled_from([np.nan, np.inf, 0.0, 1.0])),
    st.lists(st.tuples(st.integers(0, 4), st.tuples(_value, _value, _value)), max_size=6),
)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(frames=st.lists(_frame, max_size=25), batched=st.booleans())
def test_garbage_streams_lose_no_measurement_and_never_give_nan(frames, batched):
    tr = ObstacleTracker(dimension=3, q=0.5, sigma=0.01, batched=batched, max_silence=0.5)
    total = 0
    for t, meas in frames:
        ids = [i for i, _ in meas]
        z = np.array([p for _, p in meas], dtype=float).reshape(len(meas), 3)
        rep = tr.update_points(t, ids, z)
        total += len(meas)
        assert rep.accepted + len(rep.rejected) == len(meas)
        e = tr.estimate(2.0)
        assert np.all(np.isfinite(e.points)) and np.all(np.isfinite(e.velocities))
        assert np.all(np.isfinite(e.cov)) and np.all(np.linalg.eigvalsh(e.cov) > -1e-12)
    s = tr.stats
    assert s["accepted"] + sum(s[r] for r in REASONS) == total


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_a_routine_scan_takes_the_general_path_s_update(seed):
    """update_points skips its masks for a routine scan (all finite, in range, tracked,
    fresh, no id twice): the same reports, stats, rejections and tracks as the general
    path, to the bit, over scans routine or not (NaN, far, repeated, new, late ids)."""
    rng = np.random.default_rng(seed)
    cfg = TrackerConfig(dimension=3, max_silence=10.0, max_speed=3.0, max_abs_position=50.0)
    fast, general = ObstacleTracker(cfg), ObstacleTracker(cfg)
    general._routine = lambda t, ids, z: False
    routine = fast._routine
    taken = []
    fast._routine = lambda t, ids, z: taken.append(routine(t, ids, z)) or taken[-1]
    t = 0.0
    for k in range(12):
        t += 0.04
        ids = list(range(20))
        z = rng.normal(size=(20, 3)) * 0.02 + np.array([1.0, 0.0, 1.0]) + 0.1 * t
        fault = rng.integers(0, 7) if k > 1 else 6
        if fault == 0:
            z[3, 1] = np.nan
        elif fault == 1:
            z[5] = 1e3
        elif fault == 2:
            ids[7] = ids[8]
        elif fault == 3:
            ids = ids + [99]
            z = np.vstack([z, [[2.0, 0.0, 1.0]]])
        elif fault == 4:
            z[9] += 2.0  # gated
        tt = t - 0.5 if fault == 5 else t  # late: out of order for every id
        ra = fast.update_points(tt, np.array(ids), z)
        rb = general.update_points(tt, ids, z)
        assert (ra.accepted, ra.created, ra.restarted) == (rb.accepted, rb.created, rb.restarted)
        assert ra.rejected == rb.rejected
    assert any(taken) and not all(taken)  # both paths were taken
    assert fast.stats == general.stats
    assert list(fast.rejections) == list(general.rejections)
    ea, eb = fast.estimate(t + 0.02), general.estimate(t + 0.02)
    assert ea.ids == eb.ids
    for a, b in ((ea.points, eb.points), (ea.velocities, eb.velocities), (ea.cov, eb.cov)):
        np.testing.assert_array_equal(a, b)
