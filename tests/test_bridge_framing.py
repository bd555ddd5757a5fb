"""The commander's fast frame decoder (bridge.framing.decode_frames) against pymavlink's
own parser: for every message of the dialect, random field values, trimmed payloads,
several frames to a datagram, and damaged or signed frames handed on in order."""

from __future__ import annotations

import random
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge.framing import decode_frames
from bridge.wire import mavlink

CLASSES = sorted(mavlink.mavlink_map.values(), key=lambda c: c.id)
INT_RANGES = {
    "uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535),
    "int16_t": (-32768, 32767), "uint32_t": (0, 2**32 - 1), "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1), "int64_t": (-(2**63), 2**63 - 1),
}  # fmt: skip


class _Sink:
    def __init__(self) -> None:
        self.data = b""

    def write(self, b) -> None:
        self.data += bytes(b)


def _random(cls, rng: random.Random):
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    args = []
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
        n = lengths.get(name, 0)
        zero = rng.random() < 0.3  # zero fields: MAVLink 2 trims the payload's tail
        if ftype == "char":
            args.append(
                b"" if zero else bytes(rng.randrange(32, 127) for _ in range(rng.randrange(n + 1)))
            )
        elif ftype in ("float", "double"):
            # float32 values: what a float field carries, so the round trip is exact
            f32 = [struct.unpack("<f", struct.pack("<f", rng.uniform(-1e6, 1e6)))[0]]
            vals = [0.0 if zero else f32[0] for _ in range(max(n, 1))]
            args.append(vals if n else vals[0])
        else:
            lo, hi = INT_RANGES[ftype]
            vals = [0 if zero else rng.randint(lo, hi) for _ in range(max(n, 1))]
            args.append(vals if n else vals[0])
    return cls(*args)


def _same(a, b) -> None:
    assert type(a) is type(b)
    assert a.to_dict() == b.to_dict()
    assert a._msgbuf == b._msgbuf and a._payload == b._payload and a._crc == b._crc
    assert vars(a._header) == vars(b._header)
    assert a.get_srcSystem() == b.get_srcSystem() and a.get_seq() == b.get_seq()


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.msgname)
def test_every_message_decodes_as_pymavlink_decodes_it(cls):
    rng = random.Random(cls.id)
    sink = _Sink()
    enc = mavlink.MAVLink(sink, srcSystem=7, srcComponent=42)
    msgs = [_random(cls, rng) for _ in range(4)]
    for m in msgs:
        enc.send(m)
    ref = mavlink.MAVLink(None).parse_buffer(sink.data)
    got, rest = decode_frames(sink.data)
    assert rest == b"" and len(got) == len(ref) == 4
    for a, b in zip(ref, got):
        _same(a, b)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from(CLASSES), min_size=1, max_size=6), st.integers(0, 2**32),
       st.sampled_from(["none", "crc", "signed", "cut", "v1"]), st.data())  # fmt: skip
def test_a_datagram_decodes_up_to_what_pymavlink_must_read(classes, seed, damage, data):
    """Frames before a damaged, signed, cut or MAVLink 1 frame are decoded; from it on the
    bytes are handed on unchanged (pymavlink counts them as it always did)."""
    rng = random.Random(seed)
    frames = []
    for cls in classes:
        sink = _Sink()
        mavlink.MAVLink(sink, srcSystem=1, srcComponent=1).send(_random(cls, rng))
        frames.append(sink.data)
    k = data.draw(st.integers(0, len(frames) - 1))
    bad = bytearray(frames[k])
    if damage == "crc":
        bad[-1] ^= 0x5A
    elif damage == "signed":
        bad[2] |= 0x01
    elif damage == "cut":
        bad = bad[: max(1, len(bad) - 3)]
        frames = frames[: k + 1]  # a cut frame ends the datagram
    elif damage == "v1":
        bad[0] = 0xFE
    frames[k] = bytes(bad)
    datagram = b"".join(frames)
    got, rest = decode_frames(datagram)
    if damage == "none":
        assert rest == b"" and len(got) == len(frames)
    else:
        assert len(got) == k and rest == b"".join(frames[k:])
    ref = mavlink.MAVLink(None).parse_buffer(b"".join(frames[: len(got)])) or []
    for a, b in zip(ref, got):
        _same(a, b)


def test_the_simulator_packs_every_message_as_pymavlink_does():
    """sim.sitl.link.pack_frame (the simulator's packer) against pymavlink's encoder,
    byte for byte, with the encoder's sequence numbers; the fast decoder reads it back."""
    from sim.sitl.link import pack_frame

    for cls in CLASSES:
        rng = random.Random(cls.id)
        for k in range(3):
            msg = _random(cls, rng)
            sink = _Sink()
            enc = mavlink.MAVLink(sink, srcSystem=3, srcComponent=196)
            enc.seq = 250 + k
            enc.send(msg)
            buf = pack_frame(msg, 250 + k, 3, 196)
            if "char" in cls.fieldtypes:
                assert buf is None  # text fields stay with pymavlink
                continue
            assert buf == sink.data, cls.msgname
            (got,), rest = decode_frames(buf)
            assert rest == b"" and got.to_dict() == msg.to_dict()


def test_a_message_class_with_its_own_pack_keeps_it():
    """The simulator's TIMESYNC reply adds the MAVLink 2 extension fields pymavlink's
    class lacks (its own ``pack``): the fast packer must not pack it as a plain TIMESYNC
    (it did: the requester's ids were lost, test_sitl_px4_compat caught it)."""
    from sim.sitl.link import pack_frame
    from sim.sitl.messages import TimesyncReply

    assert pack_frame(TimesyncReply(1, 2, 255, 190), 0, 1, 1) is None
    assert pack_frame(mavlink.MAVLink_timesync_message(1, 2), 0, 1, 1) is not None


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from(CLASSES), min_size=0, max_size=6), st.integers(0, 2**32),
       st.binary(max_size=8), st.booleans())  # fmt: skip
def test_split_obstacle_points_shortcut_is_the_loop(classes, seed, tail, cut):
    """A datagram without OBSTACLE_DISTANCE_3D's id bytes skips the frame loop: the same
    (no points, the datagram itself) as the loop gives, garbage and cut frames included."""
    import bridge.framing as F

    rng = random.Random(seed)
    sink = _Sink()
    enc = mavlink.MAVLink(sink, srcSystem=1, srcComponent=1)
    for cls in classes:
        enc.send(_random(cls, rng))
    data = sink.data[:-3] if cut and sink.data else sink.data
    data += tail
    fast = F.split_obstacle_points(data)
    saved = F._OD3D_ID_WIRE
    try:
        F._OD3D_ID_WIRE = b""  # always "in" a datagram: the loop runs
        loop = F.split_obstacle_points(data)
    finally:
        F._OD3D_ID_WIRE = saved
    assert fast == loop
