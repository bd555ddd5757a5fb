"""Obstacles in the simulator: scripted motion, ground-truth distances, collisions, sensing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightvf.scenario import scenario_from_dict
from sim.sensors import LidarConfig, ObstacleSensing
from sim.world import World

R_CF = 0.06  # cf2x collision cylinder radius
H_CF = 0.0125  # and half height


def _scenario(obstacles: list[dict], dimension: int = 3, **top) -> object:
    n = dimension
    data = {
        "name": "test",
        "dimension": n,
        "duration": 10.0,
        "start": [0.0] * n,
        "curve": {"kind": "circle", "radius": 1.0, "center": [0.0] * n},
        "params": {"M": [[0, -1], [1, 0]] if n == 2 else [[0, -1, 0], [1, 0, 0], [0, 0, 0]]},
        "obstacles": obstacles,
    }
    data.update(top)
    return scenario_from_dict(data)


def _world_at(scenario, pos, **kw) -> World:
    """A vehicle placed (level, not yet stepped) at pos: distances are then analytic."""
    return World(scenario, positions=[pos], ground=False, **kw)


def test_scripted_obstacle_follows_its_trajectory():
    sc = _scenario(
        [
            {
                "id": "square",
                "shape": "box",
                "size": [0.8, 0.8],
                "motion": {
                    "amplitude": [1.0, 1.0],
                    "omega": [-0.2, -0.2],
                    "phase": [math.pi / 2, 0.0],
                    "yaw_rate": 1.0,
                },
            }
        ],
        dimension=2,
        altitude=1.2,
    )
    w = World(sc, airborne=True)
    ob = w.obstacles.items[0]
    assert ob.moving
    for _ in range(6):
        w.step(97)
        pos, q = w.obstacles.bullet_pose(0)
        c = ob.obstacle.motion.center(w.t)
        assert np.allclose(pos, [c[0], c[1], 1.2], atol=1e-9)
        yaw = 2.0 * math.atan2(q[2], q[3])
        assert abs(math.remainder(yaw - w.t, 2 * math.pi)) < 1e-9
        assert abs(q[0]) < 1e-12 and abs(q[1]) < 1e-12


@pytest.mark.parametrize("d", [0.5, 1.0, 2.3])
def test_closest_distance_matches_analytic_for_a_sphere(d):
    sc = _scenario(
        [{"id": "ball", "shape": "sphere", "radius": 0.2, "motion": {"offset": [1, 2, 3]}}]
    )
    u = np.array([0.6, -0.8, 0.0])
    w = _world_at(sc, tuple(np.array([1.0, 2.0, 3.0]) + d * u))
    expected = d - 0.2 - R_CF  # the disk's rim is nearest (vehicle level, same height)
    assert w.safety.min_distance == pytest.approx(expected, abs=1e-3)
    assert w.safety.per_obstacle["ball"] == pytest.approx(expected, abs=1e-3)
    assert w.safety.collisions == 0


@pytest.mark.parametrize(
    ("pos", "expected"),
    [
        ((1.0, 0.0, 0.0), 1.0 - 0.25 - R_CF),  # facing the +x face
        ((0.0, 0.0, 0.9), 0.9 - 0.15 - H_CF),  # above the top face
        ((0.7, 0.9, 0.0), math.hypot(0.7 - 0.25, 0.9 - 0.35) - R_CF),  # off a vertical edge
    ],
)
def test_closest_distance_matches_analytic_for_a_box(pos, expected):
    sc = _scenario([{"id": "cube", "shape": "box", "size": [0.5, 0.7, 0.3]}])
    w = _world_at(sc, pos)
    assert w.safety.min_distance == pytest.approx(expected, abs=1e-3)


def test_closest_distance_matches_analytic_for_a_cylinder():
    sc = _scenario(
        [
            {
                "id": "pole",
                "shape": "cylinder",
                "radius": 0.15,
                "height": 2.0,
                "motion": {"offset": [0.0, 0.0, 1.0]},
            }
        ]
    )
    w = _world_at(sc, (0.8, 0.6, 1.2))  # beside the side, level with it
    assert w.safety.min_distance == pytest.approx(1.0 - 0.15 - R_CF, abs=1e-3)
    w.close()
    w = _world_at(sc, (0.05, 0.0, 2.5))  # above the cap
    assert w.safety.min_distance == pytest.approx(2.5 - 2.0 - H_CF, abs=1e-3)


def test_a_2d_scenario_is_flown_at_its_altitude_among_vertical_prisms():
    sc = _scenario(
        [
            {"id": "disk", "shape": "sphere", "radius": 0.3, "motion": {"offset": [2.0, 0.0]}},
            {
                "id": "ell",
                "shape": "polygon",
                "vertices": [
                    [-0.25, -0.25],
                    [0.25, -0.25],
                    [0.25, -0.05],
                    [-0.05, -0.05],
                    [-0.05, 0.25],
                    [-0.25, 0.25],
                ],
            },
        ],
        dimension=2,
        altitude=1.5,
    )
    p = (0.05, 0.10, 1.5)  # in the notch of the L (inside its convex hull)
    w = _world_at(sc, p)
    ell = w.obstacles.items[1].obstacle
    d_ell = float(ell.true_distance(np.array(p[:2]), 0.0)) - R_CF
    assert d_ell == pytest.approx(0.1 - R_CF)
    assert w.safety.per_obstacle["ell"] == pytest.approx(d_ell, abs=1e-3)
    d_disk = math.hypot(2.0 - p[0], p[1]) - 0.3 - R_CF
    assert w.safety.per_obstacle["disk"] == pytest.approx(d_disk, abs=1e-3)
    w.close()
    w = World(sc, airborne=True)
    assert w.vehicles[0].true_state.pos[2] == pytest.approx(1.5)


def test_wall_distance_is_the_plane_distance():
    n = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)
    sc = _scenario([{"id": "wall", "shape": "wall", "point": [0.0, 0.0, 0.0], "normal": list(n)}])
    p = 1.3 * n + np.array([0.3, -0.3, 0.2])
    w = _world_at(sc, tuple(p))
    assert w.safety.min_distance == pytest.approx(1.3 - R_CF, abs=1e-3)


def test_a_deliberate_crash_counts_as_a_collision():
    sc = _scenario(
        [
            {
                "id": "block",
                "shape": "box",
                "size": [0.4, 2.0, 2.0],
                "motion": {"offset": [1.5, 0, 1]},
            }
        ]
    )
    w = World(sc, airborne=True, positions=[(0.0, 0.0, 1.0)])
    v = w.vehicles[0]
    w.run(1.0)
    assert w.safety.collisions == 0
    assert w.safety.min_distance == pytest.approx(1.5 - 0.2 - R_CF, abs=0.02)
    v.set_velocity_setpoint([1.5, 0.0, 0.0])
    w.run(3.0)
    assert w.safety.collisions >= 1
    assert w.safety.min_distance <= 0.0
    ev = w.safety.events[0]
    assert ev.other == "block" and ev.vehicle == 0 and 1.0 < ev.t < 4.0
    assert v.true_state.pos[0] < 1.5 - 0.2  # it did not pass through


def test_two_vehicles_flying_into_each_other_collide():
    w = World(n_vehicles=2, airborne=True, positions=[(0, 0, 1), (1.0, 0, 1)])
    w.vehicles[0].set_velocity_setpoint([1.0, 0.0, 0.0])
    w.vehicles[1].set_velocity_setpoint([-1.0, 0.0, 0.0])
    w.run(2.0)
    assert w.safety.collisions >= 1
    assert any(e.other.startswith("vehicle:") for e in w.safety.events)
    assert w.safety.min_vehicle_distance <= 0.0
    assert w.safety.min_distance == math.inf  # no obstacles in this world


def test_point_observations_have_stable_ids_rate_and_truth():
    sc = _scenario(
        [
            {
                "id": "ball",
                "shape": "sphere",
                "radius": 0.2,
                "spacing": 0.1,
                "motion": {"offset": [2, 0, 1], "amplitude": [0, 1, 0], "omega": [0, 1, 0]},
            },
            {
                "id": "cube",
                "shape": "box",
                "size": [0.3, 0.3, 0.3],
                "spacing": 0.1,
                "motion": {"offset": [-2, 0, 1], "yaw_rate": 0.5},
            },
        ]
    )
    w = World(sc, airborne=True, obstacle_sensing=ObstacleSensing(point_rate=20.0, pose_rate=40.0))
    w.run(1.0)
    obs = w.obstacle_observations(0)
    assert len(obs.points) == 20 and len(obs.poses) == 2 * 40
    n_ball = len(w.obstacles.items[0].obstacle.body_points)
    n_all = n_ball + len(w.obstacles.items[1].obstacle.body_points)
    for po in obs.points:
        assert np.array_equal(po.ids, np.arange(n_all))
        P = np.concatenate([o.obstacle.sample(po.t)[0] for o in w.obstacles])
        assert np.allclose(po.positions, P, atol=1e-12)
    ts = [po.t for po in obs.points]
    assert np.allclose(np.diff(ts), 0.05, atol=1e-9)
    pose = [q for q in obs.poses if q.obstacle_id == "cube"][-1]
    assert np.allclose(pose.position, [-2, 0, 1])
    assert 2 * math.atan2(pose.quat_xyzw[2], pose.quat_xyzw[3]) == pytest.approx(0.5 * pose.t)
    assert not w.obstacle_observations(0)  # nothing new since


def test_point_noise_and_dropout_follow_their_settings():
    sc = _scenario(
        [
            {
                "id": "ball",
                "shape": "sphere",
                "radius": 0.5,
                "spacing": 0.05,
                "motion": {"offset": [2, 0, 1]},
            }
        ]
    )
    cfg = ObstacleSensing(point_rate=10.0, point_std=0.01, point_dropout=0.3, pose_dropout=0.5)
    w = World(sc, airborne=True, obstacle_sensing=cfg, seed=5)
    w.run(2.0)
    obs = w.obstacle_observations(0)
    ob = w.obstacles.items[0].obstacle
    N = len(ob.body_points)
    kept = np.mean([len(po.ids) / N for po in obs.points])
    assert 0.65 < kept < 0.75
    err = np.concatenate([po.positions - ob.sample(po.t)[0][po.ids] for po in obs.points])
    assert 0.009 < err.std() < 0.011
    assert 0.35 < len(obs.poses) / 100 < 0.65  # 50 Hz for 2 s, half dropped


def test_lidar_hits_lie_on_the_obstacle_surface():
    sc = _scenario(
        [{"id": "cube", "shape": "box", "size": [1.0, 1.0, 3.0], "motion": {"offset": [3, 0, 1]}}]
    )
    lid = LidarConfig(
        n_azimuth=360, n_elevation=3, elevation_deg=(-10.0, 10.0), range=8.0, rate=10.0
    )
    w = World(sc, airborne=True, lidar=lid)
    w.run(0.5)
    scans = w.obstacle_observations(0).lidar
    assert len(scans) == 5
    scan = scans[-1]
    assert scan.t == pytest.approx(w.t)
    assert np.array_equal(scan.origin, w.vehicles[0].true_state.pos)  # the pose at scan time
    ob = w.obstacles.items[0]
    hits = scan.hits[scan.body_ids == ob.body]
    assert len(hits) > 30
    assert np.any(scan.body_ids == w.plane)  # the low beams see the ground
    d = np.abs(ob.obstacle.true_distance(hits, scan.t))
    assert d.max() < 1e-3


def test_unread_observations_are_bounded_keeping_the_newest():
    sc = _scenario(
        [{"id": "ball", "shape": "sphere", "radius": 0.2, "motion": {"offset": [2, 0, 1]}}]
    )
    w = World(sc, airborne=True, obstacle_sensing=ObstacleSensing(point_rate=20.0))
    w.run(10.0)  # 200 point batches, nobody reading
    s = w._sensors[0]
    obs = w.obstacle_observations(0)
    assert len(obs.points) == s.max_buffered["points"]
    assert s.dropped["points"] == 200 - s.max_buffered["points"]
    assert obs.points[-1].t == pytest.approx(w.t, abs=w.dt)
