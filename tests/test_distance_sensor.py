"""DISTANCE_SENSOR without processes: the orientation convention (PX4's facing names),
the fields the simulator packs (cm, max + 1 = nothing in range, fov in rad, lost
readings not sent), real MAVLink 2 bytes decoded again, and the commander's
CloudObstacles taking the readings as body-frame returns with the pose at their time,
refusing and counting bad ones."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bridge.connection import mavlink
from bridge.obstacles import (
    RANGEFINDER_REASONS,
    CloudObstacles,
    PoseHistory,
    rangefinder_direction,
)
from flightvf.frames import sensor_direction_frd, sensor_rotation_angles
from sim.sensors import RangefinderConfig, RangeReading, rangefinder_directions
from sim.sitl.obstacle_publisher import distance_sensor_messages

O = mavlink.enums["MAV_SENSOR_ORIENTATION"]


@pytest.mark.parametrize(
    ("value", "frd"),
    [
        (mavlink.MAV_SENSOR_ROTATION_NONE, (1, 0, 0)),  # forward
        (mavlink.MAV_SENSOR_ROTATION_YAW_90, (0, 1, 0)),  # right (PX4 ROTATION_RIGHT_FACING)
        (mavlink.MAV_SENSOR_ROTATION_YAW_180, (-1, 0, 0)),  # backward
        (mavlink.MAV_SENSOR_ROTATION_YAW_270, (0, -1, 0)),  # left
        (mavlink.MAV_SENSOR_ROTATION_PITCH_270, (0, 0, 1)),  # down
        (mavlink.MAV_SENSOR_ROTATION_PITCH_90, (0, 0, -1)),  # up
        (mavlink.MAV_SENSOR_ROTATION_PITCH_180, (-1, 0, 0)),  # backward, the other name
        (mavlink.MAV_SENSOR_ROTATION_YAW_45, (math.sqrt(0.5), math.sqrt(0.5), 0)),
        (mavlink.MAV_SENSOR_ROTATION_ROLL_180_YAW_90, (0, 1, 0)),  # roll spins the beam only
    ],
)
def test_orientation_is_the_beam_direction_in_body_frd(value: int, frd) -> None:
    d = rangefinder_direction(value)
    assert d is not None and np.allclose(d, frd, atol=1e-12)
    # the simulator casts along the same beams (FLU = FRD with y, z negated)
    assert np.allclose(rangefinder_directions([value])[0], np.array(frd) * [1, -1, -1])


def test_every_named_rotation_parses_and_custom_or_garbage_does_not() -> None:
    for value, entry in O.items():
        if value in (mavlink.MAV_SENSOR_ROTATION_CUSTOM, max(O)):  # CUSTOM, ENUM_END
            continue
        ang = sensor_rotation_angles(entry.name)
        assert ang is not None, entry.name
        assert np.isclose(np.linalg.norm(sensor_direction_frd(ang[1], ang[2])), 1.0)
    assert sensor_rotation_angles("MAV_SENSOR_ROTATION_CUSTOM") is None
    assert sensor_rotation_angles("MAV_SENSOR_ROTATION_ROLL_X") is None
    assert sensor_rotation_angles("MAV_FRAME_LOCAL_NED") is None
    assert rangefinder_direction(99) is None
    with pytest.raises(ValueError, match="orientations"):
        RangefinderConfig(orientations=(0, 100))  # CUSTOM has no simulated direction
    # CUSTOM with a quaternion: 90° about body z (FRD) looks right, like YAW_90
    q = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]
    assert np.allclose(rangefinder_direction(mavlink.MAV_SENSOR_ROTATION_CUSTOM, q), (0, 1, 0))
    assert rangefinder_direction(mavlink.MAV_SENSOR_ROTATION_CUSTOM, [0.0, 0, 0, 0]) is None


def _reading(distances, valid=None, std=0.01) -> RangeReading:
    k = len(distances)
    orients = (0, 2, 4, 6, 25)[:k]
    return RangeReading(
        t=1.234,
        orientations=orients,
        directions=rangefinder_directions(orients),
        distances=np.asarray(distances, dtype=float),
        valid=np.ones(k, bool) if valid is None else np.asarray(valid),
        vehicle_pos=np.zeros(3),
        vehicle_quat=np.array([0.0, 0.0, 0.0, 1.0]),
        min_range=0.1,
        max_range=8.0,
        fov_deg=3.0,
        std=std,
    )


def _wire(msgs) -> list:
    """Pack as the simulator does (system 200, component 196) and parse the bytes back."""
    tx = mavlink.MAVLink(None, srcSystem=200, srcComponent=196)
    tx.robust_parsing = False
    rx = mavlink.MAVLink(None)
    out = []
    for m in msgs:
        out += rx.parse_buffer(bytes(m.pack(tx))) or []
    return out


def test_simulator_packs_cm_limits_no_return_and_drops_lost_readings() -> None:
    # 2.5 m; nothing in range; a return lost; noise past min; noise past max
    reading = _reading([2.5, np.inf, 3.0, 0.05, 7.999], [1, 1, 0, 1, 1])
    got = _wire(distance_sensor_messages(reading))
    assert [m.get_type() for m in got] == ["DISTANCE_SENSOR"] * 4  # the lost one not sent
    assert [m.id for m in got] == [0, 1, 3, 4] and [m.orientation for m in got] == [0, 2, 6, 25]
    for m in got:
        assert (m.min_distance, m.max_distance) == (10, 800)  # cm
        assert m.time_boot_ms == 1234 and m.type == mavlink.MAV_DISTANCE_SENSOR_LASER
        assert m.covariance == 1  # (1 cm)^2 in cm^2
        assert math.isclose(m.horizontal_fov, math.radians(3.0), rel_tol=1e-6)
        assert math.isclose(m.vertical_fov, math.radians(3.0), rel_tol=1e-6)
        assert list(m.quaternion) == [0.0, 0.0, 0.0, 0.0]
        assert m.get_srcSystem() == 200 and m.get_srcComponent() == 196
    assert [m.current_distance for m in got] == [250, 801, 10, 799]
    assert [m.signal_quality for m in got] == [100, 0, 100, 100]
    # a variance beyond a uint8 is "unknown"
    assert distance_sensor_messages(_reading([1.0], std=0.2))[0].covariance == 0xFF


def _cloud(n: int = 2) -> CloudObstacles:
    c = CloudObstacles(n, tracker={"min_points": 1, "yaw_rate": False})
    h = PoseHistory(np.zeros(3))
    c.poses.append(h)
    return c


def _pose(c: CloudObstacles, t: float, pos_enu, yaw_enu: float) -> None:
    """Vehicle telemetry as real decoded messages (the autopilot, system 1)."""
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    rx = mavlink.MAVLink(None)
    ms = int(round(t * 1000))
    x, y, z = pos_enu
    yaw_ned = math.pi / 2 - yaw_enu
    q = [math.cos(yaw_ned / 2), 0.0, 0.0, math.sin(yaw_ned / 2)]
    for m in (
        mavlink.MAVLink_local_position_ned_message(ms, y, x, -z, 0, 0, 0),
        mavlink.MAVLink_attitude_quaternion_message(ms, *q, 0, 0, 0),
    ):
        (d,) = rx.parse_buffer(bytes(m.pack(tx)))
        if d.get_type() == "LOCAL_POSITION_NED":
            c._telemetry_pos(d, c.poses[0])
        else:
            c._telemetry_att(d, c.poses[0])


def _send(c: CloudObstacles, msgs) -> None:
    for m in _wire(msgs):
        c._rangefinder(m, 0)


def test_commander_puts_readings_in_the_world_with_the_pose_at_their_time() -> None:
    c = _cloud()
    # the vehicle at (1, 0, 1) m ENU, heading north (ENU yaw 90°) at t = 1.234; later it
    # has turned and moved: the readings must use the pose of their own time
    _pose(c, 1.2, (1.0, 0.0, 1.0), math.pi / 2)
    _pose(c, 1.25, (1.0, 0.0, 1.0), math.pi / 2)
    _pose(c, 1.4, (3.0, 0.0, 1.0), 0.0)
    # forward 2.5 m: north of the vehicle; right (YAW_90) nothing; down: the ground
    _send(c, distance_sensor_messages(_reading([2.5, np.inf, 3.0, 1.5, 1.0])))
    pts, _, age = c.estimate(1.4)
    s = c.stats()
    assert s["rangefinder_messages"] == 5 and s["rangefinder_no_return"] == 1
    assert s["rangefinder_returns"] == 4 and s["rangefinder_rejected"] == {}
    # forward (north) 2.5 m, backward (south) 3 m, left (west) 1.5 m; the ground (1 m
    # below) is not an obstacle
    want = np.array([[1.0, 2.5], [1.0, -3.0], [-0.5, 0.0]])
    assert len(pts) == 3
    for w in want:
        assert np.min(np.linalg.norm(pts - w, axis=1)) < 1e-6
    assert s["scans"] == 1 and math.isclose(age, 1.4 - 1.234, abs_tol=1e-9)


def test_a_beam_that_looks_at_a_track_and_sees_nothing_drops_it_others_keep_it() -> None:
    c = _cloud()
    c.tracker = type(c.tracker)(dimension=2, min_points=1, yaw_rate=False, max_silence=0.3)
    for k in range(12):
        _pose(c, 0.1 * k, (0.0, 0.0, 1.0), 0.0)  # east-facing, hovering

    # t = 0: one return 2 m ahead (east) and one 3 m left (north)
    def reading(t: float, d_front: float, d_left: float) -> RangeReading:
        r = _reading([d_front, np.inf, np.inf, d_left])
        return RangeReading(**{**r.__dict__, "t": t})

    _send(c, distance_sensor_messages(reading(0.0, 2.0, 3.0)))
    # later readings: the front beam sees nothing within 8 m, the left one still 3 m
    for k in range(1, 11):
        _send(c, distance_sensor_messages(reading(0.1 * k, np.inf, 3.0)))
    _pose(c, 1.2, (0.0, 0.0, 1.0), 0.0)
    pts, _, _ = c.estimate(1.2)
    assert len(pts) == 1 and np.allclose(pts[0], [0.0, 3.0], atol=1e-6)  # front one gone
    assert c.tracker.stats["dropped"] == 1


@pytest.mark.parametrize(
    ("fields", "reason"),
    [
        ({"min_distance": 800, "max_distance": 10}, "bad_limits"),
        ({"max_distance": 0}, "bad_limits"),
        ({"current_distance": 5}, "below_min"),
        ({"orientation": 99}, "unknown_orientation"),
        ({"orientation": 100, "quaternion": [0.5, 0.5, 0.5, 0.0]}, "bad_quaternion"),
        ({"orientation": 100, "quaternion": [math.nan, 0, 0, 1]}, "non_finite"),
        ({"horizontal_fov": math.nan}, "non_finite"),
        ({"vertical_fov": math.inf}, "non_finite"),
        ({"horizontal_fov": -0.1}, "bad_fov"),
        ({"signal_quality": 1}, "invalid_signal"),
    ],
)
def test_bad_readings_are_refused_and_counted(fields: dict, reason: str) -> None:
    assert reason in RANGEFINDER_REASONS
    c = _cloud()
    _pose(c, 0.9, (0.0, 0.0, 1.0), 0.0)
    _pose(c, 1.1, (0.0, 0.0, 1.0), 0.0)
    base = dict(time_boot_ms=1000, min_distance=10, max_distance=800, current_distance=200,
                type=0, id=0, orientation=0, covariance=1, horizontal_fov=0.05,
                vertical_fov=0.05, quaternion=[0.0, 0.0, 0.0, 0.0], signal_quality=100)  # fmt: skip
    good = mavlink.MAVLink_distance_sensor_message(**base)
    bad = mavlink.MAVLink_distance_sensor_message(**{**base, **fields, "id": 1})
    _send(c, [bad, good])
    s = c.stats()
    assert s["rangefinder_rejected"] == {reason: 1}
    assert s["rangefinder_messages"] == 2 and s["rangefinder_returns"] == 1
    pts, _, _ = c.estimate(1.1)
    assert len(pts) == 1 and np.allclose(pts[0], [2.0, 0.0], atol=1e-6)  # only the good one


def test_readings_from_other_systems_are_not_taken() -> None:
    c = _cloud()
    _pose(c, 1.0, (0.0, 0.0, 1.0), 0.0)
    tx = mavlink.MAVLink(None, srcSystem=42, srcComponent=196)
    m = distance_sensor_messages(_reading([2.0]))[0]
    (d,) = mavlink.MAVLink(None).parse_buffer(bytes(m.pack(tx)))
    c._rangefinder(d, 0)
    assert c.stats()["rangefinder_messages"] == 0


def test_mission_source_rangefinders_tracks_single_returns(tmp_path) -> None:
    from bridge.commander import make_obstacles
    from bridge.mission import MissionError, load_mission

    path = tmp_path / "m.toml"
    path.write_text(
        'scenario = "paper-2d-dynamic"\n[obstacles]\nsource = "rangefinders"\n'
        "[obstacles.tracker]\nsigma = 0.03\n"
    )
    src = make_obstacles(load_mission(path))
    assert isinstance(src, CloudObstacles)
    cfg = src.tracker.cfg
    assert cfg.min_points == 1 and cfg.sigma == 0.03 and cfg.dimension == 2
    path.write_text('scenario = "paper-2d-dynamic"\n[obstacles]\nsource = "sonar"\n')
    with pytest.raises(MissionError, match="rangefinders"):
        load_mission(path)
