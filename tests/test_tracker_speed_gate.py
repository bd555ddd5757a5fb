"""A track may not move faster than any obstacle can: the point and pose tracker's gate.

A young track has a wide position gate (its velocity prior is σ_v0 = 5 m/s), so one
outlier on its second measurement passes the χ² gate and becomes the velocity: 0.3 m
in 20 ms gave a 14.7 m/s point. Through the vehicle margin (L4) one such point asks
for a margin of metres and displaces every other point by it (the cloud tracker's
13-27 m/s ghosts over MAVLink asked 30-105 m and switched the avoidance off). No
obstacle of the mission moves faster than the vehicle can, so the update that would
make a track faster than ``max_speed`` is refused, counted as ``speed_gated``, and
the track keeps its previous state (the point stays where it was believed to be).
"""

from __future__ import annotations

import numpy as np
import pytest

from flightvf.estimation import ObstacleTracker, TrackerConfig
from flightvf.estimation.tracker import SPEED_GATED


def _young_track_with_an_outlier(batched: bool) -> ObstacleTracker:
    tr = ObstacleTracker(TrackerConfig(dimension=3, max_speed=5.0, batched=batched))
    tr.update_points(0.0, [1, 2], np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]]))
    # point 1: 0.3 m in 20 ms (the outlier); point 2: 4 mm, a still point's noise
    rep = tr.update_points(0.02, [1, 2], np.array([[0.3, 0.0, 0.0], [2.004, 0.0, 0.0]]))
    assert rep.rejected == [(1, SPEED_GATED)]
    assert rep.accepted == 1
    return tr


@pytest.mark.parametrize("batched", [True, False])
def test_an_outlier_on_a_young_point_track_is_refused_not_made_its_velocity(batched):
    tr = _young_track_with_an_outlier(batched)
    est = tr.estimate(0.02)
    speeds = np.linalg.norm(est.velocities, axis=1)
    assert speeds.max() <= 5.0
    assert tr.stats[SPEED_GATED] == 1
    # the refused point keeps its previous state: still at the origin
    assert np.allclose(est.points[est.ids.index(1)], 0.0)
    assert est.ages[est.ids.index(1)] == pytest.approx(0.02)


@pytest.mark.parametrize("batched", [True, False])
def test_a_point_refused_for_speed_restarts_after_max_rejections(batched):
    # The point really is somewhere else now (a sensor relocated it): after
    # max_rejections refusals in a row the track restarts there, velocity unknown.
    tr = ObstacleTracker(
        TrackerConfig(dimension=2, max_speed=2.0, batched=batched, max_rejections=3)
    )
    tr.update_points(0.0, ["a"], np.zeros((1, 2)))
    for k in range(1, 4):
        rep = tr.update_points(0.02 * k, ["a"], np.array([[0.25, 0.0]]))
    assert rep.restarted == ["a"]
    est = tr.estimate(0.06)
    assert np.allclose(est.points[0], [0.25, 0.0])
    assert np.allclose(est.velocities[0], 0.0)


def test_no_limit_by_default_keeps_the_filter_as_it_was():
    # The library default is no limit (inf): the commander sets the vehicle's.
    tr = ObstacleTracker(TrackerConfig(dimension=3))
    tr.update_points(0.0, [1], np.zeros((1, 3)))
    tr.update_points(0.02, [1], np.array([[0.3, 0.0, 0.0]]))
    assert np.linalg.norm(tr.estimate(0.02).velocities[0]) > 10.0


def test_a_pose_that_would_make_a_body_too_fast_is_refused():
    square = np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]])
    tr = ObstacleTracker(TrackerConfig(dimension=2, max_speed=3.0, bodies={7: square}))
    q0 = np.array([0.0, 0.0, 0.0, 1.0])
    tr.update_pose(0.0, 7, np.zeros(2), q0)
    rep = tr.update_pose(0.02, 7, np.array([0.3, 0.0]), q0)
    assert rep.rejected == [(("body", 7), SPEED_GATED)]
    est = tr.estimate(0.02)
    assert np.linalg.norm(est.velocities, axis=1).max() <= 3.0
    assert np.allclose(est.points, square)
    # a spin too fast for the corners (ω × r) is refused as well: 0.2 rad in 20 ms is
    # 10 rad/s, 7 m/s at a corner 0.71 m out, while the centre stands still
    yaw = 0.2
    q = np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])
    rep = tr.update_pose(0.04, 7, np.zeros(2), q)
    assert rep.rejected == [(("body", 7), SPEED_GATED)]
    assert tr.stats[SPEED_GATED] == 2
    # ordinary motion passes: 2 cm in 20 ms
    assert tr.update_pose(0.06, 7, np.array([0.02, 0.0]), q0).accepted == 1


def test_max_speed_is_validated_by_name():
    with pytest.raises(ValueError, match="max_speed"):
        TrackerConfig(max_speed=0.0)
    with pytest.raises(ValueError, match="max_speed"):
        TrackerConfig(max_speed=float("nan"))
    TrackerConfig(max_speed=float("inf"))


def test_the_commander_bounds_point_and_pose_track_speeds_by_the_vehicle_speed():
    from bridge.commander import make_obstacles
    from bridge.mission import loads_mission

    text = (
        'scenario = "paper-2d-dynamic"\n[obstacles]\nuse = "points"\n'
        "[response]\nlag = 0.204\naccel = 3.55\nspeed_max = 3.0\n"
    )
    assert make_obstacles(loads_mission(text)).tracker.config.max_speed == 3.0
    own = text.replace('"points"\n', '"points"\n[obstacles.tracker]\nmax_speed = 4.5\n')
    assert make_obstacles(loads_mission(own)).tracker.config.max_speed == 4.5
