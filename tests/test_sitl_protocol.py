"""Unit tests of the SITL protocol pieces: no process, no sockets beyond loopback."""

from __future__ import annotations

import math
import select
import socket
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from flightvf.frames import enu_to_ned
from sim.sitl import px4_modes as px4
from sim.sitl import setpoints as S
from sim.sitl import signing as sg
from sim.sitl.link import UdpLink
from sim.sitl.mission import MissionResponder
from sim.sitl.obstacle_publisher import pack_obstacle_distance_3d, x25_crc
from sim.sitl.params import BYTEWISE, C_CAST, INT32, PX4_PARAMS, REAL32, ParamError, ParamStore
from sim.sitl.telemetry import Home, StreamScheduler


def _pack(msg, sysid=255, compid=190, key=None, link_id=0, timestamp=None) -> bytes:
    class Sink:
        data = b""

        def write(self, b):
            self.data = bytes(b)

    sink = Sink()
    mav = mavlink.MAVLink(sink, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.link_id = link_id
        mav.signing.timestamp = sg.timestamp_now() if timestamp is None else timestamp
        mav.signing.sign_outgoing = True
    mav.send(msg)
    return sink.data


# ------------------------------------------------------------------ modes


def test_custom_mode_packing_matches_px4_union():
    # union { uint16 reserved; uint8 main; uint8 sub } little endian
    for mode in px4.ALL_MODES:
        raw = struct.pack("<HBB", 0, mode.main, mode.sub)
        assert mode.custom_mode == struct.unpack("<I", raw)[0]
        assert px4.unpack_custom_mode(mode.custom_mode) == (mode.main, mode.sub)
    assert px4.OFFBOARD.custom_mode == 6 << 16
    assert px4.AUTO_LOITER.custom_mode == (4 << 16) | (3 << 24)
    assert px4.lookup(4, 6) is px4.AUTO_LAND
    assert px4.lookup(3, 7) is px4.POSCTL  # non-AUTO main modes ignore the sub byte
    assert px4.lookup(4, 42) is None
    with pytest.raises(ValueError):
        px4.pack_custom_mode(256, 0)


def test_base_mode_flags():
    f = px4.base_mode_flags(px4.OFFBOARD, armed=True)
    assert f & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert f & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert f & mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    assert not px4.base_mode_flags(px4.OFFBOARD, armed=False) & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    pos = px4.base_mode_flags(px4.POSCTL, armed=False)
    assert pos & mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED and not pos & 4


# ----------------------------------------------------------------- params


def test_param_bytewise_and_c_cast_encoding():
    px = ParamStore(PX4_PARAMS, BYTEWISE)
    msg = px.value_message("COM_OBL_RC_ACT")
    assert msg.param_type == INT32 and msg.param_count == len(px)
    # bytewise: the float's bits are the int32's bits
    wire = struct.unpack("<f", struct.pack("<i", 4))[0]
    assert px.set_wire("COM_OBL_RC_ACT", wire, INT32) == 4.0
    assert (
        struct.unpack("<i", struct.pack("<f", px.value_message("COM_OBL_RC_ACT").param_value))[0]
        == 4
    )
    ap = ParamStore(PX4_PARAMS, C_CAST)
    assert ap.set_wire("COM_OBL_RC_ACT", 5.0, INT32) == 5.0
    assert ap.value_message("COM_OBL_RC_ACT").param_value == 5.0


def test_param_set_refuses_bad_values():
    px = ParamStore(PX4_PARAMS, BYTEWISE)
    with pytest.raises(ParamError):
        px.set("MIS_TAKEOFF_ALT", math.nan)
    with pytest.raises(ParamError):
        px.set("MIS_TAKEOFF_ALT", 1e6)
    with pytest.raises(ParamError):
        px.set("MAV_SYS_ID", 7)  # read only
    with pytest.raises(ParamError):
        px.set_wire("COM_OF_LOSS_T", 2.0, INT32)  # wrong type on the wire
    with pytest.raises(ParamError):
        px.get("NO_SUCH_PARAM")
    assert px.set_wire("COM_OF_LOSS_T", 2.5, REAL32) == 2.5
    assert px.get("MIS_TAKEOFF_ALT") == 2.5  # unchanged by the refusals


# ---------------------------------------------------------------- signing


def test_signing_accepts_good_rejects_bad_unsigned_and_replay():
    key = sg.key_from_passphrase("test passphrase")
    assert len(key) == 32 and key == sg.key_from_hex(key.hex())
    pol = sg.SigningPolicy(secret_key=key)
    hb = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    good = _pack(hb, key=key)
    assert pol.check(good, 0) == sg.ACCEPTED_SIGNED
    assert pol.check(good, 0) == sg.REJECTED_REPLAY  # same timestamp again
    forged = bytearray(_pack(hb, key=key, timestamp=sg.timestamp_now() + 10))
    forged[-1] ^= 0xFF
    assert pol.check(bytes(forged), 0) == sg.REJECTED_BAD_SIGNATURE
    other = _pack(hb, key=sg.key_from_passphrase("wrong"))
    assert pol.check(other, 0) == sg.REJECTED_BAD_SIGNATURE
    unsigned = _pack(hb)
    assert pol.check(unsigned, 0) == sg.REJECTED_UNSIGNED
    radio = _pack(mavlink.MAVLink_radio_status_message(1, 1, 1, 1, 1, 0, 0))
    assert pol.check(radio, mavlink.MAVLINK_MSG_ID_RADIO_STATUS) == sg.ACCEPTED_UNSIGNED
    # A forged frame with a huge timestamp must not lock the real sender out.
    bad_future = bytearray(_pack(hb, key=key, timestamp=sg.timestamp_now() + 10**9))
    bad_future[-2] ^= 0x55
    assert pol.check(bytes(bad_future), 0) == sg.REJECTED_BAD_SIGNATURE
    assert pol.check(_pack(hb, key=key), 0) == sg.ACCEPTED_SIGNED
    assert pol.counters[sg.REJECTED_REPLAY] == 1
    assert pol.counters[sg.ACCEPTED_SIGNED] == 2


def test_signing_timestamp_and_keys():
    assert sg.timestamp_now(sg.EPOCH_2015 + 1.0) == 100_000  # 10 us units
    with pytest.raises(sg.SigningKeyError):
        sg.key_from_hex("abcd")
    with pytest.raises(sg.SigningKeyError):
        sg.key_from_hex("zz" * 32)
    with pytest.raises(sg.SigningKeyError):
        sg.key_from_passphrase("")
    off = sg.SigningPolicy()
    assert off.check(b"\xfd" + b"\x00" * 20, 0) == sg.ACCEPTED_UNSIGNED


def test_stale_new_stream_is_a_replay():
    key = bytes(range(32))
    pol = sg.SigningPolicy(secret_key=key)
    hb = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    old = _pack(hb, key=key, timestamp=sg.timestamp_now() - 120 * 100_000)
    assert pol.check(old, 0) == sg.REJECTED_REPLAY


# -------------------------------------------------------------- setpoints


def _sp(
    mask,
    frame=mavlink.MAV_FRAME_LOCAL_NED,
    pos=(0, 0, 0),
    vel=(0, 0, 0),
    acc=(0, 0, 0),
    yaw=0.0,
    yaw_rate=0.0,
):
    return mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, frame, mask, *pos, *vel, *acc, yaw, yaw_rate
    )


HERE = dict(position_ned=np.array([1.0, 2.0, -3.0]), yaw_ned=0.0)


def test_velocity_setpoint_is_converted_to_enu():
    sp = S.decode_local_ned(_sp(S.MASK_VELOCITY, vel=(1.0, 2.0, -0.5)), **HERE)
    assert sp.kind == "velocity" and sp.yaw is None and sp.yaw_rate is None
    np.testing.assert_allclose(enu_to_ned(sp.vector), [1.0, 2.0, -0.5])
    np.testing.assert_allclose(sp.vector, [2.0, 1.0, 0.5])  # east, north, up


def test_yaw_and_yaw_rate_bits():
    sp = S.decode_local_ned(_sp(S.MASK_VELOCITY_YAW, vel=(1, 0, 0), yaw=0.0), **HERE)
    assert sp.yaw == pytest.approx(math.pi / 2)  # north in ENU
    assert sp.yaw_rate is None
    sp = S.decode_local_ned(_sp(S.MASK_VELOCITY_YAW_RATE, vel=(1, 0, 0), yaw_rate=0.3), **HERE)
    assert sp.yaw is None and sp.yaw_rate == pytest.approx(-0.3)
    sp = S.decode_local_ned(_sp(S.MASK_VELOCITY_ACCEL, vel=(1, 0, 0), acc=(0, 0, -1)), **HERE)
    np.testing.assert_allclose(sp.accel_ff, [0, 0, 1])


def test_position_setpoint_and_body_frame():
    sp = S.decode_local_ned(_sp(S.MASK_POSITION, pos=(4.0, 5.0, -2.0)), **HERE)
    assert sp.kind == "position"
    np.testing.assert_allclose(sp.vector, [5.0, 4.0, 2.0])
    # Body frame: velocity rotated by the heading (facing east: forward = east).
    sp = S.decode_local_ned(
        _sp(S.MASK_VELOCITY, frame=mavlink.MAV_FRAME_BODY_NED, vel=(1.0, 0.0, 0.0)),
        position_ned=np.zeros(3),
        yaw_ned=math.pi / 2,
    )
    np.testing.assert_allclose(sp.vector, [1.0, 0.0, 0.0], atol=1e-12)
    sp = S.decode_local_ned(
        _sp(S.MASK_POSITION, frame=mavlink.MAV_FRAME_BODY_NED, pos=(1.0, 0.0, 0.0)),
        position_ned=np.array([10.0, 0.0, -1.0]),
        yaw_ned=math.pi / 2,
    )
    np.testing.assert_allclose(enu_to_ned(sp.vector), [10.0, 1.0, -1.0], atol=1e-12)


@pytest.mark.parametrize(
    "msg, why",
    [
        (_sp(S.MASK_ALL_IGNORED), "ignores position, velocity and acceleration"),
        (_sp(S.MASK_VELOCITY, vel=(math.nan, 0, 0)), "not finite"),
        (_sp(S.MASK_VELOCITY, vel=(math.inf, 0, 0)), "not finite"),
        (_sp(S.MASK_VELOCITY, vel=(1e6, 0, 0)), "out of range"),
        (_sp(S.MASK_POSITION, pos=(0, 0, -1e9)), "out of range"),
        (_sp(S.MASK_VELOCITY_YAW, yaw=math.nan), "yaw"),
        (_sp(S.MASK_VELOCITY_YAW_RATE, yaw_rate=1e3), "yaw_rate"),
        (_sp(S.MASK_VELOCITY | S.IGNORE_VEL[0]), "only some axes"),
        (_sp(S.MASK_VELOCITY_ACCEL | S.FORCE_SET), "force"),
        (_sp(sum(S.IGNORE_POS) + sum(S.IGNORE_VEL) + S.IGNORE_YAW), "acceleration-only"),
        (_sp(S.MASK_VELOCITY, frame=mavlink.MAV_FRAME_GLOBAL), "coordinate_frame"),
        (_sp(S.MASK_VELOCITY, frame=mavlink.MAV_FRAME_LOCAL_OFFSET_NED), "coordinate_frame"),
    ],
)
def test_bad_setpoints_are_rejected_with_a_reason(msg, why):
    with pytest.raises(S.SetpointError, match=why):
        S.decode_local_ned(msg, **HERE)


def test_ardupilot_offset_frame_and_velocity_clamp():
    sp = S.decode_local_ned(
        _sp(S.MASK_POSITION, frame=mavlink.MAV_FRAME_LOCAL_OFFSET_NED, pos=(1, 0, 0)),
        frames=S.ARDUPILOT_FRAMES,
        **HERE,
    )
    np.testing.assert_allclose(enu_to_ned(sp.vector), [2.0, 2.0, -3.0])
    v = S.clamp_velocity(np.array([3.0, 4.0, 9.0]), 2.5, 1.0, 0.5)
    assert math.hypot(v[0], v[1]) == pytest.approx(2.5) and v[2] == 1.0
    assert S.clamp_velocity(np.array([0.0, 0.0, -9.0]), 2.5, 1.0, 0.5)[2] == -0.5


# ------------------------------------------------------------- telemetry


def test_stream_scheduler_rates_and_message_interval():
    s = StreamScheduler({"HEARTBEAT": 1.0, "ATTITUDE": 10.0})
    sent = {"HEARTBEAT": 0, "ATTITUDE": 0}
    for k in range(1001):  # 10 s at 100 Hz
        for name in s.due(k * 0.01):
            sent[name] += 1
    assert sent["HEARTBEAT"] == 11 and 99 <= sent["ATTITUDE"] <= 101
    assert s.set_interval(mavlink.MAVLINK_MSG_ID_ATTITUDE, 200_000)
    assert s.interval_us(mavlink.MAVLINK_MSG_ID_ATTITUDE) == 200_000
    assert s.set_interval(mavlink.MAVLINK_MSG_ID_ATTITUDE, -1)
    assert "ATTITUDE" not in s.due(100.0)
    assert s.set_interval(mavlink.MAVLINK_MSG_ID_ATTITUDE, 0)
    assert s.rates["ATTITUDE"] == 10.0
    assert not s.set_interval(mavlink.MAVLINK_MSG_ID_HIL_GPS, 1000)


def test_home_geodetic_offsets():
    h = Home(47.0, 8.0, 400.0)
    lat, lon, alt = h.geodetic(np.array([111.32, 0.0, -10.0]))
    assert lat == pytest.approx(47.001, abs=1e-5) and lon == 8.0 and alt == 410.0


def test_mission_list_is_empty():
    m = MissionResponder()
    req = mavlink.MAVLink_mission_request_list_message(1, 1, 0)
    req._header = mavlink.MAVLink_header(43, srcSystem=255, srcComponent=190)
    (reply,) = m.handle(req)
    assert reply.get_type() == "MISSION_COUNT" and reply.count == 0
    assert reply.target_system == 255 and reply.target_component == 190


# ------------------------------------------------------------------ link


def test_link_decodes_each_datagram_alone_and_counts_garbage():
    link = UdpLink("t", ("127.0.0.1", 0), None)
    try:
        hb = _pack(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        addr = ("127.0.0.1", 9)
        # A truncated frame must not swallow the next datagram's good frame.
        assert link.decode_datagram(hb[:-3], addr) == []
        got = link.decode_datagram(hb, addr)
        assert [r.msg.get_type() for r in got] == ["HEARTBEAT"]
        assert link.stats.truncated == 1
        # Garbage, then two frames in one datagram.
        got = link.decode_datagram(b"\x00\x13garbage" + hb + hb, addr)
        assert [r.msg.get_type() for r in got] == ["HEARTBEAT", "HEARTBEAT"]
        assert link.stats.bad_data >= 1
        # A frame with a broken CRC is dropped.
        bad = bytearray(hb)
        bad[-1] ^= 0xFF
        assert link.decode_datagram(bytes(bad), addr) == []
        # Over the socket as well.
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx.sendto(hb, link.local)
        tx.close()
        select.select([link.sock], [], [], 2.0)
        assert [r.msg.get_type() for r in link.receive()] == ["HEARTBEAT"]
    finally:
        link.close()


def test_link_bundle_packs_frames_into_few_datagrams_a_standard_parser_reads():
    """A bundle (a round's telemetry) goes out as datagrams of whole frames, at most
    MAX_BUNDLE_BYTES each, per address, in order; pymavlink reads every frame."""
    from sim.sitl.link import MAX_BUNDLE_BYTES

    tx = UdpLink("tx", ("127.0.0.1", 0), None)
    rx = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    try:
        for r in rx:
            r.bind(("127.0.0.1", 0))
        addrs = [r.getsockname() for r in rx]
        tx.begin_bundle()
        for k in range(60):
            msg = mavlink.MAVLink_named_value_int_message(k, b"K", k)
            tx.send(msg, 1, 1, to=addrs[0])
            if k % 3 == 0:
                tx.send(msg, 1, 1, to=addrs[1])
        assert tx.stats.sent == 0  # nothing leaves before the flush
        tx.flush_bundle()
        tx.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 1, 1, to=addrs[0])
        for r, want in zip(rx, (list(range(60)) + ["HB"], list(range(0, 60, 3)))):
            parser = mavlink.MAVLink(None)
            got, grams = [], 0
            while select.select([r], [], [], 1.0)[0]:
                data = r.recv(65535)
                grams += 1
                assert len(data) <= MAX_BUNDLE_BYTES
                for m in parser.parse_buffer(data) or []:
                    got.append("HB" if m.get_type() == "HEARTBEAT" else m.value)
                if len(got) == len(want):
                    break
            assert got == want
            assert grams < len(want) / 10  # bundled, not one datagram per frame
    finally:
        tx.close()
        for r in rx:
            r.close()


_LINK = UdpLink("fuzz", ("127.0.0.1", 0), None)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600))
def test_any_datagram_decodes_without_raising(data):
    link = _LINK
    before = link.stats.frames
    got = link.decode_datagram(data, ("127.0.0.1", 9))
    assert all(r.msg.get_type() != "BAD_DATA" for r in got)
    assert link.stats.frames - before == len(got)


@settings(max_examples=200, deadline=None)
@given(
    st.integers(0, 0xFFFF),
    st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=11, max_size=11),
    st.integers(0, 255),
)
def test_any_setpoint_decodes_or_is_rejected_with_setpoint_error(mask, values, frame):
    msg = mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, *values)
    try:
        sp = S.decode_local_ned(msg, **HERE)
    except S.SetpointError:
        return
    assert np.all(np.isfinite(sp.vector)) and np.all(np.abs(sp.vector) <= S.MAX_ABS_POSITION)
    assert sp.yaw is None or math.isfinite(sp.yaw)


def test_fast_obstacle_point_packing_is_byte_identical_to_pymavlink():
    class Sink:
        data = b""

        def write(self, b):
            self.data = bytes(b)

    sink = Sink()
    mav = mavlink.MAVLink(sink, srcSystem=200, srcComponent=196)
    rng = np.random.default_rng(0)
    for k in range(300):
        vals = (
            int(rng.integers(0, 2**32)),
            4,
            1,
            int(rng.integers(0, 65536)),
            *(float(v) for v in rng.uniform(-50, 50, 3)),
            0.0,
            [0.0, 100.0][k % 2],
        )
        seq = mav.seq
        mav.send(mavlink.MAVLink_obstacle_distance_3d_message(*vals))
        assert pack_obstacle_distance_3d(seq, 200, 196, *vals) == sink.data
    assert x25_crc(b"123456789") == 0x6F91  # CRC-16/MCRF4XX check value


def test_cli_argument_checks():
    from sim.sitl import cli

    assert cli._ports(None, 14540, 3, "x") == [14540, 14541, 14542]
    assert cli._ports("0,7", 1, 2, "x") == [0, 7]
    assert cli._positions("0,0,0;1,2,0,1.5", 2) == [[0, 0, 0], [1, 2, 0, 1.5]]
    assert cli._speed("max") is None and cli._speed("2.5") == 2.5
    assert cli._pairs(["ATTITUDE=20"], "rate") == {"ATTITUDE": 20.0}
    for bad in (
        lambda: cli._ports("1,2", 1, 3, "x"),
        lambda: cli._ports("a", 1, 1, "x"),
        lambda: cli._positions("0,0;1,1,1", 2),
        lambda: cli._pairs(["ATTITUDE"], "r"),
        lambda: cli._rates({"ATTITUDE": 1.0}, {"NOPE": 1.0}, "rate"),
    ):
        with pytest.raises(SystemExit):
            bad()
    args = cli.build_parser().parse_args(["crossing-fast", "-n", "2", "--lockstep"])
    assert args.vehicles == 2 and args.lockstep and args.speed == 1.0


def test_px4_custom_mode_is_decoded_in_one_place():
    """Issue 12: PX4's custom_mode packing lives in sim/sitl/px4_modes.py only."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "sim"
    pattern = re.compile(r"(custom_mode\s*>>|\bsub\s*<<\s*24|\bmain\s*<<\s*16)")
    offenders = [
        str(p.relative_to(root))
        for p in root.rglob("*.py")
        if p.name != "px4_modes.py" and pattern.search(p.read_text())
    ]
    assert offenders == []


def test_batch_obstacle_point_packing_is_byte_identical_to_pymavlink():
    """A whole scan packed at once (the publisher's path): every frame as pymavlink packs
    it, sequence numbers wrapping, for both frames the publisher sends and any ids."""
    from sim.sitl.obstacle_publisher import OD3D_FRAME_LEN, pack_obstacle_distance_3d_batch

    class Sink:
        data = b""

        def write(self, b):
            self.data = bytes(b)

    rng = np.random.default_rng(1)
    for trial in range(12):
        sink = Sink()
        sysid, compid = int(rng.integers(1, 256)), int(rng.integers(0, 256))
        mav = mavlink.MAVLink(sink, srcSystem=sysid, srcComponent=compid)
        mav.seq = int(rng.integers(0, 256))
        n = int(rng.integers(1, 400))
        ms = int(rng.integers(0, 2**32))
        sensor = int(rng.integers(0, 5))
        frame = [mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD][trial % 2]
        ids = rng.integers(0, 65536, n)
        xyz = rng.uniform(-200, 200, (n, 3)) * rng.choice([1e-6, 1.0, 1e3], (n, 3))
        xyz[0] = (0.0, -0.0, 1e-40)  # zeros and a float32 subnormal
        rmin, rmax = float(rng.uniform(0, 1)), float(rng.uniform(1, 200))
        seq0 = mav.seq
        want = []
        for pid, (x, y, z) in zip(ids.tolist(), xyz.tolist()):
            mav.send(
                mavlink.MAVLink_obstacle_distance_3d_message(
                    ms, sensor, frame, pid, x, y, z, rmin, rmax
                )
            )
            want.append(sink.data)
        got = pack_obstacle_distance_3d_batch(
            seq0, sysid, compid, ms, sensor, frame, ids, xyz, rmin, rmax
        )
        assert len(got) == n * OD3D_FRAME_LEN
        assert got == b"".join(want)
    with pytest.raises(ValueError):
        pack_obstacle_distance_3d_batch(0, 1, 1, 0, 0, 0, np.zeros(1), np.zeros((1, 3)), 0, 1)


_ZEROISH = st.one_of(st.just(0.0), st.just(-0.0), st.floats(-50.0, 50.0, width=32))


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from([S.MASK_VELOCITY, S.MASK_VELOCITY_ACCEL, S.MASK_POSITION, S.MASK_VELOCITY_YAW]),
    st.sampled_from(S.ARDUPILOT_FRAMES),
    st.lists(_ZEROISH, min_size=9, max_size=9),
    st.lists(_ZEROISH, min_size=3, max_size=3),
    st.floats(-3.0, 3.0),
)
def test_setpoint_decode_gives_the_numbers_of_the_matrix_path(mask, frame, values, here, yaw):
    """The float fast path (no rotation) and the matrix path (body frames) give the
    numbers of ``ned_to_enu(R @ v)`` (+ the position for offset frames), bit for bit."""
    from flightvf.frames import ned_to_enu

    pos, vel, acc = values[:3], values[3:6], values[6:]
    msg = _sp(mask, frame=frame, pos=pos, vel=vel, acc=acc)
    pos32 = np.array([msg.x, msg.y, msg.z], dtype=float)
    vel32 = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
    acc32 = np.array([msg.afx, msg.afy, msg.afz], dtype=float)
    sp = S.decode_local_ned(
        msg, position_ned=np.array(here), yaw_ned=yaw, frames=S.ARDUPILOT_FRAMES
    )
    body = frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED)
    offset = frame != mavlink.MAV_FRAME_LOCAL_NED
    R = S._yaw_rotation(yaw) if body else np.eye(3)

    def same(a, b):
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        assert a.tobytes() == b.tobytes() or (np.array_equal(a, b) and not body), (a, b)
        if not body:  # the fast path: signed zeros too
            assert np.array_equal(np.signbit(a), np.signbit(b)), (a, b)

    if mask == S.MASK_POSITION:
        same(sp.vector, ned_to_enu(R @ pos32 + (np.array(here) if offset else 0.0)))
    else:
        same(sp.vector, ned_to_enu(R @ vel32))
    if mask == S.MASK_VELOCITY_ACCEL:
        same(sp.accel_ff, ned_to_enu(R @ acc32))


def _link_decode(data: bytes, fast: bool, monkeypatch) -> tuple[list, tuple]:
    """What a fresh link decodes from one datagram, with or without the fast decoder."""
    import sim.sitl.link as L

    with monkeypatch.context() as mp:
        if not fast:
            mp.setattr(L, "decode_frames", lambda d: ([], d))
        link = UdpLink("t", ("127.0.0.1", 0), None)
        try:
            got = link.decode_datagram(data, ("127.0.0.1", 9))
            st_ = link.stats
            return got, (st_.frames, st_.bad_data, st_.truncated, st_.rejected_signature)
        finally:
            link.close()


def _same_msg(a, b) -> None:
    assert type(a) is type(b)
    assert a.to_dict() == b.to_dict()
    assert a.get_msgbuf() == b.get_msgbuf() and a.get_srcSystem() == b.get_srcSystem()
    assert a.get_srcComponent() == b.get_srcComponent() and a.get_seq() == b.get_seq()


@settings(max_examples=150, deadline=None)
@given(
    st.lists(st.sampled_from(["sp", "hb", "cmd", "param"]), min_size=1, max_size=5),
    st.sampled_from(["none", "crc", "signed", "cut", "v1", "garbage"]),
    st.data(),
)
def test_link_fast_decoder_reads_a_datagram_as_pymavlink_does(kinds, damage, data):
    """The link's fast decoder (unsigned MAVLink 2) against pymavlink's parser alone: the
    same messages, the same counts of frames, bad data and truncation, for good datagrams
    and ones with a damaged, signed, cut, MAVLink 1 or garbage frame among them."""
    monkeypatch = pytest.MonkeyPatch()
    build = {
        "sp": lambda: _sp(S.MASK_VELOCITY, vel=(1.0, -2.0, 0.25)),
        "hb": lambda: mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3),
        "cmd": lambda: mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
        "param": lambda: mavlink.MAVLink_param_request_read_message(1, 1, b"MPC_XY_VEL_MAX", -1),
    }
    frames = [_pack(build[k]()) for k in kinds]
    k = data.draw(st.integers(0, len(frames) - 1))
    bad = bytearray(frames[k])
    if damage == "crc":
        bad[-1] ^= 0x5A
    elif damage == "signed":
        bad = bytearray(_pack(build[kinds[k]](), key=b"k" * 32))
    elif damage == "cut":
        bad = bad[: max(1, len(bad) - 3)]
        frames = frames[: k + 1]
    elif damage == "v1":
        bad[0] = 0xFE
    elif damage == "garbage":
        bad = bytearray(b"\x13\x00zz") + bad
    frames[k] = bytes(bad)
    datagram = b"".join(frames)
    try:
        fast, fast_counts = _link_decode(datagram, True, monkeypatch)
        ref, ref_counts = _link_decode(datagram, False, monkeypatch)
    finally:
        monkeypatch.undo()
    assert fast_counts == ref_counts
    assert len(fast) == len(ref)
    for a, b in zip(fast, ref):
        _same_msg(a.msg, b.msg)
        assert a.signed == b.signed


@settings(max_examples=200, deadline=None)
@given(st.lists(_ZEROISH, min_size=9, max_size=9))
def test_snapshot_vectors_are_the_numbers_of_enu_to_ned(values):
    """The snapshot swaps position, velocity and home as floats: bit for bit (signed zeros
    too) what enu_to_ned gives."""
    from types import SimpleNamespace

    from sim.sitl.telemetry import snapshot

    pos, vel, home = (np.array(values[k : k + 3]) for k in (0, 3, 6))
    state = SimpleNamespace(
        pos=pos, vel=vel, quat_xyzw=(0.0, 0.0, 0.0, 1.0), omega_body=(0.0, 0.0, 0.0), t=1.0
    )
    s = snapshot(1.0, state, home)
    for got, ref in ((s.pos_ned, pos), (s.vel_ned, vel), (s.home_ned, home)):
        assert got.dtype == float and got.tobytes() == enu_to_ned(ref).tobytes(), (got, ref)


def test_a_lockstep_tick_sends_its_point_scan_before_the_vehicle_state():
    """A commander ticks once its vehicle clock moved (the state of the tick arrived): the
    tick's surface points must be in its socket by then, so they go first. Sent after the
    state, whether a tick saw its scan depended on how fast the simulator packed it."""
    from sim.sitl import cli

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    argv = ["paper-3d-dynamic", "-n", "1", "--api-ports", str(rx.getsockname()[1]), "--no-gcs"]
    rt = cli.build_runtime(cli.build_parser().parse_args([*argv, "--lockstep"]))
    parser = mavlink.MAVLink(None)
    ticks_with_points = 0
    try:
        for _ in range(12):
            rt._step(10)
            rt._telemetry(tick=True)
            kinds = []  # per datagram: the message types in it, in arrival order
            while True:
                try:
                    data = rx.recv(65535)
                except BlockingIOError:
                    break
                kinds.append({m.get_type() for m in parser.parse_buffer(data) or []})
            state = [k for k, types in enumerate(kinds) if "SYSTEM_TIME" in types]
            points = [k for k, types in enumerate(kinds) if "OBSTACLE_DISTANCE_3D" in types]
            assert len(state) == 1, kinds
            if points:
                ticks_with_points += 1
                assert max(points) < state[0], kinds
    finally:
        rt.close()
        rt.world.close()
        rx.close()
    assert ticks_with_points >= 3


@settings(max_examples=100, deadline=None)
@given(st.lists(_ZEROISH, min_size=9, max_size=9))
def test_odometry_of_a_pose_carries_enu_to_ned_numbers(values):
    """The pose stream swaps position, velocity and angular velocity as floats: the
    ODOMETRY fields are enu_to_ned's numbers (float32 on the wire) of the pose's."""
    from types import SimpleNamespace

    from sim.sitl.obstacle_publisher import ObstaclePublisher

    sent = []
    link = SimpleNamespace(send=lambda m, sysid, compid: sent.append(m))
    pub = ObstaclePublisher(SimpleNamespace(), 0, link)
    p, v, w = (np.array(values[k : k + 3]) for k in (0, 3, 6))
    pose = SimpleNamespace(
        t=1.0, position=p, velocity=v, angular_velocity=w, quat_xyzw=(0, 0, 0, 1), body_index=0
    )
    pub._send_pose(pose)
    (m,) = sent
    for got, ref in (
        ((m.x, m.y, m.z), enu_to_ned(p)),
        ((m.vx, m.vy, m.vz), enu_to_ned(v)),
        ((m.rollspeed, m.pitchspeed, m.yawspeed), enu_to_ned(w)),
    ):
        assert np.array(got, dtype=float).tobytes() == ref.tobytes(), (got, ref)
