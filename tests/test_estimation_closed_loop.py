"""Closed loop: the safe field flown on tracker estimates stays safe where the field without
the feed-forward does not (crossing-fast: a ball crossing the path at ~0.8 v_r)."""

import numpy as np

from flightlab.reproduce_tracking import TrackedSource, run_one
from flightvf.scenario import builtin


def test_tracked_velocities_keep_crossing_fast_safe_and_no_feed_forward_does_not():
    tracked = run_one("crossing-fast", "tracked-points", duration=5.0, dt=0.01)
    no_ff = run_one("crossing-fast", "no-ff", duration=5.0, dt=0.01)
    lam = tracked["lambda"]
    assert tracked["min_B_true"] >= 0.0 and tracked["min_true_distance"] >= lam
    assert tracked["collisions"] == 0 and tracked["time_below_lambda"] == 0.0
    # the tracker's point velocities are good to a few cm/s on a 0.9 m/s obstacle
    assert tracked["vel_rms_err"] < 0.1
    # without ȯ the ball catches the robot: λ is violated
    assert no_ff["time_below_lambda"] > 0.0 and no_ff["min_B_true"] < 0.0
    assert no_ff["min_true_distance"] < tracked["min_true_distance"]


def test_tracked_source_ingests_measurements_at_its_rate_with_latency():
    sc = builtin("paper-2d-dynamic")
    src = TrackedSource(sc, "pose", rate=50.0, latency=0.03, duration=2.0)
    tr = src.tracker
    # warm-up: measurements from t = -1 s, the last one available at t = 0 was taken at -0.04
    assert abs(tr.track_ages(0.0)[("body", "square")] - 0.04) < 1e-9
    pts, vel = src(0.1, None)
    # at t = 0.1 the newest measurement is t = 0.06 (0.06 + 0.03 <= 0.1)
    assert abs(tr.track_ages(0.1)[("body", "square")] - 0.04) < 1e-9
    true_pts, true_vel = sc.sample_obstacles(0.1)
    np.testing.assert_allclose(pts, true_pts, atol=0.03)
    assert np.sqrt(np.mean(np.sum((vel - true_vel) ** 2, axis=1))) < 0.1


def test_velocity_error_is_measured_per_point_id_when_points_go_missing():
    # regression: with dropouts, tracks are created out of sample order; the error metric
    # must pair each track with its own true point (it reported 0.6 m/s before)
    sc = builtin("paper-2d-dynamic")
    src = TrackedSource(sc, "points", faults=True, duration=1.0)
    for k in range(100):
        src(0.01 * k, None)
    ids = src.tracker.estimate(1.0).ids
    assert ids != sorted(ids)  # the situation of the bug
    assert np.sqrt(np.mean(src.vel_sq_err)) < 0.15
