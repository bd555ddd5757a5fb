"""ArduPilot personality, obstacle publication and lockstep, against the real process."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from flightvf.frames import enu_to_ned
from flightvf.scenario import builtin
from tests.sitl_process import SitlProcess

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(120)]

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
ARMED_FLAG = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
OK = mavlink.MAV_RESULT_ACCEPTED
GUIDED, LOITER, LAND = 4, 5, 9


def test_ardupilot_guided_takeoff_velocity_timeout_and_land():
    with SitlProcess(speed=5.0, autopilot="ardupilot") as sitl:
        hb = sitl.recv(0, "HEARTBEAT")
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.custom_mode == LOITER
        av = sitl.command_long(
            0, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
        )
        assert av.result == OK
        cap = sitl.recv(0, "AUTOPILOT_VERSION").capabilities
        assert cap & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
        # Takeoff needs GUIDED: refused in LOITER.
        assert sitl.command_long(0, ARM, 1).result == OK
        assert (
            sitl.command_long(0, TAKEOFF, 0, 0, 0, 0, 0, 0, 1.2).result == mavlink.MAV_RESULT_FAILED
        )
        assert sitl.command_long(0, SET_MODE, CUSTOM, GUIDED).result == OK
        # On the ground GUIDED ignores targets: an upward velocity does not take off.
        for _ in range(5):
            sitl.send_velocity(0, 0.0, 0.0, -1.0)
            time.sleep(0.05)
        assert sitl.latest(0, "LOCAL_POSITION_NED").z > -0.1
        assert sitl.command_long(0, TAKEOFF, 0, 0, 0, 0, 0, 0, 1.2).result == OK
        assert (
            sitl.recv(0, "LOCAL_POSITION_NED", timeout=20, condition=lambda m: m.z < -1.1)
            is not None
        )
        # GUIDED takes a velocity without any stream first; one message is enough.
        time.sleep(0.3)
        sitl.send_velocity(0, 0.0, 0.8, 0.0)
        moving = sitl.recv(0, "LOCAL_POSITION_NED", timeout=5, condition=lambda m: m.vy > 0.6)
        assert moving is not None
        # GUID_TIMEOUT (3 s simulated) later the copter stops, still in GUIDED.
        txt = sitl.recv(0, "STATUSTEXT", timeout=5, condition=lambda m: "timeout" in m.text)
        assert txt is not None
        time.sleep(0.6)
        lp = sitl.latest(0, "LOCAL_POSITION_NED")
        assert abs(lp.vy) < 0.15 and lp.y > 1.5
        assert sitl.latest(0, "HEARTBEAT").custom_mode == GUIDED
        # Parameters are C-cast: an INT32 parameter reads as its plain value.
        sitl.mav(0).mav.param_request_read_send(1, 1, b"DISARM_DELAY", -1)
        pv = sitl.recv(0, "PARAM_VALUE", condition=lambda m: m.param_id == "DISARM_DELAY")
        assert pv.param_value == 10.0 and pv.param_type == mavlink.MAV_PARAM_TYPE_INT32
        # LAND: descends, disarms at touchdown.
        assert sitl.command_long(0, SET_MODE, CUSTOM, LAND).result == OK
        hb = sitl.recv(0, "HEARTBEAT", timeout=20, condition=lambda h: not h.base_mode & ARMED_FLAG)
        assert hb is not None
        assert sitl.latest(0, "LOCAL_POSITION_NED").z > -0.1


def test_obstacle_points_and_poses_match_the_scenario():
    sc = builtin("crossing-fast")
    ball = sc.obstacles[0]
    radius = ball.shape.radius
    with SitlProcess("crossing-fast", speed=3.0, args=["--point-rate", "5"]) as sitl:
        scans: dict[int, dict[int, np.ndarray]] = {}
        poses = []
        deadline = time.monotonic() + 6.0
        while time.monotonic() < deadline and (len(scans) < 4 or len(poses) < 10):
            m = sitl.recv(0, ["OBSTACLE_DISTANCE_3D", "ODOMETRY"], timeout=2.0, sysid=200)
            assert m is not None
            if m.get_type() == "OBSTACLE_DISTANCE_3D":
                assert m.get_srcComponent() == mavlink.MAV_COMP_ID_OBSTACLE_AVOIDANCE
                assert m.frame == mavlink.MAV_FRAME_LOCAL_NED
                scans.setdefault(m.time_boot_ms, {})[m.obstacle_id] = np.array([m.x, m.y, m.z])
            else:
                assert m.get_srcComponent() == mavlink.MAV_COMP_ID_USER1  # body 0: 25 + b
                assert m.frame_id == mavlink.MAV_FRAME_LOCAL_NED
                poses.append(m)
    n_points = len(ball.body_points)
    complete = [(ms, pts) for ms, pts in scans.items() if len(pts) == n_points]
    assert len(complete) >= 2
    ids = [set(pts) for _, pts in complete]
    assert all(s == ids[0] for s in ids)  # stable ids, every scan
    for ms, pts in complete:
        center = enu_to_ned(ball.motion.center(ms / 1000.0))
        d = np.linalg.norm(np.array(list(pts.values())) - center, axis=1)
        # Surface samples of the sphere (ms rounding moves the ball < 1 mm).
        assert np.all(np.abs(d - radius) < 0.01)
    for m in poses[-5:]:
        t = m.time_usec / 1e6
        np.testing.assert_allclose([m.x, m.y, m.z], enu_to_ned(ball.motion.center(t)), atol=1e-3)
        np.testing.assert_allclose(
            [m.vx, m.vy, m.vz], enu_to_ned(ball.motion.center_velocity(t)), atol=1e-3
        )
        # Yaw 0 in ENU (facing east) is yaw +90 deg in NED: q = (cos 45, 0, 0, sin 45).
        h = math.sqrt(0.5)
        np.testing.assert_allclose(m.q, [h, 0.0, 0.0, h], atol=1e-6)


def test_lockstep_advances_only_with_setpoints():
    args = ["--lockstep", "--lockstep-dt", "0.025", "--lockstep-timeout", "1.5"]
    with SitlProcess(speed=2.0, args=args) as sitl:
        # The vehicle's clock is SYSTEM_TIME (sent with every tick); the state's stamps
        # are the estimator's 50 Hz samples, which a 25 ms tick does not divide.
        times = []
        sitl.drain(0)
        for _ in range(15):
            sitl.send_velocity(0, 0.0, 0.0, 0.0)
            m = sitl.recv(
                0,
                "SYSTEM_TIME",
                timeout=2.0,
                condition=lambda m: not times or m.time_boot_ms > times[-1],
            )
            assert m is not None
            times.append(m.time_boot_ms)
        steps = np.diff(times)
        assert np.all(np.abs(steps - 25) <= 1), steps  # one tick per setpoint
        # No setpoints: simulated time stands still (heartbeats keep coming) ...
        sitl.drain(0)
        time.sleep(0.5)
        assert sitl.recv(0, "HEARTBEAT", timeout=1.5) is not None
        m = sitl.recv(
            0,
            "SYSTEM_TIME",
            timeout=0.3,
            condition=lambda m: m.time_boot_ms > times[-1] + 30,
        )
        assert m is None
        # ... until the lockstep timeout, then it runs free at --speed.
        m = sitl.recv(
            0,
            "SYSTEM_TIME",
            timeout=4.0,
            condition=lambda m: m.time_boot_ms > times[-1] + 500,
        )
        assert m is not None


def test_lockstep_with_two_vehicles_waits_for_both():
    args = ["--lockstep", "--lockstep-dt", "0.025", "--lockstep-timeout", "3"]
    with SitlProcess(vehicles=2, speed=1.0, args=args) as sitl:
        for _ in range(3):  # both vehicles join the lockstep
            sitl.send_velocity(0, 0.0, 0.0, 0.0)
            sitl.send_velocity(1, 0.0, 0.0, 0.0)
            time.sleep(0.05)
        last = 0
        end = time.monotonic() + 0.4  # let in-flight ticks arrive; then time stands still
        while time.monotonic() < end:
            m = sitl.recv(0, "SYSTEM_TIME", timeout=0.1)
            if m is not None:
                last = max(last, m.time_boot_ms)

        def advance(send: list[int], timeout: float) -> int | None:
            for i in send:
                sitl.send_velocity(i, 0.0, 0.0, 0.0)
            m = sitl.recv(
                0, "SYSTEM_TIME", timeout=timeout, condition=lambda m: m.time_boot_ms > last
            )
            return None if m is None else m.time_boot_ms

        t1 = advance([0, 1], 2.0)
        assert t1 is not None and abs(t1 - last - 25) <= 1
        last = t1
        assert advance([0], 0.6) is None  # vehicle 2 has not sent yet: no tick
        t2 = advance([1], 2.0)  # now both have
        assert t2 is not None and abs(t2 - t1 - 25) <= 1
