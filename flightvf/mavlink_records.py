"""Shared wire records of MAVLink 2, below the simulator and the commander (which must
not import each other), without a link and without importing pymavlink.

- The obstacle point stream: the simulator packs a whole scan of OBSTACLE_DISTANCE_3D
  frames at once and the commander decodes a datagram of them at once; both need the
  payload's record layout and MAVLink's X.25 checksum over many frames, in numpy.
- :class:`FrameDecoder`: whole unsigned MAVLink 2 frames decoded into the objects
  pymavlink builds, about a fifth of pymavlink's per-byte parser; both ends read their
  traffic with it. The caller hands in its pymavlink dialect module.

The CRC runs down the columns two bytes a step through a 64 Ki-entry table: for a
reflected 16-bit CRC, feeding the little-endian word w from state c is T16[c ^ w].
"""

from __future__ import annotations

import numpy as np

__all__ = ["OD3D_RECORD", "FrameDecoder", "x25_crc_rows"]

# OBSTACLE_DISTANCE_3D's payload in wire order (MAVLink 2 sorts fields by size).
OD3D_RECORD = np.dtype(
    [("t", "<u4"), ("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("mn", "<f4"), ("mx", "<f4"),
     ("id", "<u2"), ("type", "u1"), ("frame", "u1")]
)  # fmt: skip


def _crc16_word_table() -> np.ndarray:
    t8 = np.zeros(256, dtype=np.uint32)
    for b in range(256):
        c = b
        for _ in range(8):
            c = (c >> 1) ^ 0x8408 if c & 1 else c >> 1
        t8[b] = c
    v = np.arange(1 << 16, dtype=np.uint32)
    for _ in range(2):
        v = (v >> 8) ^ t8[v & 0xFF]
    return v.astype(np.uint16)


_CRC16_WORD = _crc16_word_table()


def x25_crc_rows(rows: np.ndarray) -> np.ndarray:
    """X.25 CRC (CRC-16/MCRF4XX, init 0xFFFF) of every row of an (N, 2k) uint8 array."""
    words = np.ascontiguousarray(rows).view("<u2")
    crc = np.full(len(rows), 0xFFFF, dtype=np.uint16)
    for k in range(words.shape[1]):
        crc = _CRC16_WORD[crc ^ words[:, k]]
    return crc


class FrameDecoder:
    """The unsigned MAVLink 2 frames at the start of a datagram, decoded as pymavlink's
    ``decode`` does (same classes and fields, ``_msgbuf``, ``_payload``, ``_crc``,
    ``_header``); the CRC checked with the dialect's ``mcrf4xx``.

    ``decode(data) -> (messages, rest)``: ``rest`` begins at the first frame this path
    does not take on (MAVLink 1, signed, an unknown id, a failed CRC, a cut frame), for
    pymavlink to parse and count in order, as it would have.

    ``dialect``: a pymavlink dialect module (``mavlink_map``, ``mcrf4xx``,
    ``MAVLink_header``), passed in so that this floor does not import pymavlink."""

    def __init__(self, dialect) -> None:
        self._map = dialect.mavlink_map
        self._mcrf4xx = dialect.mcrf4xx
        self._header = dialect.MAVLink_header
        self._plans: dict[int, tuple] = {}

    def _plan(self, msgid: int) -> tuple | None:
        """(class, struct, size, crc extra, fields) of a message id: ``fields`` holds
        (index into the unpacked tuple, array length) in the constructor's order
        (MAVLink 2 sends fields sorted by size)."""
        plan = self._plans.get(msgid)
        if plan is None:
            cls = self._map.get(msgid)
            if cls is None:
                return None
            lengths = cls.lengths
            fields = tuple((sum(lengths[:order]), lengths[order]) for order in cls.orders)
            plan = (cls, cls.unpacker, cls.unpacker.size, cls.crc_extra, fields)
            self._plans[msgid] = plan
        return plan

    def decode(self, data: bytes) -> tuple[list, bytes]:
        out: list = []
        i, n = 0, len(data)
        mcrf4xx, header, plans = self._mcrf4xx, self._header, self._plans
        while i < n:
            if data[i] != 0xFD or i + 12 > n or data[i + 2] != 0:  # not v2, cut, or signed
                break
            plen = data[i + 1]
            end = i + 12 + plen
            msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
            plan = plans.get(msgid) or self._plan(msgid)
            if end > n or plan is None:
                break
            cls, unpacker, size, crc_extra, fields = plan
            frame = data[i:end]
            crc = frame[-2] | (frame[-1] << 8)
            if mcrf4xx(frame[1:-2] + bytes((crc_extra,)), 0xFFFF) != crc:
                break
            payload = frame[10:-2]
            if plen < size:
                payload += bytes(size - plen)  # MAVLink 2 trims trailing zero bytes
            t = unpacker.unpack(payload[:size])
            args = []
            for tip, length in fields:
                f = t[tip]
                if length == 1 or isinstance(f, bytes):
                    args.append(f.rstrip(b"\x00") if isinstance(f, bytes) else f)
                else:
                    args.append(list(t[tip : tip + length]))
            m = cls(*args)
            m._signed = False
            m._msgbuf = bytearray(frame)
            m._payload = bytearray(frame[6:-2])
            m._crc = crc
            m._header = header(msgid, 0, frame[3], plen, frame[4], frame[5], frame[6])
            out.append(m)
            i = end
        return out, data[i:]
