"""The real simulator process flown by pymavlink clients over loopback UDP.

Each test starts ``flightvf-sim`` (via tests/sitl_process.py) on free ports, faster
than real time, and stops it at the end.
"""

from __future__ import annotations

import math
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.sitl import px4_modes as px4
from sim.sitl.setpoints import MASK_ALL_IGNORED, MASK_VELOCITY_YAW
from tests.sitl_process import SitlProcess

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(120)]

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF
LAND = mavlink.MAV_CMD_NAV_LAND
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
ARMED_FLAG = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
OK = mavlink.MAV_RESULT_ACCEPTED


def _mode(hb) -> tuple[int, int]:
    return px4.unpack_custom_mode(hb.custom_mode)


def wait_heartbeat(sitl, i, cond, timeout=10.0):
    return sitl.recv(i, "HEARTBEAT", timeout=timeout, condition=cond)


def stream(sitl, i, seconds, vn=0.0, ve=0.0, vd=0.0, rate=20.0, **kw):
    """Stream a velocity setpoint for ``seconds`` of wall time."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        sitl.send_velocity(i, vn, ve, vd, **kw)
        time.sleep(1.0 / rate)


def takeoff(sitl, i=0, alt=1.5):
    assert sitl.command_long(i, ARM, 1).result == OK
    ack = sitl.command_long(i, TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
    assert ack.result == OK
    lp = sitl.recv(i, "LOCAL_POSITION_NED", timeout=20, condition=lambda m: m.z < -(alt - 0.15))
    assert lp is not None, "takeoff altitude not reached"
    hold = wait_heartbeat(sitl, i, lambda h: _mode(h) == (px4.MAIN_AUTO, px4.SUB_AUTO_LOITER))
    assert hold is not None


def test_heartbeat_status_params_and_services():
    with SitlProcess(speed=5.0, args=["--param", "MIS_TAKEOFF_ALT=1.5"]) as sitl:
        hb = sitl.recv(0, "HEARTBEAT")
        assert hb.type == mavlink.MAV_TYPE_QUADROTOR
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
        assert hb.base_mode & CUSTOM and not hb.base_mode & ARMED_FLAG
        assert _mode(hb) == (px4.MAIN_AUTO, px4.SUB_AUTO_LOITER)
        assert hb.custom_mode == (4 << 16) | (3 << 24)
        assert hb.system_status == mavlink.MAV_STATE_STANDBY
        assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
        st = sitl.latest(0, "SYS_STATUS")
        bit = mavlink.MAV_SYS_STATUS_PREARM_CHECK
        assert st.onboard_control_sensors_present & bit
        assert st.onboard_control_sensors_health & bit  # ready after --ready-time (1 s)
        assert st.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_SENSOR_GPS
        bat = sitl.recv(0, "BATTERY_STATUS")
        assert 3000 < bat.voltages[0] < 4300 and bat.voltages[1] == 0xFFFF  # one cell
        assert 0 < bat.battery_remaining <= 100
        # REQUEST_MESSAGE: ACK, then the message.
        ack = sitl.command_long(
            0, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
        )
        assert ack.result == OK
        av = sitl.recv(0, "AUTOPILOT_VERSION")
        assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        home = sitl.command_long(
            0, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION
        )
        assert home.result == OK and sitl.recv(0, "HOME_POSITION").latitude == 473977420
        # SET_MESSAGE_INTERVAL: GPS_RAW_INT off, then back.
        ack = sitl.command_long(
            0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, -1
        )
        assert ack.result == OK
        sitl.drain(0)
        assert sitl.recv(0, "GPS_RAW_INT", timeout=1.0) is None
        # Unknown commands are UNSUPPORTED; commands for another system get no answer.
        assert sitl.command_long(0, 31337).result == mavlink.MAV_RESULT_UNSUPPORTED
        sitl.mav(0).mav.command_long_send(7, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert sitl.recv(0, "COMMAND_ACK", timeout=1.0) is None
        # Parameters: list, read, set (bytewise int32), range check.
        c = sitl.mav(0)
        c.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
        pv = sitl.recv(0, "PARAM_VALUE", condition=lambda m: m.param_id == "MIS_TAKEOFF_ALT")
        assert pv.param_value == pytest.approx(1.5)
        c.mav.param_request_list_send(1, 1)
        names = set()
        for _ in range(pv.param_count):
            m = sitl.recv(0, "PARAM_VALUE", timeout=3.0)
            names.add(m.param_id)
        assert {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MPC_XY_VEL_MAX"} <= names
        c.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 99999.0, mavlink.MAV_PARAM_TYPE_REAL32)
        pv = sitl.recv(0, "PARAM_VALUE", condition=lambda m: m.param_id == "COM_OF_LOSS_T")
        assert pv.param_value == pytest.approx(1.0)  # refused: out of range, value unchanged
        # Missions: the list is empty, so ground stations finish connecting.
        c.mav.mission_request_list_send(1, 1, 0)
        mc = sitl.recv(0, "MISSION_COUNT")
        assert mc.count == 0 and mc.target_system == 255
        # TIMESYNC is answered with our ts1 echoed.
        c.mav.timesync_send(0, 123456789)
        ts = sitl.recv(0, "TIMESYNC", condition=lambda m: m.ts1 == 123456789)
        assert ts.tc1 > 0
        # Timestamps are simulated time, paced to at most --speed (5x) wall time.
        w0, a = time.monotonic(), sitl.latest(0, "LOCAL_POSITION_NED")
        time.sleep(1.0)
        b = sitl.latest(0, "LOCAL_POSITION_NED")
        wall_ms = (time.monotonic() - w0) * 1000.0
        assert 0 < b.time_boot_ms - a.time_boot_ms <= 5.0 * wall_ms + 100


def test_arm_takeoff_offboard_land_disarm():
    # COM_OF_LOSS_T=2: a loaded machine may pause our stream (the loss test is below).
    args = ["--param", "MIS_TAKEOFF_ALT=1.5", "--param", "COM_OF_LOSS_T=2"]
    with SitlProcess(speed=5.0, args=args) as sitl:
        takeoff(sitl)
        # Offboard is denied without a setpoint stream.
        ack = sitl.command_long(0, SET_MODE, CUSTOM, px4.MAIN_OFFBOARD)
        assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        # An all-ignored type_mask does not count as a stream.
        for _ in range(10):
            sitl.send_velocity(0, 1, 0, 0, type_mask=MASK_ALL_IGNORED)
            time.sleep(0.03)
        ack = sitl.command_long(0, SET_MODE, CUSTOM, px4.MAIN_OFFBOARD)
        assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        # Stream > 1 s (simulated), then offboard is accepted.
        start = sitl.latest(0, "LOCAL_POSITION_NED")
        assert sitl.enter_offboard(0, vn=1.0).result == OK
        hb = wait_heartbeat(sitl, 0, lambda h: _mode(h) == (px4.MAIN_OFFBOARD, 0))
        assert hb.base_mode & ARMED_FLAG and hb.system_status == mavlink.MAV_STATE_ACTIVE
        stream(sitl, 0, 1.0, vn=1.0, type_mask=MASK_VELOCITY_YAW, yaw=0.0)
        lp = sitl.latest(0, "LOCAL_POSITION_NED")
        assert lp.x - start.x > 1.5  # flew north
        assert abs(lp.y - start.y) < 0.5
        assert lp.vx == pytest.approx(1.0, abs=0.3)
        att = sitl.latest(0, "ATTITUDE")
        assert abs(att.yaw) < 0.2  # facing north as asked
        pt = sitl.latest(0, "POSITION_TARGET_LOCAL_NED")
        assert pt.type_mask == MASK_VELOCITY_YAW and pt.vx == pytest.approx(1.0)
        # Land, touchdown, auto-disarm, landed state on ground.
        assert sitl.command_long(0, LAND).result == OK
        hb = wait_heartbeat(sitl, 0, lambda h: _mode(h) == (px4.MAIN_AUTO, px4.SUB_AUTO_LAND))
        assert hb is not None
        ess = sitl.recv(
            0,
            "EXTENDED_SYS_STATE",
            condition=lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_LANDING,
        )
        assert ess is not None
        hb = wait_heartbeat(sitl, 0, lambda h: not h.base_mode & ARMED_FLAG, timeout=20)
        assert hb is not None
        lp = sitl.latest(0, "LOCAL_POSITION_NED")
        assert lp.z > -0.1
        ess = sitl.latest(0, "EXTENDED_SYS_STATE")
        assert ess.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
        # Disarmed and on the ground: arming again works (duplicates are idempotent).
        assert sitl.command_long(0, ARM, 1).result == OK
        assert sitl.command_long(0, ARM, 1).result == OK
        assert sitl.command_long(0, ARM, 0).result == OK


def test_offboard_loss_failsafe_holds_then_lands():
    args = ["--param", "MIS_TAKEOFF_ALT=1.5", "--param", "COM_FAIL_ACT_T=2"]
    with SitlProcess(speed=5.0, args=args) as sitl:
        takeoff(sitl)
        assert sitl.enter_offboard(0, ve=0.5).result == OK
        stream(sitl, 0, 0.4, ve=0.5)
        # Stop streaming: after COM_OF_LOSS_T (1 s) hold, announced; after 2 s more, land.
        txt = sitl.recv(0, "STATUSTEXT", condition=lambda m: "no offboard" in m.text)
        assert txt is not None and txt.severity == mavlink.MAV_SEVERITY_CRITICAL
        hb = wait_heartbeat(sitl, 0, lambda h: h.system_status == mavlink.MAV_STATE_CRITICAL)
        assert _mode(hb) == (px4.MAIN_AUTO, px4.SUB_AUTO_LOITER)
        a = sitl.latest(0, "LOCAL_POSITION_NED")
        hb = wait_heartbeat(sitl, 0, lambda h: _mode(h) == (px4.MAIN_AUTO, px4.SUB_AUTO_LAND))
        assert hb is not None and hb.base_mode & ARMED_FLAG
        b = sitl.latest(0, "LOCAL_POSITION_NED")
        # Held ~2 s: flying on at 0.5 m/s would have covered ~1 m.
        assert b.time_boot_ms - a.time_boot_ms > 1000
        assert math.hypot(b.x - a.x, b.y - a.y) < 0.5
        assert wait_heartbeat(sitl, 0, lambda h: not h.base_mode & ARMED_FLAG, 20) is not None


def test_arming_refused_until_preflight_checks_pass():
    with SitlProcess(speed=5.0, wait_ready=False, args=["--ready-time", "3"]) as sitl:
        st = sitl.latest(0, "SYS_STATUS")
        assert not st.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
        ack = sitl.command_long(0, ARM, 1)
        assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        assert not sitl.latest(0, "HEARTBEAT").base_mode & ARMED_FLAG
        st = sitl.recv(
            0,
            "SYS_STATUS",
            timeout=5,
            condition=lambda m: (
                m.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
            ),
        )
        assert st is not None
        assert sitl.command_long(0, ARM, 1).result == OK


def test_two_vehicles_answer_on_their_own_ports_and_ids():
    args = ["--param", "MIS_TAKEOFF_ALT=1.0"]
    with SitlProcess(vehicles=2, speed=5.0, gcs=True, args=args) as sitl:
        assert sitl.ready["vehicles"][0]["api_local"] != sitl.ready["vehicles"][1]["api_local"]
        for i in (0, 1):
            hb = sitl.recv(i, "HEARTBEAT")
            assert hb.get_srcSystem() == i + 1
        # Only vehicle 2 takes off; vehicle 1 stays on the ground.
        assert sitl.command_long(1, ARM, 1).result == OK
        ack = sitl.command_long(1, TAKEOFF, 0, 0, 0, 0, 0, 0, math.nan)
        assert ack.result == OK and ack.target_system == 255
        lp1 = sitl.recv(1, "LOCAL_POSITION_NED", timeout=15, condition=lambda m: m.z < -0.85)
        assert lp1 is not None
        lp0 = sitl.latest(0, "LOCAL_POSITION_NED")
        assert lp0.z > -0.1
        # They share the world frame: 0.5 m apart along east (x in ENU).
        assert lp1.y - lp0.y == pytest.approx(0.5, abs=0.1)
        hb0 = sitl.latest(0, "HEARTBEAT")
        assert not hb0.base_mode & ARMED_FLAG
        # Vehicle 1's link never carries system 2 (and vice versa).
        seen = set()
        for _ in range(50):
            m = sitl.mav(0).recv_match(blocking=True, timeout=0.5)
            if m is not None:
                seen.add(m.get_srcSystem())
        assert seen == {1}
        # The GCS link: both vehicles' heartbeats arrive at the one GCS port, and a
        # command sent back over it reaches the right vehicle.
        gcs = sitl.gcs_conns[0]
        ids = set()
        deadline = time.monotonic() + 5.0
        while len(ids) < 2 and time.monotonic() < deadline:
            m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
            if m is not None:
                ids.add(m.get_srcSystem())
        assert ids == {1, 2}
        gcs_port = tuple(sitl.ready["vehicles"][0]["gcs_local"])
        assert gcs_port != tuple(sitl.ready["vehicles"][1]["gcs_local"])
        # This socket has not been read since the start while both vehicles stream to
        # it (~500 datagrams/s at speed 5): its kernel buffer is full and would drop the
        # answer. Discard the backlog first, as a ground station reading all along would.
        end = time.monotonic() + 5.0
        while gcs.recv_match(blocking=False) is not None and time.monotonic() < end:
            pass
        # udpin writes to every client, i.e. both vehicles; only system 2 may answer.
        gcs.mav.command_long_send(
            2,
            1,
            mavlink.MAV_CMD_REQUEST_MESSAGE,
            0,
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
            0,
            0,
            0,
            0,
            0,
            0,
        )
        answers = []
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            m = gcs.recv_match(
                type=["COMMAND_ACK", "AUTOPILOT_VERSION"], blocking=True, timeout=0.5
            )
            if m is not None:
                answers.append(m)
                deadline = min(deadline, time.monotonic() + 0.5)  # any other answer?
        assert [(m.get_type(), m.get_srcSystem()) for m in answers] == [
            ("COMMAND_ACK", 2),
            ("AUTOPILOT_VERSION", 2),
        ]
        ack = answers[0]
        assert ack.command == mavlink.MAV_CMD_REQUEST_MESSAGE and ack.result == OK
        assert ack.target_system == 255
