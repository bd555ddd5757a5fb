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

from bridge.wire import mavlink

OBSTACLE_DISTANCE_3D_ID = mavlink.MAVLINK_MSG_ID_OBSTACLE_DISTANCE_3D
_OD3D_CRC_EXTRA = mavlink.MAVLink_obstacle_distance_3d_message.crc_extra
_OD3D = struct.Struct("<IfffffHBB")  # wire order: time_boot_ms, x, y, z, min, max, id, type, frame
_REV8 = bytes(int(f"{b:08b}"[::-1], 2) for b in range(256))


def x25_crc(data: bytes) -> int:
    """MAVLink's CRC-16/MCRF4XX, via the C CRC-CCITT of binascii on bit-reversed bytes."""
    c = binascii.crc_hqx(data.translate(_REV8), 0xFFFF)
    return int(f"{c:016b}"[::-1], 2)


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
