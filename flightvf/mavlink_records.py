"""Shared wire records of the obstacle point stream, in numpy (no link, no pymavlink).

The simulator packs a whole scan of OBSTACLE_DISTANCE_3D frames at once and the
commander decodes a datagram of them at once; both need the payload's record layout and
MAVLink's X.25 checksum over many frames. They live here, below both, because the
simulator and the commander must not import each other.

The CRC runs down the columns two bytes a step through a 64 Ki-entry table: for a
reflected 16-bit CRC, feeding the little-endian word w from state c is T16[c ^ w].
"""

from __future__ import annotations

import numpy as np

__all__ = ["OD3D_RECORD", "x25_crc_rows"]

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
