"""The tracker's random subsets inside compiled code, on numpy's own stream.

ICP works on random subsets of a track's points, drawn with the tracker's
``np.random.default_rng(seed)`` as ``rng.integers(0, n, m)``. Calling numpy from the
compiled measurement would cost a round trip per draw (or ~17 µs to hand the
Generator to numba), so the draws are made here, in numba, on a copy of the
generator's state, which is written back once per scan: the same numbers in the
same order as numpy's (``tests/test_cloud_fast.py``), so the fast tracker and its
reference draw the same subsets.

What is reproduced: numpy's default bit generator PCG64 (128-bit LCG, multiplier
0x2360ED051FC65DA44385DF649FCCF645, XSL-RR output of the stepped state), its
``next_uint32`` (the low half of a 64-bit output, the high half kept for the next
call: ``has_uint32``/``uinteger``) and ``Generator.integers`` for int64 bounds
below 2³² (Lemire's multiply-and-reject on 32-bit draws).

The state is a uint64 array [state_hi, state_lo, inc_hi, inc_lo, has_uint32, uinteger].
"""

from __future__ import annotations

import numpy as np

from ._numba import jit

__all__ = ["load_state", "store_state", "integers"]

_M64 = (1 << 64) - 1
_MUL_HI = np.uint64(0x2360ED051FC65DA4)
_MUL_LO = np.uint64(0x4385DF649FCCF645)


def load_state(rng: np.random.Generator) -> np.ndarray | None:
    """The PCG64 state of ``rng`` as the kernels' array (None for another bit generator)."""
    st = rng.bit_generator.state
    if st.get("bit_generator") != "PCG64":
        return None
    s, inc = st["state"]["state"], st["state"]["inc"]
    return np.array(
        [s >> 64, s & _M64, inc >> 64, inc & _M64, st["has_uint32"], st["uinteger"]],
        dtype=np.uint64,
    )


def store_state(rng: np.random.Generator, a: np.ndarray) -> None:
    """Write the kernels' state back into ``rng`` (the next numpy draw continues it)."""
    v = [int(x) for x in a]
    rng.bit_generator.state = {
        "bit_generator": "PCG64",
        "state": {"state": (v[0] << 64) | v[1], "inc": (v[2] << 64) | v[3]},
        "has_uint32": v[4],
        "uinteger": v[5],
    }


@jit
def _mulhi(a, b):
    """High 64 bits of the 128-bit product of two uint64."""
    m32 = np.uint64(0xFFFFFFFF)
    s32 = np.uint64(32)
    a0, a1 = a & m32, a >> s32
    b0, b1 = b & m32, b >> s32
    p00 = a0 * b0
    p01 = a0 * b1
    p10 = a1 * b0
    p11 = a1 * b1
    mid = (p00 >> s32) + (p01 & m32) + (p10 & m32)
    return p11 + (p01 >> s32) + (p10 >> s32) + (mid >> s32)


@jit
def _next64(st):
    # state = state * MUL + inc (mod 2^128)
    hi, lo = st[0], st[1]
    nlo = lo * _MUL_LO
    nhi = _mulhi(lo, _MUL_LO) + lo * _MUL_HI + hi * _MUL_LO
    lo2 = nlo + st[3]
    carry = np.uint64(1) if lo2 < nlo else np.uint64(0)
    hi2 = nhi + st[2] + carry
    st[0], st[1] = hi2, lo2
    # XSL-RR: rotate (hi ^ lo) right by hi >> 58
    x = hi2 ^ lo2
    r = hi2 >> np.uint64(58)
    return (x >> r) | (x << ((np.uint64(64) - r) & np.uint64(63)))


@jit
def _next32(st):
    if st[4] != 0:
        st[4] = np.uint64(0)
        return st[5]
    v = _next64(st)
    st[4] = np.uint64(1)
    st[5] = v >> np.uint64(32)
    return v & np.uint64(0xFFFFFFFF)


@jit
def integers(st, n, m):
    """``rng.integers(0, n, m)`` (int64, 1 ≤ n ≤ 2³²) from the state ``st``, advanced."""
    out = np.empty(m, dtype=np.int64)
    rng = np.uint64(n - 1)
    if n == 1:
        out[:] = 0
        return out
    excl = rng + np.uint64(1)
    m32 = np.uint64(0xFFFFFFFF)
    for i in range(m):
        if rng == m32:
            out[i] = np.int64(_next32(st))
            continue
        p = _next32(st) * excl
        left = p & m32
        if left < excl:
            thr = (m32 - rng) % excl
            while left < thr:
                p = _next32(st) * excl
                left = p & m32
        out[i] = np.int64(p >> np.uint64(32))
    return out
