"""The obstacle point flood's fast path: OBSTACLE_DISTANCE_3D frames split out of datagrams.

One OBSTACLE_DISTANCE_3D per surface point, hundreds per scan: pymavlink's Python decoder
(~30 us a message) cannot keep up with a simulator at N x real time, and the COMMAND_ACKs
queue behind the points. MAVLink 2 frames of this one message are split out of each
datagram here, CRC- (and signature-) checked and decoded with struct; everything else
goes to pymavlink.
"""

from __future__ import annotations

import binascii
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from bridge.wire import mavlink
from flightvf.mavlink_records import OD3D_RECORD as _OD3D_DTYPE
from flightvf.mavlink_records import FrameDecoder, x25_crc_rows

OBSTACLE_DISTANCE_3D_ID = mavlink.MAVLINK_MSG_ID_OBSTACLE_DISTANCE_3D
_OD3D_CRC_EXTRA = mavlink.MAVLink_obstacle_distance_3d_message.crc_extra
_OD3D = struct.Struct("<IfffffHBB")  # wire order: time_boot_ms, x, y, z, min, max, id, type, frame
_REV8 = bytes(int(f"{b:08b}"[::-1], 2) for b in range(256))


def x25_crc(data: bytes) -> int:
    """MAVLink's CRC-16/MCRF4XX, via the C CRC-CCITT of binascii on bit-reversed bytes."""
    c = binascii.crc_hqx(data.translate(_REV8), 0xFFFF)
    return int(f"{c:016b}"[::-1], 2)


_OD3D_ID_WIRE = bytes(
    (
        OBSTACLE_DISTANCE_3D_ID & 0xFF,
        (OBSTACLE_DISTANCE_3D_ID >> 8) & 0xFF,
        OBSTACLE_DISTANCE_3D_ID >> 16,
    )
)  # the message id as a frame carries it (bytes 7..9)


def split_obstacle_points(
    data: bytes,
    decode: bool = True,
    gate: Callable[[int], bool] | None = None,
    verify: Callable[[bytes, int, int], bool] | None = None,
    allow_unsigned: bool = True,
) -> tuple[list[tuple], bytes]:
    """OBSTACLE_DISTANCE_3D frames of a datagram decoded; the rest of the bytes.

    Each decoded point is (src_system, src_component, time_boot_ms, obstacle_id, frame,
    x, y, z); a frame that fails its CRC (or its signature) gives None. With
    ``decode=False`` the frames are only skipped; ``gate(time_boot_ms)`` False skips a
    frame before its CRC (scans the receiver does not want, e.g. above its rate limit).
    Signed frames are checked by ``verify(frame, src_system, src_component)`` --
    pymavlink's own ``check_signature``, so key, replay window and stream timestamps
    are the link's -- or, without ``verify``, left to pymavlink with the rest.
    Unsigned frames are refused when ``allow_unsigned`` is False.
    """
    if _OD3D_ID_WIRE not in data:
        # No frame can be one (the vehicle's state bundle of every tick): the loop below
        # would copy the datagram frame by frame into ``rest``.
        return [], bytes(data)
    points: list[tuple] = []
    rest = bytearray()
    i, n = 0, len(data)
    unpack_t = struct.Struct("<I").unpack_from
    while i < n:
        if data[i] != 0xFD or i + 10 > n:
            rest += data[i:]
            break
        plen = data[i + 1]
        signed = data[i + 2] & 0x01
        end = i + 12 + plen + (13 if signed else 0)
        if end > n:
            rest += data[i:]
            break
        msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        if msgid != OBSTACLE_DISTANCE_3D_ID or (signed and verify is None):
            rest += data[i:end]
            i = end
            continue
        if not decode or plen < 4 or (gate is not None and not gate(unpack_t(data, i + 10)[0])):
            i = end
            continue
        if signed:
            if not verify(bytes(data[i:end]), data[i + 5], data[i + 6]):
                points.append(None)
                i = end
                continue
        elif not allow_unsigned:
            points.append(None)
            i = end
            continue
        body = data[i + 1 : i + 10 + plen]
        crc = data[i + 10 + plen] | (data[i + 11 + plen] << 8)
        if x25_crc(bytes(body) + bytes((_OD3D_CRC_EXTRA,))) == crc and plen <= _OD3D.size:
            payload = bytes(data[i + 10 : i + 10 + plen]) + bytes(_OD3D.size - plen)
            tb, x, y, z, _mn, _mx, oid, _st, frame = _OD3D.unpack(payload)
            if math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
                points.append((data[i + 5], data[i + 6], tb, oid, frame, x, y, z))
        else:
            points.append(None)
        i = end
    return points, bytes(rest)


# ---------------------------------------------------------------------------
# Whole datagrams of points at once
# ---------------------------------------------------------------------------
#
# A scan's frames come 35 to a datagram, and most datagrams hold nothing else: then the
# datagram is one (N, 40) byte array (an unsigned, untrimmed OBSTACLE_DISTANCE_3D frame is
# 40 bytes: its last payload byte, the frame, is never 0 for the frames points use), the
# CRC runs down its columns two bytes a step through a 64 Ki-entry table (for a reflected
# 16-bit CRC, feeding the word w from state c is T16[c ^ w]), and the payload is a numpy
# record view. Anything else (signed frames, other messages, a trimmed payload, garbage)
# goes the frame-by-frame way above.

OD3D_FRAME_LEN = 12 + _OD3D.size
_OD3D_ID_BYTES = np.array(
    [OBSTACLE_DISTANCE_3D_ID & 0xFF, (OBSTACLE_DISTANCE_3D_ID >> 8) & 0xFF,
     OBSTACLE_DISTANCE_3D_ID >> 16], dtype=np.uint8,
)  # fmt: skip


@dataclass
class PointBatch:
    """Decoded OBSTACLE_DISTANCE_3D points, one row each (frames that failed their CRC or
    carry a non-finite point are not in it: ``bad`` counts them)."""

    src_system: np.ndarray  # uint8
    src_component: np.ndarray  # uint8
    time_boot_ms: np.ndarray  # uint32
    obstacle_id: np.ndarray  # uint16
    frame: np.ndarray  # uint8
    xyz: np.ndarray  # (N, 3) float64, the frame's coordinates
    bad: int = 0

    def __len__(self) -> int:
        return len(self.time_boot_ms)

    def tuples(self) -> list[tuple]:
        """The points as :func:`split_obstacle_points` gives them."""
        return [
            (s, c, t, i, f, x, y, z)
            for s, c, t, i, f, (x, y, z) in zip(
                self.src_system.tolist(), self.src_component.tolist(),
                self.time_boot_ms.tolist(), self.obstacle_id.tolist(),
                self.frame.tolist(), self.xyz.tolist(),
            )
        ]  # fmt: skip

    @classmethod
    def from_tuples(cls, points: list[tuple], bad: int = 0) -> PointBatch:
        a = np.array([p[:5] for p in points], dtype=np.int64).reshape(-1, 5)
        xyz = np.array([p[5:] for p in points], dtype=float).reshape(-1, 3)
        return cls(
            a[:, 0].astype(np.uint8), a[:, 1].astype(np.uint8), a[:, 2].astype(np.uint32),
            a[:, 3].astype(np.uint16), a[:, 4].astype(np.uint8), xyz, bad,
        )  # fmt: skip


_OD3D_HEAD = bytes((_OD3D.size, 0, 0))  # length, incompat (unsigned), compat


def looks_like_points(data: bytes) -> bool:
    """Does this datagram start like a run of unsigned OBSTACLE_DISTANCE_3D frames of
    the batch path's length? (A cheap look; :func:`decode_point_datagram` checks all.)"""
    return (
        len(data) % OD3D_FRAME_LEN == 0
        and len(data) > 0
        and data[0] == 0xFD
        and data[1:4] == _OD3D_HEAD
        and data[7:10] == _OD3D_ID_BYTES.tobytes()
    )


def decode_point_datagram(
    data: bytes, gate: Callable[[int], bool] | None = None
) -> PointBatch | None:
    """A datagram (or several joined: numpy's cost is per call, so a scan's datagrams go
    at once) of nothing but unsigned OBSTACLE_DISTANCE_3D frames, decoded at once; None
    when it holds anything else (then :func:`split_obstacle_points` reads it).

    ``gate(time_boot_ms)`` as in :func:`split_obstacle_points`: frames of a scan it
    refuses are dropped uncounted (it is asked once per run of equal times, in order).
    """
    n, rem = divmod(len(data), OD3D_FRAME_LEN)
    if n == 0 or rem:
        return None
    rows = np.frombuffer(data, dtype=np.uint8).reshape(n, OD3D_FRAME_LEN)
    if not (
        np.all(rows[:, 0] == 0xFD)
        and np.all(rows[:, 1] == _OD3D.size)
        and np.all(rows[:, 2] == 0)  # incompat flags: unsigned
        and np.all(rows[:, 7:10] == _OD3D_ID_BYTES)
    ):
        return None
    pay = rows[:, 10:38].copy().view(_OD3D_DTYPE).reshape(n)
    keep = np.ones(n, dtype=bool)
    if gate is not None:
        t = pay["t"]
        starts = np.flatnonzero(np.r_[True, t[1:] != t[:-1]])
        ends = np.r_[starts[1:], n]
        for a, b in zip(starts.tolist(), ends.tolist()):
            if not gate(int(t[a])):
                keep[a:b] = False
        if not keep.any():
            return PointBatch(*(np.zeros(0, dtype=d) for d in "BBIHB"), np.zeros((0, 3)))
    body = np.empty((n, 38), dtype=np.uint8)
    body[:, :37] = rows[:, 1:38]
    body[:, 37] = _OD3D_CRC_EXTRA
    crc_ok = x25_crc_rows(body) == (
        rows[:, 38].astype(np.uint16) | (rows[:, 39].astype(np.uint16) << 8)
    )
    xyz = np.stack([pay["x"], pay["y"], pay["z"]], axis=1).astype(float)
    good = keep & crc_ok & np.all(np.isfinite(xyz), axis=1)
    # The frame-by-frame path counts a CRC failure, not a non-finite point: the same here.
    bad = int(np.count_nonzero(keep & ~crc_ok))
    return PointBatch(
        rows[good, 5], rows[good, 6], pay["t"][good], pay["id"][good], pay["frame"][good],
        xyz[good], bad,
    )  # fmt: skip


# ---------------------------------------------------------------------------
# Every other unsigned frame: pymavlink's message objects without its byte parser
# ---------------------------------------------------------------------------
#
# A lockstep tick brings the commander a datagram of ~8 telemetry frames (SYSTEM_TIME,
# LOCAL_POSITION_NED, ATTITUDE_QUATERNION, ODOMETRY, ...). pymavlink's parse_buffer
# walks it a byte state machine at a time (~30 us a frame on this machine); the frames
# of a datagram are whole (UDP), so each is cut out by its length byte, checked with the
# same C CRC pymavlink uses (fastcrc's mcrf4xx + the message's CRC extra) and unpacked
# with the message's own struct, into the object pymavlink's decode builds. Anything the
# fast path does not take (MAVLink 1, signed, unknown id, a failed CRC, a cut frame) goes
# to pymavlink with the rest of the datagram, in order, so it is counted as before.

decode_frames = FrameDecoder(mavlink).decode
