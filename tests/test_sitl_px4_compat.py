"""Where standard clients look, the simulator answers as PX4 does (issue 15).

Real simulator process over 127.0.0.1, pymavlink as the client; every wait bounded.
"""

from __future__ import annotations

import math
import struct
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.sitl import ftp
from sim.sitl import px4_modes as px4
from sim.sitl.messages import ProtocolVersion
from tests.sitl_process import CLIENT_COMPID, CLIENT_SYSID, ROOT, SitlProcess

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(180)]

OK = mavlink.MAV_RESULT_ACCEPTED
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF


def _mode(sitl, want: px4.Px4Mode, timeout: float = 5.0):
    return sitl.recv(
        0,
        "HEARTBEAT",
        timeout=timeout,
        condition=lambda hb: px4.unpack_custom_mode(hb.custom_mode) == (want.main, want.sub),
    )


def test_params_hash_unknown_names_and_rtl_altitude():
    with SitlProcess(speed=2.0) as sitl:
        c = sitl.mav(0)
        c.mav.param_request_read_send(1, 1, b"_HASH_CHECK", -1)
        h = sitl.recv(0, "PARAM_VALUE", condition=lambda m: m.param_id == "_HASH_CHECK")
        assert h is not None and h.param_type == mavlink.MAV_PARAM_TYPE_UINT32
        assert h.param_index == 0xFFFF and h.param_count > 30  # -1 in a uint16
        # Unknown name: PARAM_ERROR DOES_NOT_EXIST at once (current PX4), not silence.
        t0 = time.monotonic()
        c.mav.param_request_read_send(1, 1, b"NO_SUCH_PARAM", -1)
        err = sitl.recv(0, "PARAM_ERROR", timeout=2.0)
        assert err is not None and err.param_id == "NO_SUCH_PARAM" and err.error == 1
        assert err.target_system == CLIENT_SYSID and time.monotonic() - t0 < 2.0
        c.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
        assert sitl.recv(0, "PARAM_ERROR", timeout=2.0) is not None
        # MAVSDK's get/set_return_to_launch_altitude reads RTL_RETURN_ALT.
        c.mav.param_set_send(1, 1, b"RTL_RETURN_ALT", 12.0, mavlink.MAV_PARAM_TYPE_REAL32)
        v = sitl.recv(0, "PARAM_VALUE", condition=lambda m: m.param_id == "RTL_RETURN_ALT")
        assert v is not None and v.param_value == 12.0
        # AUTOPILOT_VERSION says what is implemented, as PX4's does.
        assert sitl.command_long(0, mavlink.MAV_CMD_REQUEST_MESSAGE, 148).result == OK
        cap = sitl.recv(0, "AUTOPILOT_VERSION").capabilities
        for bit in ("MISSION_INT", "MISSION_FLOAT", "MISSION_FENCE", "MISSION_RALLY"):
            assert cap & getattr(mavlink, f"MAV_PROTOCOL_CAPABILITY_{bit}"), bit
        assert not cap & mavlink.MAV_PROTOCOL_CAPABILITY_FTP  # FTP only NAKs
        # What MAVSDK's telemetry plugin and QGroundControl read at connection exists.
        for name in (b"CAL_GYRO0_ID", b"CAL_ACC0_ID", b"CAL_MAG0_ID", b"SYS_HITL", b"BAT_LOW_THR"):
            c.mav.param_request_read_send(1, 1, name, -1)
            got = sitl.recv(0, ["PARAM_VALUE", "PARAM_ERROR"], timeout=2.0)
            assert got is not None and got.get_type() == "PARAM_VALUE", name
        # A new value changes the hash (a ground station's cache must reload).
        c.mav.param_request_read_send(1, 1, b"_HASH_CHECK", -1)
        h2 = sitl.recv(0, "PARAM_VALUE", condition=lambda m: m.param_id == "_HASH_CHECK")
        assert h2 is not None and h2.param_value != h.param_value or math.isnan(h.param_value)


def test_ftp_timesync_and_protocol_version(monkeypatch):
    # pymavlink 2.4 knows no PROTOCOL_VERSION; teach this test's decoder the message.
    monkeypatch.setitem(mavlink.mavlink_map, ProtocolVersion.id, ProtocolVersion)
    with SitlProcess(speed=2.0) as sitl:
        c = sitl.mav(0)
        # A ground station opening the parameter file: a NAK at once, as PX4 for a
        # missing file (FailErrno, ENOENT), with seq + 1 and the request's opcode.
        path = b"@PARAM/param.pck"
        head = ftp.HEADER.pack(7, 0, ftp.OP_OPEN_FILE_RO, len(path), 0, 0, 0, 0)
        c.mav.file_transfer_protocol_send(0, 1, 1, list((head + path).ljust(251, b"\0")))
        t0 = time.monotonic()
        r = sitl.recv(0, "FILE_TRANSFER_PROTOCOL", timeout=2.0)
        assert r is not None and time.monotonic() - t0 < 1.0
        seq, _s, op, size, req, *_ = ftp.HEADER.unpack_from(bytes(r.payload))
        assert (seq, op, req) == (8, ftp.RSP_NAK, ftp.OP_OPEN_FILE_RO)
        assert bytes(r.payload)[12 : 12 + size] == bytes([ftp.ERR_FAIL_ERRNO, ftp.ENOENT])
        assert r.target_system == CLIENT_SYSID
        # TIMESYNC: the reply mirrors ts1 and carries the requester's ids (extension
        # fields after tc1/ts1; pymavlink's definition lacks them, so read the frame).
        sitl.drain(0)
        c.mav.timesync_send(0, 123456789)
        ts = sitl.recv(0, "TIMESYNC", condition=lambda m: m.ts1 == 123456789 and m.tc1 != 0)
        assert ts is not None
        raw = ts.get_msgbuf()
        payload = bytes(raw[10 : 10 + raw[1]]).ljust(18, b"\0")
        assert struct.unpack_from("<BB", payload, 16) == (CLIENT_SYSID, CLIENT_COMPID)
        # PROTOCOL_VERSION, by REQUEST_MESSAGE 300 and by command 519: ACK, then the message.
        for cmd, p1 in ((mavlink.MAV_CMD_REQUEST_MESSAGE, 300), (519, 1)):
            assert sitl.command_long(0, cmd, p1).result == OK
            pv = sitl.recv(0, "PROTOCOL_VERSION", timeout=2.0)
            assert pv is not None and (pv.version, pv.min_version, pv.max_version) == (
                200,
                100,
                200,
            )


def test_takeoff_while_disarmed_then_arm_then_offboard_at_once():
    with SitlProcess(speed=3.0) as sitl:
        # PX4: NAV_TAKEOFF while disarmed switches to AUTO.TAKEOFF; arming takes off.
        ack = sitl.command_long(0, TAKEOFF, 0, 0, 0, 0, math.nan, math.nan, math.nan)
        assert ack.result == OK
        assert _mode(sitl, px4.AUTO_TAKEOFF) is not None
        assert sitl.command_long(0, ARM, 1).result == OK
        up = sitl.recv(0, "LOCAL_POSITION_NED", timeout=20, condition=lambda m: m.z < -2.3)
        assert up is not None  # MIS_TAKEOFF_ALT 2.5 m
        assert _mode(sitl, px4.AUTO_LOITER, timeout=10) is not None
        # PX4's offboard check: one setpoint newer than COM_OF_LOSS_T is enough.
        sitl.send_velocity(0, 0.0, 0.0, 0.0)
        time.sleep(0.05)
        assert sitl.command_long(0, SET_MODE, CUSTOM, px4.MAIN_OFFBOARD).result == OK
        assert (
            sitl.command_long(0, SET_MODE, CUSTOM, px4.MAIN_AUTO, px4.SUB_AUTO_LOITER).result == OK
        )
        # ... also for a position setpoint (denied at once before).
        c = sitl.mav(0)
        c.mav.set_position_target_local_ned_send(
            0, 1, 1, 1, 0x0DF8, 1.0, 0.0, -2.5, 0, 0, 0, 0, 0, 0, 0, 0
        )
        time.sleep(0.05)
        assert sitl.command_long(0, SET_MODE, CUSTOM, px4.MAIN_OFFBOARD).result == OK
        assert sitl.command_long(0, mavlink.MAV_CMD_NAV_LAND).result == OK


def test_mission_over_the_wire_start_reached_current():
    with SitlProcess(speed=4.0) as sitl:
        c = sitl.mav(0)
        home = sitl.recv(0, "HOME_POSITION", timeout=5)
        assert home is not None
        lat, lon = home.latitude, home.longitude
        dlat = int(round(math.degrees(1.5 / 6371000.0) * 1e7))  # 1.5 m north
        rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        items = [
            (mavlink.MAV_CMD_NAV_TAKEOFF, lat, lon, 1.0),
            (mavlink.MAV_CMD_NAV_WAYPOINT, lat + dlat, lon, 1.0),
            (mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0.0),
        ]
        sitl.drain(0)
        c.mav.mission_count_send(1, 1, len(items), 0)
        for _ in items:
            req = sitl.recv(0, ["MISSION_REQUEST_INT", "MISSION_ACK"], timeout=3)
            assert req is not None and req.get_type() == "MISSION_REQUEST_INT"
            cmd, x, y, z = items[req.seq]
            c.mav.mission_item_int_send(
                1, 1, req.seq, rel, cmd, 0, 1, 0, 0, 0, math.nan, x, y, z, 0
            )
        ack = sitl.recv(0, "MISSION_ACK", timeout=3)
        assert ack is not None and ack.type == mavlink.MAV_MISSION_ACCEPTED
        cur = sitl.recv(0, "MISSION_CURRENT", timeout=3)
        assert cur is not None and cur.total == 3
        assert sitl.command_long(0, ARM, 1).result == OK
        assert sitl.command_long(0, mavlink.MAV_CMD_MISSION_START, 0, 2).result == OK
        got = set()
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and 2 not in got:
            m = sitl.recv(0, "MISSION_ITEM_REACHED", timeout=1.0)
            if m is not None:
                got.add(m.seq)
        assert got == {0, 1, 2}
        # The RTL item hands over to AUTO.RTL, which lands at home and disarms.
        assert _mode(sitl, px4.AUTO_RTL, timeout=5) is not None
        hb = sitl.recv(0, "HEARTBEAT", timeout=30, condition=lambda h: not h.base_mode & 128)
        assert hb is not None


@pytest.mark.parametrize(
    "argv, option",
    [
        (["--lockstep-dt", "nan"], "--lockstep-dt"),
        (["--home", "999,999,0"], "--home"),
        (["-n", "2", "--spacing", "nan"], "--spacing"),
        (["--duration", "nan"], "--duration"),
        (["--dt", "-1"], "--dt"),
        (["--api-port", "99999"], "--api-port"),
        (["--sysid-base", "300"], "--sysid-base"),
        (["--point-rate", "nan"], "--point-rate"),
        (["--positions", "nan,0,0"], "--positions"),
        (["-n", "3", "--api-port", "65534"], "--api-port"),
    ],
)
def test_cli_bad_numbers_are_one_line_exit_2(argv, option):
    r = subprocess.run(
        [sys.executable, "-m", "sim.sitl.cli", *argv, "--no-gcs", "--wall-timeout", "5"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and option in lines[0] and "Traceback" not in r.stderr


def test_vehicle_tlog_time_agrees_with_vehicle_time(tmp_path):
    """At 8x real time the vehicle's .tlog advances with simulated time: its stamps,
    time_boot_ms and SYSTEM_TIME agree, so a replay reads like the flight."""
    from pymavlink import mavutil  # noqa: PLC0415

    with SitlProcess(speed=8.0, args=["--tlog-dir", str(tmp_path)]) as sitl:
        t_wall = time.monotonic()
        assert sitl.recv(0, "HEARTBEAT", timeout=5) is not None
        first = sitl.recv(0, "SYSTEM_TIME", timeout=5)
        last = sitl.recv(
            0,
            "SYSTEM_TIME",
            timeout=10,
            condition=lambda m: m.time_boot_ms > first.time_boot_ms + 8000,
        )
        assert last is not None
        wall = time.monotonic() - t_wall
    assert wall < 6.0  # 8 simulated seconds took a fraction of that in wall time
    log = mavutil.mavlink_connection(str(tmp_path / "vehicle1.tlog"), dialect="ardupilotmega")
    rows = []
    while (m := log.recv_match(type=["SYSTEM_TIME", "ATTITUDE"])) is not None:
        if m.get_srcSystem() == 1:
            rows.append(m)
    log.close()
    st = [m for m in rows if m.get_type() == "SYSTEM_TIME"]
    assert len(st) >= 8
    for m in st:  # the log stamp is the vehicle's UNIX time (to a physics round)
        assert abs(m._timestamp - m.time_unix_usec / 1e6) < 0.15
    span_log = st[-1]._timestamp - st[0]._timestamp
    span_boot = (st[-1].time_boot_ms - st[0].time_boot_ms) / 1000.0
    assert span_log == pytest.approx(span_boot, abs=0.15) and span_boot > 7.0
    att = [m for m in rows if m.get_type() == "ATTITUDE"]
    assert all(
        abs((a._timestamp - att[0]._timestamp) - (a.time_boot_ms - att[0].time_boot_ms) / 1e3)
        < 0.15
        for a in att
    )
