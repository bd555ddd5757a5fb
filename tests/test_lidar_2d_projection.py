"""A 3-D lidar on a 2-D mission: what the commander must not make of the ground.

The bug (paper-2d-dynamic over MAVLink, 360 × 16 beams over ±30°, anonymous returns):
ground returns leaked through the 15 cm ground cut — the attitude the commander
interpolates from telemetry is off by a few degrees while the vehicle rolls, and a
degree at 6 m is 10 cm — and, projected to the 2-D world, became obstacles in the
flight plane: ghost tracks 5–8 m long, clusters that merged with the square, track
speeds of 13 and 27 m/s, a margin of 30–105 m, the obstacle field off, and 0.025 m to
the square against λ = 0.1 m. The recorded scans below are two 0.6 s stretches of a
reproduction of that flight (``tests/data/lidar_2d_ground_leak.npz``: the raw
OBSTACLE_DISTANCE_3D returns in body FRD, mm, and the vehicle's LOCAL_POSITION_NED and
ATTITUDE_QUATERNION as the commander received them).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from bridge.connection import mavlink
from bridge.obstacles import UNKNOWN_OBSTACLE_ID, CloudObstacles, PoseHistory
from flightvf.estimation.cloud import CloudTracker

DATA = Path(__file__).parent / "data" / "lidar_2d_ground_leak.npz"
# the flight's [obstacles.tracker] (flightlab.reproduce_sensing_flights.CLOUD_TRACKER)
TRACKER = {"sigma": 0.03, "q": 0.5, "q_yaw": 0.1, "min_points": 4}


class Msg:
    def __init__(self, **fields) -> None:
        self.__dict__.update(fields)

    def get_srcSystem(self) -> int:  # noqa: N802 (pymavlink's name)
        return 1

    def get_srcComponent(self) -> int:  # noqa: N802
        return 1


def _square_distance(P: np.ndarray, t: float) -> np.ndarray:
    """Distance of 2-D points to the outline of paper-2d-dynamic's square at t (side
    0.8 m, centre (cos(−t/5), sin(−t/5)), turned t rad counter-clockwise; spec §6)."""
    c = np.array([math.cos(-t / 5), math.sin(-t / 5)])
    ct, st = math.cos(t), math.sin(t)
    q = (P - c) @ np.array([[ct, -st], [st, ct]])  # R(t)ᵀ (o − c), the square's frame
    a = np.abs(q) - 0.4
    outside = np.linalg.norm(np.maximum(a, 0.0), axis=1)
    inside = -np.minimum(np.max(a, axis=1), 0.0)
    return np.where(np.max(a, axis=1) > 0.0, outside, inside)


def _replay(window: int) -> tuple[CloudObstacles, float]:
    d = np.load(DATA)
    c = CloudObstacles(2, system_id=200, tracker=TRACKER, keep_tracks=3.0)
    hist = PoseHistory(np.zeros(3))
    c.poses.append(hist)
    for ms, (x, y, z) in zip(d[f"w{window}_pos_ms"], d[f"w{window}_pos_ned"].astype(float)):
        c._telemetry_pos(Msg(time_boot_ms=int(ms), x=x, y=y, z=z), hist)
    for ms, q in zip(d[f"w{window}_att_ms"], d[f"w{window}_att_q"].astype(float)):
        c._telemetry_att(Msg(time_boot_ms=int(ms), q1=q[0], q2=q[1], q3=q[2], q4=q[3]), hist)
    frd = d[f"w{window}_frd_mm"].astype(float) * 1e-3
    for ms, (x, y, z) in zip(d[f"w{window}_ms"], frd):
        c._point((200, 196, int(ms), UNKNOWN_OBSTACLE_ID, mavlink.MAV_FRAME_BODY_FRD, x, y, z), 0)
    t_end = float(d[f"w{window}_ms"].max()) * 1e-3
    return c, t_end


def test_recorded_2d_lidar_scans_give_the_square_and_nothing_else():
    for window in (0, 1):
        c, t_end = _replay(window)
        pts, vel, _ = c.estimate(t_end + 0.2)
        st = c.stats()
        assert st["scans"] == 7 and st["no_pose"] == 0
        # one obstacle, one track: no ghost of the ground
        assert st["created"] == 1, (window, st)
        far = _square_distance(pts, t_end)
        assert len(pts) and float(far.max()) < 0.2, (window, float(far.max()))
        # the square turns at 1 rad/s (corners < 0.8 m/s) and moves at 0.2 m/s
        assert float(np.linalg.norm(vel, axis=1).max()) < 1.5


def test_pose_history_does_not_stretch_its_oldest_pose_over_older_scans():
    # The commander flushes scans first when it starts following: 5 s of scans taken
    # during the take-off met a 2 s pose history, and the oldest pose (0.37 m up) was
    # used for scans taken on the ground, so the ground came out 0.35 m high — above
    # the ground cut, an obstacle ring around the vehicle (a 19 m/s track).
    h = PoseHistory(np.zeros(3), horizon=2.0)
    for k in range(60):
        t = 0.1 * k
        h.add_position(t, np.array([0.0, 0.0, -0.1 * t]))
        h.add_attitude(t, np.array([1.0, 0.0, 0.0, 0.0]))
    assert h.pos_t[0] > 3.0  # the history keeps the last 2 s
    assert h.at(2.5) is None  # not the pose of 3.9 s
    pos, _ = h.at(4.55)
    assert math.isclose(pos[2], 0.455, abs_tol=1e-9)


def test_cloud_tracker_refuses_a_track_speed_beyond_the_maximum():
    # A long cluster (a ground arc: extent 3 m) has a wide association gate; a cluster
    # 1.3 m away in the next scan is inside it, and the track's first velocity became
    # 13 m/s. No obstacle of the mission moves that fast: the association is refused,
    # the cluster starts its own track, and no reported point moves faster than allowed.
    tr = CloudTracker(dimension=2, min_points=2, max_speed=5.0)
    arc = np.column_stack([np.linspace(0.0, 3.0, 61), np.zeros(61)])
    tr.update(0.0, arc + [4.0, 0.0])
    tr.update(0.1, arc + [4.02, 0.0])
    tr.update(0.2, arc + [5.3, 0.4])  # 1.3 m in 0.1 s
    est = tr.estimate(0.2)
    assert float(np.linalg.norm(est.velocities, axis=1).max()) <= 5.0
    assert tr.stats["speed_gated"] == 1
    assert tr.stats["created"] == 2


def test_the_commander_bounds_cloud_track_speeds_by_the_vehicle_speed():
    # A track faster than the vehicle is outside its envelope whatever the margin; over
    # MAVLink such speeds were wrong associations, and a 13 m/s track asked a 30 m margin.
    from bridge.commander import make_obstacles
    from bridge.mission import loads_mission

    text = (
        'scenario = "paper-2d-dynamic"\n[obstacles]\nsource = "lidar"\n'
        "[response]\nlag = 0.204\naccel = 3.55\nspeed_max = 3.0\n"
    )
    assert make_obstacles(loads_mission(text)).tracker.cfg.max_speed == 3.0
    own = text.replace('"lidar"\n', '"lidar"\n[obstacles.tracker]\nmax_speed = 4.5\n')
    assert make_obstacles(loads_mission(own)).tracker.cfg.max_speed == 4.5


class _Ranging:
    """A DISTANCE_SENSOR from the obstacle system (200)."""

    def __init__(self, **fields) -> None:
        base = dict(min_distance=10, max_distance=800, horizontal_fov=0.0, vertical_fov=0.0,
                    quaternion=[0.0] * 4, signal_quality=100, covariance=1, id=0)  # fmt: skip
        self.__dict__.update({**base, **fields})

    def get_srcSystem(self) -> int:  # noqa: N802
        return 200

    def get_srcComponent(self) -> int:  # noqa: N802
        return 196


def test_a_banked_rangefinder_ring_keeps_its_returns_in_a_2d_mission():
    # The slab about the vehicle's height is for clouds of many rows, some of which hit a
    # prism at that height whatever the bank. One horizontal beam of a ring banked 10°
    # meets the prism 0.52 m above or below at 3 m: the only return there is.
    c = CloudObstacles(2, tracker={"min_points": 1, "yaw_rate": False})
    hist = PoseHistory(np.zeros(3))
    c.poses.append(hist)
    roll = math.radians(10.0)
    q = [math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0]  # NED/FRD: right side down
    for ms in (900, 1000, 1100, 1200):
        c._telemetry_pos(Msg(time_boot_ms=ms, x=0.0, y=0.0, z=-1.0), hist)
        c._telemetry_att(Msg(time_boot_ms=ms, q1=q[0], q2=q[1], q3=q[2], q4=q[3]), hist)
    for orientation in (mavlink.MAV_SENSOR_ROTATION_YAW_90, mavlink.MAV_SENSOR_ROTATION_YAW_270):
        c._rangefinder(
            _Ranging(time_boot_ms=1000, orientation=orientation, current_distance=300), 0
        )
    pts, _, _ = c.estimate(1.2)
    assert c.stats()["off_slab_returns"] == 0
    assert len(pts) == 2 and np.allclose(np.abs(pts[:, 0]), 3.0 * math.cos(roll), atol=1e-6)
