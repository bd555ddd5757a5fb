"""CloudObstacles without processes: the pose at the scan time (latency compensation),
body FRD -> world, sectors, scan completion, ids that are not anonymous ignored."""

from __future__ import annotations

import math

import numpy as np

from bridge.connection import mavlink
from bridge.obstacles import CloudObstacles, PoseHistory


class Msg:
    def __init__(self, sys_id: int, comp: int, **fields) -> None:
        self._s, self._c = sys_id, comp
        self.__dict__.update(fields)

    def get_srcSystem(self) -> int:  # noqa: N802 (pymavlink's name)
        return self._s

    def get_srcComponent(self) -> int:  # noqa: N802
        return self._c


def _q_ned_yaw(yaw_ned: float) -> list[float]:
    return [math.cos(yaw_ned / 2), 0.0, 0.0, math.sin(yaw_ned / 2)]


def _feed_pose(c: CloudObstacles, t: float, pos_ned, yaw_ned: float) -> None:
    h = c.poses[0]
    ms = int(round(t * 1000))
    c._telemetry_pos(Msg(1, 1, time_boot_ms=ms, x=pos_ned[0], y=pos_ned[1], z=pos_ned[2]), h)
    q = _q_ned_yaw(yaw_ned)
    c._telemetry_att(Msg(1, 1, time_boot_ms=ms, q1=q[0], q2=q[1], q3=q[2], q4=q[3]), h)


def _attach(c: CloudObstacles) -> None:
    c.poses.append(PoseHistory(np.zeros(3)))


def test_pose_history_interpolates_position_and_attitude():
    h = PoseHistory(np.array([1.0, 0.0, 0.0]))
    h.add_position(0.0, np.array([0.0, 0.0, -1.0]))
    h.add_position(1.0, np.array([2.0, 0.0, -1.0]))  # north 2 m = ENU y 2
    h.add_attitude(0.0, np.array(_q_ned_yaw(0.0)))
    h.add_attitude(1.0, np.array(_q_ned_yaw(-math.pi / 2)))  # NED yaw -90° = ENU yaw +180°
    pos, q = h.at(0.5)
    assert np.allclose(pos, [1.0, 1.0, 1.0])
    yaw_enu = 2 * math.atan2(q[2], q[3])
    assert math.isclose(yaw_enu, math.pi / 2 + math.pi / 4, abs_tol=1e-9)


def test_a_scan_still_arriving_waits_for_its_settle_time():
    c = CloudObstacles(3, tracker={"min_points": 1})
    _attach(c)
    _feed_pose(c, 0.99, (0.0, 0.0, -1.0), 0.0)
    _feed_pose(c, 1.01, (0.0, 0.0, -1.0), 0.0)
    c._point((200, 196, 1000, 0xFFFF, mavlink.MAV_FRAME_BODY_FRD, 2.0, 0.0, 0.0), 0)
    assert len(c.estimate(1.01)[0]) == 0  # 10 ms after the scan: more may come
    c._point((200, 196, 1000, 0xFFFF, mavlink.MAV_FRAME_BODY_FRD, 2.0, 0.0, 0.05), 0)
    _feed_pose(c, 1.06, (0.0, 0.0, -1.0), 0.0)
    assert len(c.estimate(1.06)[0]) == 2  # both parts of the scan, one update
    assert c.tracker.stats["scans"] == 1


def test_3d_scan_uses_the_pose_at_its_time_not_the_latest():
    c = CloudObstacles(3, tracker={"min_points": 1})
    _attach(c)
    # the vehicle turns at 90°/s; the scan at t = 1.0 arrives after telemetry of t = 1.05
    for k in range(0, 12):
        t = 0.1 * k
        _feed_pose(c, t, (0.0, 0.0, -1.0), math.radians(90.0 * t))
    # a return 2 m ahead in body FRD at t = 1.0 (heading NED 90° = east): world (2, 0, 1)
    for dz in (-0.05, 0.0, 0.05):
        c._point((200, mavlink.MAV_COMP_ID_OBSTACLE_AVOIDANCE, 1000, 0xFFFF,
                  mavlink.MAV_FRAME_BODY_FRD, 2.0, 0.0, dz), 0)  # fmt: skip
    c._point((200, 196, 1000, 7, mavlink.MAV_FRAME_BODY_FRD, 2.0, 0.0, 0.0), 0)  # has an id
    c._point((200, 196, 1000, 0xFFFF, mavlink.MAV_FRAME_LOCAL_NED, 2.0, 0.0, 0.0), 0)
    assert c.ignored == 2
    # telemetry is 0.1 s past the scan (> settle): the scan is complete
    pts, _, age = c.estimate(1.1)
    assert len(pts) == 3 and math.isclose(age, 0.1)
    assert np.allclose(pts.mean(axis=0), [2.0, 0.0, 1.0], atol=1e-6)
    # with the latest pose (99° instead of 90°) the return would be 0.31 m off
    latest = 2.0 * np.array([math.sin(math.radians(99.0)), math.cos(math.radians(99.0))])
    assert np.linalg.norm(latest - [2.0, 0.0]) > 0.3


def test_sectors_become_horizontal_points_at_the_vehicle_height():
    c = CloudObstacles(2, tracker={"min_points": 1})
    _attach(c)
    for k in range(3):
        _feed_pose(c, 0.1 * k, (1.0, 0.0, -0.02), 0.0)  # on the ground, facing north
    d = [801] * 72
    d[18] = 150  # 1.5 m at 90° clockwise from the nose: east
    c._sectors(Msg(200, 196, frame=mavlink.MAV_FRAME_BODY_FRD, increment_f=5.0, increment=5,
                   angle_offset=0.0, distances=d, min_distance=5, max_distance=800,
                   time_usec=100000), 0)  # fmt: skip
    c.flush(0.3)
    pts, _, _ = c.estimate(0.3)
    assert np.allclose(pts, [[1.5, 1.0]], atol=1e-6)  # ENU: east 1.5, north 1.0


def test_sectors_not_looked_into_keep_a_track_sectors_looked_into_drop_it():
    for looked in (True, False):
        c = CloudObstacles(2, tracker={"min_points": 1, "max_silence": 0.3, "max_unseen": 5.0})
        _attach(c)
        # poses over the scans' 2 s only: PoseHistory keeps 2 s and has no pose for a
        # scan older than that (it used to stretch its oldest pose over it)
        for k in range(21):
            _feed_pose(c, 0.1 * k, (0.0, 0.0, -1.0), 0.0)
        d = [801] * 72
        d[0] = 200  # 2 m straight ahead (north)
        for k in range(5):
            c._sectors(Msg(200, 196, frame=mavlink.MAV_FRAME_BODY_FRD, increment_f=5.0,
                           increment=5, angle_offset=0.0, distances=list(d), min_distance=5,
                           max_distance=800, time_usec=int(1e5 * k)), 0)  # fmt: skip
        e = [801 if looked else 0xFFFF] * 72  # nothing ahead now, or not looking
        for k in range(5, 20):
            c._sectors(Msg(200, 196, frame=mavlink.MAV_FRAME_BODY_FRD, increment_f=5.0,
                           increment=5, angle_offset=0.0, distances=list(e), min_distance=5,
                           max_distance=800, time_usec=int(1e5 * k)), 0)  # fmt: skip
        c.flush(3.9)
        assert len(c.tracker.tracks) == (0 if looked else 1)
