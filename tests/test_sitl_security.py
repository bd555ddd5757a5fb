"""Signing and hostile input against the real simulator process."""

from __future__ import annotations

import math
import random
import socket
import struct
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.sitl import px4_modes as px4
from sim.sitl import setpoints as S
from sim.sitl.signing import key_from_passphrase
from tests.sitl_process import SitlProcess

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(120)]

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
ARMED_FLAG = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
OK = mavlink.MAV_RESULT_ACCEPTED
PASSPHRASE = "correct horse battery staple"


class _Sink:
    data = b""

    def write(self, b):
        self.data = bytes(b)


def _encoder(sysid=255, compid=190, key=None):
    sink = _Sink()
    mav = mavlink.MAVLink(sink, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.link_id = 1
        mav.signing.timestamp = int((time.time() - 1420070400) * 100_000)
        mav.signing.sign_outgoing = True
    return mav, sink


def _counters(sitl) -> dict[str, int]:
    """The simulator's NAMED_VALUE_INT counters (one full set)."""
    out: dict[str, int] = {}
    sitl.drain(0)
    deadline = time.monotonic() + 5.0
    while len(out) < 6 and time.monotonic() < deadline:
        m = sitl.recv(0, "NAMED_VALUE_INT", timeout=2.0)
        if m is not None:
            out[m.name] = m.value
    return out


def _stream(sitl, seconds, vd=0.0):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        sitl.send_velocity(0, 0.0, 0.0, vd)
        time.sleep(0.04)


def test_signing_rejects_unsigned_and_replayed_accepts_signed():
    key = key_from_passphrase(PASSPHRASE)
    with SitlProcess(speed=5.0, signing_passphrase=PASSPHRASE) as sitl:
        hb = sitl.recv(0, "HEARTBEAT")
        assert hb._signed is False  # our client has no key yet: it cannot verify
        raw = hb.get_msgbuf()
        assert raw[2] & mavlink.MAVLINK_IFLAG_SIGNED  # but the vehicle signs what it sends
        # Unsigned: a command gets no answer, setpoints are dropped.
        assert sitl.command_long(0, ARM, 1, timeout=1.0) is None
        _stream(sitl, 0.5)
        c = _counters(sitl)
        assert c["SIG_UNSGN"] >= 5 and c["SIG_OK"] == 0
        assert not sitl.latest(0, "HEARTBEAT").base_mode & ARMED_FLAG
        # Sign with the right key: the same setpoints now count as a stream.
        sitl.mav(0).setup_signing(key, sign_outgoing=True, link_id=2)
        ack = sitl.command_long(0, SET_MODE, CUSTOM, px4.MAIN_OFFBOARD)
        assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # unsigned ones never counted
        assert sitl.enter_offboard(0, vd=-0.6).result == OK
        assert sitl.command_long(0, ARM, 1).result == OK
        _stream(sitl, 1.0, vd=-0.6)  # climb in offboard
        lp = sitl.latest(0, "LOCAL_POSITION_NED")
        assert lp.z < -0.5
        c = _counters(sitl)
        assert c["SIG_OK"] > 20 and c["SP_REJECT"] == 0


def test_replay_and_wrong_key_are_counted():
    key = key_from_passphrase(PASSPHRASE)
    with SitlProcess(speed=5.0, signing_passphrase=PASSPHRASE) as sitl:
        port = tuple(sitl.ready["vehicles"][0]["api_local"])
        mav, sink = _encoder(key=key)
        mav.send(
            mavlink.MAVLink_command_long_message(
                1,
                1,
                mavlink.MAV_CMD_REQUEST_MESSAGE,
                0,
                mavlink.MAVLINK_MSG_ID_HOME_POSITION,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        )
        good = sink.data
        wrong, wsink = _encoder(key=key_from_passphrase("guess"))
        wrong.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx.bind(("127.0.0.1", 0))
        tx.settimeout(2.0)
        try:
            tx.sendto(good, port)
            tx.sendto(good, port)  # replay
            tx.sendto(wsink.data, port)
            parser = mavlink.MAVLink(None)
            acks = 0
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline and acks < 2:
                try:
                    data, _ = tx.recvfrom(65535)
                except TimeoutError:
                    break
                for m in parser.parse_buffer(data) or []:
                    if m.get_type() == "COMMAND_ACK" and m.target_system == 255:
                        acks += 1
            assert acks == 1  # the replayed copy was not executed again
        finally:
            tx.close()
        c = _counters(sitl)
        assert c["SIG_REPLAY"] >= 1 and c["SIG_BAD"] >= 1 and c["SIG_OK"] >= 1


def _harmless_valid(rng: random.Random, mav, sink) -> bytes:
    """A valid message for the vehicle with random fields, that must not change the flight."""

    def f():
        return rng.choice([math.nan, math.inf, -1e30, rng.uniform(-1e6, 1e6), 0.0, 1.0])

    k = rng.randrange(7)
    if k == 0:
        name = rng.choice([b"MIS_TAKEOFF_ALT", b"NOPE", rng.randbytes(16), b""])
        m = mavlink.MAVLink_param_request_read_message(1, 1, name, rng.randrange(-5, 100))
    elif k == 1:
        name = rng.choice([b"NOT_A_PARAM", rng.randbytes(8).replace(b"\x00", b"A")])
        m = mavlink.MAVLink_param_set_message(1, 1, name, f(), rng.randrange(0, 12))
    elif k == 2:
        m = mavlink.MAVLink_mission_count_message(1, 1, rng.randrange(65536), rng.randrange(256))
    elif k == 3:
        m = mavlink.MAVLink_mission_request_int_message(1, 1, rng.randrange(65536), 0)
    elif k == 4:
        m = mavlink.MAVLink_timesync_message(
            rng.randrange(-(2**62), 2**62), rng.randrange(-(2**62), 2**62)
        )
    elif k == 5:
        cmd = rng.choice(
            [
                mavlink.MAV_CMD_REQUEST_MESSAGE,
                mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
                rng.randrange(40000, 65535),
            ]
        )
        m = mavlink.MAVLink_command_long_message(
            1, 1, cmd, rng.randrange(256), *(f() for _ in range(7))
        )
    else:
        m = mavlink.MAVLink_command_int_message(
            1,
            1,
            rng.randrange(256),
            rng.randrange(40000, 65535),
            0,
            0,
            f(),
            f(),
            f(),
            f(),
            rng.randrange(-(2**31), 2**31),
            rng.randrange(-(2**31), 2**31),
            f(),
        )
    mav.send(m)
    return sink.data


def _fuzz_frames(rng: random.Random, templates: list[bytes], mav, sink) -> list[bytes]:
    """A batch of hostile datagrams: noise, mutations, truncations, bad setpoints, wrong ids."""
    out = []
    for _ in range(40):
        kind = rng.randrange(9)
        if kind == 8:
            out.append(_harmless_valid(rng, mav, sink))
            continue
        if kind == 0:
            out.append(rng.randbytes(rng.randrange(0, 300)))
        elif kind == 1:
            b = bytearray(rng.choice(templates))
            for _ in range(rng.randrange(1, 4)):
                b[rng.randrange(len(b))] = rng.randrange(256)
            out.append(bytes(b))
        elif kind == 2:
            b = rng.choice(templates)
            out.append(b[: rng.randrange(1, len(b))])
        elif kind == 3:
            bad = rng.choice([math.nan, math.inf, -math.inf, 1e30, -1e9])
            vel = [0.0, 0.0, 0.0]
            vel[rng.randrange(3)] = bad
            mav.send(
                mavlink.MAVLink_set_position_target_local_ned_message(
                    0, 1, 1, 1, S.MASK_VELOCITY, 0, 0, 0, *vel, 0, 0, 0, 0, 0
                )
            )
            out.append(sink.data)
        elif kind == 4:
            mask = rng.choice(
                [
                    S.MASK_ALL_IGNORED,
                    S.MASK_VELOCITY | 8,
                    0xFFFF,
                    S.MASK_VELOCITY_ACCEL | S.FORCE_SET,
                ]
            )
            frame = rng.choice([1, 1, 0, 6, 200])
            mav.send(
                mavlink.MAVLink_set_position_target_local_ned_message(
                    0, 1, 1, frame, mask, 5, 5, -5, 3, 3, 3, 0, 0, 0, 0, 0
                )
            )
            out.append(sink.data)
        elif kind == 5:
            # Valid and dangerous, but for another system or component: must be ignored.
            target = rng.choice([(2, 1), (99, 1), (1, 77)])
            cmd = rng.choice([mavlink.MAV_CMD_NAV_LAND, ARM, SET_MODE])
            mav.send(mavlink.MAVLink_command_long_message(*target, cmd, 0, 0, 21196, 0, 0, 0, 0, 0))
            out.append(sink.data)
        elif kind == 6:
            # Two good-looking frames glued to noise, and an oversized datagram.
            out.append(rng.randbytes(7) + rng.choice(templates) + rng.randbytes(5))
            if rng.random() < 0.05:
                out.append(rng.randbytes(60000))
        else:
            # Unknown message ids with a correct MAVLink 2 header shape.
            payload = rng.randbytes(rng.randrange(0, 40))
            hdr = struct.pack(
                "<BBBBBBBHB",
                0xFD,
                len(payload),
                0,
                0,
                0,
                255,
                190,
                rng.randrange(65536),
                rng.randrange(256),
            )
            out.append(hdr + payload + rng.randbytes(2))
    return out


def test_fuzz_thousands_of_frames_vehicle_keeps_flying_and_answering():
    rng = random.Random(1234)
    # COM_OF_LOSS_T=5: the checks after the fuzz pause our own stream for a moment.
    args = ["--param", "MIS_TAKEOFF_ALT=1.5", "--param", "COM_OF_LOSS_T=5"]
    with SitlProcess(speed=3.0, args=args) as sitl:
        assert sitl.command_long(0, ARM, 1).result == OK
        assert sitl.command_long(0, mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7).result == OK
        assert (
            sitl.recv(0, "LOCAL_POSITION_NED", timeout=20, condition=lambda m: m.z < -1.35)
            is not None
        )
        assert sitl.enter_offboard(0).result == OK  # hover in offboard, fuzz in between
        port = tuple(sitl.ready["vehicles"][0]["api_local"])
        mav, sink = _encoder()
        templates = []
        for m in (
            mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3),
            mavlink.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, 1, S.MASK_VELOCITY, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
            ),
            mavlink.MAVLink_command_long_message(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0),
            mavlink.MAVLink_param_request_read_message(1, 1, b"MIS_TAKEOFF_ALT", -1),
        ):
            mav.send(m)
            templates.append(sink.data)
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sent = 0
        try:
            end = time.monotonic() + 3.0
            while time.monotonic() < end:
                for d in _fuzz_frames(rng, templates, mav, sink):
                    tx.sendto(d, port)
                    sent += 1
                sitl.send_velocity(0, 0.0, 0.0, 0.0)  # the real commander keeps streaming
                time.sleep(0.01)
        finally:
            tx.close()
        assert sent >= 3000
        _stream(sitl, 0.3)
        hb = sitl.latest(0, "HEARTBEAT", timeout=3.0)
        assert hb.base_mode & ARMED_FLAG
        assert px4.unpack_custom_mode(hb.custom_mode) == (px4.MAIN_OFFBOARD, 0)
        lp = sitl.latest(0, "LOCAL_POSITION_NED")
        assert -1.9 < lp.z < -1.1 and math.hypot(lp.x, lp.y) < 0.5  # still hovering
        ack = sitl.command_long(
            0, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
        )
        assert ack is not None and ack.result == OK
    assert sitl.exit_stats["handler_errors"] == 0
    assert "Traceback" not in sitl.log_text()
    stats = sitl.exit_stats["vehicles"][0]
    link = stats["links"]["api0"]
    assert link["bad_data"] + link["truncated"] > 500
    assert stats["rejected_setpoints"] > 100
    assert stats["wrong_target"] > 50
    assert stats["armed"] is True
    assert stats["command_errors"] == 0
