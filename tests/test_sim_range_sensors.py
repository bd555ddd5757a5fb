"""Lidar and depth camera: returns in the body frame at scan time, noise, dropouts, FOV."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightvf.scenario import scenario_from_dict
from sim.depth_camera import DepthCameraConfig
from sim.sensors import LidarConfig, body_to_world, lidar_directions
from sim.world import World


def _scenario(obstacles: list[dict]) -> object:
    return scenario_from_dict(
        {
            "name": "test",
            "dimension": 3,
            "duration": 10.0,
            "start": [0.0, 0.0, 1.0],
            "curve": {"kind": "circle", "radius": 1.0, "center": [0.0, 0.0, 1.0]},
            "params": {"M": [[0, -1, 0], [1, 0, 0], [0, 0, 0]]},
            "obstacles": obstacles,
        }
    )


BOX = {"id": "cube", "shape": "box", "size": [1.0, 1.0, 3.0], "motion": {"offset": [3, 0, 1]}}
MOVING = {
    "id": "cube",
    "shape": "box",
    "size": [1.0, 1.0, 3.0],
    "motion": {"offset": [3, -1, 1], "velocity": [0.0, 1.0, 0.0]},
}


def test_lidar_pattern_covers_the_azimuth_sector_and_elevations():
    d = lidar_directions(
        LidarConfig(n_azimuth=9, n_elevation=2, elevation_deg=(-10, 10), azimuth_deg=(-40, 40))
    )
    az = np.degrees(np.arctan2(d[:, 1], d[:, 0]))
    el = np.degrees(np.arcsin(d[:, 2]))
    assert az.min() == pytest.approx(-40) and az.max() == pytest.approx(40)
    assert sorted(set(np.round(el, 6))) == pytest.approx([-10, 10])
    with pytest.raises(ValueError, match="dropout"):
        LidarConfig(dropout=1.5)
    with pytest.raises(ValueError, match="azimuth_deg"):
        LidarConfig(azimuth_deg=(10, -10))


def test_lidar_reports_body_frame_returns_with_the_pose_at_scan_time():
    lid = LidarConfig(n_azimuth=360, range=8.0, rate=10.0)
    w = World(_scenario([MOVING]), airborne=True, lidar=lid)
    v = w.vehicles[0]
    v.set_velocity_setpoint(np.array([0.0, 0.5, 0.0]), yaw_rate=0.8)
    w.run(1.0)
    scans = w.obstacle_observations(0).lidar
    assert len(scans) == 10
    ob = w.obstacles.items[0]
    for s in scans[-5:]:
        world = body_to_world(s.points_body, s.vehicle_pos, s.vehicle_quat)
        assert np.allclose(world, s.hits, atol=1e-9)
        on = s.body_ids == ob.body
        assert on.sum() > 20
        # exact on the moving surface at the scan time, from the rotating vehicle
        assert np.abs(ob.obstacle.true_distance(world[on], s.t)).max() < 1e-3
    w.close()


def test_lidar_noise_and_dropouts_have_their_statistics():
    lid = LidarConfig(n_azimuth=720, range=8.0, rate=10.0, std=0.02, dropout=0.2)
    w = World(_scenario([BOX]), airborne=True, lidar=lid)
    w.run(2.0)
    scans = w.obstacle_observations(0).lidar
    ob = w.obstacles.items[0]
    clean = World(_scenario([BOX]), airborne=True, lidar=LidarConfig(n_azimuth=720, range=8.0))
    clean.run(0.1)
    n_clean = int(
        np.sum(clean.obstacle_observations(0).lidar[-1].body_ids == clean.obstacles.items[0].body)
    )
    clean.close()
    n = np.array([np.sum(s.body_ids == ob.body) for s in scans])
    assert 0.7 < n.mean() / n_clean < 0.9  # 20 % lost
    err = np.concatenate(
        [ob.obstacle.true_distance(s.hits[s.body_ids == ob.body], s.t) for s in scans]
    )
    # the range error is N(0, 0.02²); the surface distance is its projection on the normal
    assert 0.01 < err.std() < 0.021
    w.close()


def test_depth_camera_points_lie_on_the_obstacle_inside_the_field_of_view():
    cam = DepthCameraConfig(width=48, height=36, far=6.0, rate=10.0)
    w = World(_scenario([BOX]), airborne=True, depth_camera=cam)
    w.run(0.3)
    scans = w.obstacle_observations(0).depth
    assert len(scans) == 3
    s = scans[-1]
    ob = w.obstacles.items[0]
    on = s.body_ids == ob.body
    assert on.sum() > 50
    world = body_to_world(s.points_body, s.vehicle_pos, s.vehicle_quat)
    assert np.abs(ob.obstacle.true_distance(world[on], s.t)).max() < 0.02
    # every return inside the horizontal and vertical field of view
    pb = s.points_body - np.asarray(cam.mount)
    az = np.degrees(np.arctan2(pb[:, 1], pb[:, 0]))
    el = np.degrees(np.arctan2(pb[:, 2], pb[:, 0]))
    assert np.abs(az).max() <= cam.hfov_deg / 2 + 1e-6
    assert np.abs(el).max() <= cam.fov_deg / 2 + 1e-6
    w.close()


def test_depth_camera_looking_away_sees_nothing_of_the_obstacle():
    cam = DepthCameraConfig(width=32, height=24, yaw_offsets_deg=(180.0,), pitch_deg=20.0)
    w = World(_scenario([BOX]), airborne=True, depth_camera=cam)
    w.run(0.1)
    s = w.obstacle_observations(0).depth[-1]
    assert not np.any(s.body_ids == w.obstacles.items[0].body)
    assert math.isclose(s.max_range, cam.far)
    w.close()
