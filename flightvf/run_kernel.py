"""The kinematic runner's RK4 step with the compiled safe field, in one call.

``flightvf.runner.run_kinematic`` called the field four times a step through
:func:`flightvf.safe_field.safe_field` (argument checks, a :class:`FieldTerms`, the
kernel's arrays) and combined the stages in numpy: a kinematic campaign run spent
more in that glue than in the field's arithmetic. :func:`step` evaluates the same
compiled kernel (:func:`flightvf.field_kernel._safe_field_kernel`, the same inputs) at
the four stages and forms the stages and the new state with the operations of
:func:`flightvf.runner.rk4_step` in the same order, so a run's trajectory and terms
equal the Python runner's bit for bit (``tests/test_run_kernel.py``).

This module is compiled *without* fastmath: the stage arithmetic must round as
numpy does (no fused multiply-add), only the field kernel keeps its own flags.
"""

from __future__ import annotations

import hashlib
import math
import os
import pathlib

import numpy as np

from flightvf import field_kernel

__all__ = ["AVAILABLE", "OK", "BAD_STAGE", "BAD_STATE", "BAD_F", "step", "block"]

AVAILABLE = field_kernel.AVAILABLE
OK = field_kernel.OK  # statuses 1, 2: field_kernel.BAD_POINTS, BAD_VELOCITIES
BAD_F = 3  # F(p_k, t_k) not finite (the runner raises)
BAD_STAGE = 4  # a stage's point not finite: the runner redoes the step the Python way
BAD_STATE = 5  # p_{k+1} not finite (the runner raises)


def drop_stale_cache(module: pathlib.Path, dependency: pathlib.Path) -> bool:
    """Remove the numba cache of ``module`` if ``dependency`` changed since it was written;
    True if it was removed (or there was none to keep).

    numba checks only the defining file of a cached function, but :func:`step` carries
    the field kernel compiled into it: an edited field kernel would otherwise go on
    running here in its old version. The dependency's hash is kept beside the cache.
    """
    cache = module.parent / "__pycache__"
    digest = hashlib.sha256(dependency.read_bytes()).hexdigest()
    stamp = cache / f"{module.stem}.{dependency.stem}.sha256"
    try:
        if stamp.read_text() == digest:
            return False
    except OSError:
        pass
    try:
        for old in cache.glob(f"{module.stem}.*.nb[ic]"):
            old.unlink()
        cache.mkdir(exist_ok=True)
        stamp.write_text(digest)
    except OSError:  # a read-only install: numba then caches elsewhere or not at all
        pass
    return True


if field_kernel.numba is not None:
    import numba
    from numba import types as _t

    if not os.environ.get("NUMBA_CACHE_DIR"):
        drop_stale_cache(pathlib.Path(__file__), pathlib.Path(field_kernel.__file__))

    _R1 = _t.Array(_t.float64, 1, "C", readonly=True)
    _R2 = _t.Array(_t.float64, 2, "C", readonly=True)
    _SIG = _t.int64(
        _R1, _t.float64, _t.float64, _t.int64, _R2, _R2, _t.float64,
        _R2, _R2, _R2, _R2, _R2, _R2, _R2, _R1, _t.boolean, _t.boolean,
        _t.float64[:, ::1], _t.float64[:, :, ::1], _t.int64, _t.float64[:, ::1],
        _t.float64[:, :, ::1], _t.float64[::1],
    )  # fmt: skip

    _jit = numba.njit(_SIG, cache=True, nogil=True, error_model="numpy")
    _I1 = _t.Array(_t.int64, 1, "C", readonly=True)
    _R3 = _t.Array(_t.float64, 3, "C", readonly=True)
    _SIG_BLOCK = _t.Tuple((_t.int64, _t.int64, _t.float64))(
        _t.int64, _t.int64, _t.int64, _R1, _t.float64, _t.int64, _R2, _R2, _t.float64,
        _R3, _R3, _I1, _I1, _I1, _R2, _R1, _t.boolean,
        _t.float64[:, ::1], _t.float64[:, :, ::1], _t.float64[:, ::1],
        _t.float64[:, :, ::1], _t.float64[::1],
    )  # fmt: skip
    _jit_block = numba.njit(_SIG_BLOCK, cache=True, nogil=True, error_model="numpy")
else:  # pragma: no cover - exercised only without numba

    def _jit(fn):
        return fn

    _jit_block = _jit


@_jit
def _step(p, t, dt, kind, cp, table, s_prev, O1, V1, O2, V2, O4, V4, M, prm, reverse, last,
          sc_all, vec_all, k, P, work, work_sc):  # fmt: skip
    n = p.shape[0]
    kern = field_kernel._safe_field_kernel
    sc = sc_all[k]
    vec = vec_all[k]
    status = kern(p, t, kind, cp, table, s_prev, O1, V1, M, prm, reverse, sc, vec)
    if status != OK:
        return status
    k1 = vec[0]
    for j in range(n):
        if not math.isfinite(k1[j]):
            return BAD_F
    if last:
        return OK
    s = sc[6]  # s* of this step: the warm start of its three other stages
    h2 = 0.5 * dt
    th = t + h2
    q = work[3, 0]
    # k2 = f(t + dt/2, p + dt/2·k1), k3 = f(t + dt/2, p + dt/2·k2), k4 = f(t + dt, p + dt·k3)
    for stage in range(3):
        prev = k1 if stage == 0 else work[stage - 1, 0]
        a = dt if stage == 2 else h2
        for j in range(n):
            q[j] = p[j] + a * prev[j]
            if not math.isfinite(q[j]):
                return BAD_STAGE
        if stage == 0:
            status = kern(q, th, kind, cp, table, s, O2, V2, M, prm, reverse, work_sc, work[0])
        elif stage == 1:
            status = kern(q, th, kind, cp, table, s, O2, V2, M, prm, reverse, work_sc, work[1])
        else:
            status = kern(q, t + dt, kind, cp, table, s, O4, V4, M, prm, reverse, work_sc, work[2])
        if status != OK:
            return status
    k2, k3, k4 = work[0, 0], work[1, 0], work[2, 0]
    c = dt / 6.0
    out = P[k + 1]
    finite = True
    for j in range(n):
        out[j] = p[j] + c * (((k1[j] + 2.0 * k2[j]) + 2.0 * k3[j]) + k4[j])
        finite &= math.isfinite(out[j])
    return OK if finite else BAD_STATE


@_jit_block
def _block(k0, k1, K, ts, dt, kind, cp, table, s_prev, pts, vel, i1, i2, i4, M, prm, reverse,
           sc_all, vec_all, P, work, work_sc):  # fmt: skip
    for k in range(k0, k1):
        j = k - k0
        a, b, c = i1[j], i2[j], i4[j]
        status = _step(P[k], ts[k], dt, kind, cp, table, s_prev, pts[a], vel[a], pts[b], vel[b],
                       pts[c], vel[c], M, prm, reverse, k == K, sc_all, vec_all, k, P, work,
                       work_sc)  # fmt: skip
        if status != OK:
            return status, k, s_prev
        s_prev = sc_all[k, 6]
    return OK, k1, s_prev


def block(
    k0: int,
    k1: int,
    ts: np.ndarray,
    dt: float,
    data: tuple,
    s_prev: float,
    pts: np.ndarray,
    vel: np.ndarray,
    index: tuple[np.ndarray, np.ndarray, np.ndarray],
    M: np.ndarray,
    prm: np.ndarray,
    reverse: bool,
    sc_all: np.ndarray,
    vec_all: np.ndarray,
    P: np.ndarray,
    work: np.ndarray,
    work_sc: np.ndarray,
) -> tuple[int, int, float]:
    """Steps ``k0 .. k1 - 1`` as :func:`step`, in one call: step k's stages read the
    samples ``pts[i][k - k0]``/``vel[i][k - k0]`` of ``index`` = (rows of t_k, of
    t_k + dt/2, of t_k + dt) in the (T, N, n) block. Returns (status, the step it
    stopped at, or k1, and the s* warm start for the next step)."""
    kind, cp, table = data
    i1, i2, i4 = index
    return _block(
        k0, k1, len(ts) - 1, ts, dt, kind, cp, table, s_prev, pts, vel, i1, i2, i4, M, prm,
        reverse, sc_all, vec_all, P, work, work_sc,
    )  # fmt: skip


def step(
    p: np.ndarray,
    t: float,
    dt: float,
    data: tuple,
    s_prev: float,
    stages: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    M: np.ndarray,
    prm: np.ndarray,
    reverse: bool,
    last: bool,
    sc_all: np.ndarray,
    vec_all: np.ndarray,
    k: int,
    P: np.ndarray,
    work: np.ndarray,
    work_sc: np.ndarray,
) -> int:
    """Step ``k`` of the run: the terms of F(p, t) into ``sc_all[k]`` and ``vec_all[k]``
    (the kernel's `SCALARS` and `VECTORS`) and, unless ``last``, p_{k+1} into ``P[k + 1]``.

    ``data`` is :func:`field_kernel.curve_kernel_data`; ``stages`` the obstacle points and
    velocities (N ≥ 1, n) at t, t + dt/2 and t + dt; ``work`` (4, 9, n) and ``work_sc``
    (12,) scratch. Returns a status (``OK``, the kernel's, or this module's).
    """
    kind, cp, table = data
    O1, V1, O2, V2, O4, V4 = stages
    return _step(
        p, t, dt, kind, cp, table, s_prev, O1, V1, O2, V2, O4, V4, M, prm, reverse, last,
        sc_all, vec_all, k, P, work, work_sc,
    )  # fmt: skip
