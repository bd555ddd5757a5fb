"""The outer loop's tick for one vehicle in two compiled calls (flightvf.outer_loop).

:meth:`flightvf.outer_loop.OuterLoop.step` with the vehicle margin is a dozen
steps over the same obstacle points: the radial 3σ bound of each point's
covariance, every point's margin (L2)–(L3), the peak obstacle speed, the
displaced points (L4), F with its terms, and F once more along the flow for dF/dt.
Each is compiled already, but called from Python one after the other they cost
more in the calls (argument checks, temporaries, a FieldParams, ~20 Python
frames) than in the arithmetic, and on the tick after an observation frame,
with the caches cold, that glue took the larger part of the tick. Here the same
compiled loops are called from two compiled passes:

- :func:`margin_pass`: radial bounds, point margins, the largest one, peak speed;
- :func:`field_pass`: displaced points, F (32) with its terms, and the
  feed-forward field at p + hF, t + h with the points moved on.

Between the two the margin is held and the field parameters inflated in Python
(:class:`flightvf.outer_loop.MarginGovernor`, the one place those rules live).
Nothing is computed here that the loops it calls do not compute; the Python
step stays the reference (``OuterLoop.step(..., compiled=False)``) and
``tests/test_tick_kernel.py`` checks both give the same outputs.

The scratch arrays live in a :class:`TickWorkspace` owned by the loop, so a tick
allocates only what it returns.
"""

from __future__ import annotations

import numpy as np

from flightvf import field_kernel
from flightvf.field_kernel import OK, _safe_field_kernel
from flightvf.margin_kernel import (  # _jit: eager, cached compilation, the one place
    _displaced_points,
    _jit,
    _peak_speed,
    _point_margins,
    _radial_bounds,
    numba,
)

__all__ = ["AVAILABLE", "TickWorkspace", "margin_pass", "field_pass"]

AVAILABLE = numba is not None and field_kernel.AVAILABLE


@_jit("Tuple((i8, f8, f8))(R1, R2, R2, R1, A3, b1, b1, f8, f8, f8, f8, f8, f8, f8, W1, W2, W1)")
def _margin_pass(p, O, V, v, P, has_cov, want_margin, c_lin, c_quad, sigma, reach0, base_w, k_w,
                 lam, unc, rows, share):  # fmt: skip
    """(index of the largest ramped δ_i or −1, largest 3σ bound, peak speed); the
    bounds into ``unc``, the point rows into ``rows`` and the δ_i into ``share``."""
    N = O.shape[0]
    largest = 0.0
    if has_cov:
        _radial_bounds(p, O, P, 3.0, unc)
        # as the reference's float(np.max(...)): a NaN bound is the largest
        largest = unc[0]
        for i in range(1, N):
            if unc[i] > largest or unc[i] != unc[i]:
                largest = unc[i]
                if largest != largest:
                    break
    peak = _peak_speed(V)
    if not want_margin:
        return -1, largest, peak
    _point_margins(p, O, V, v, unc if has_cov else unc[:0], c_lin, c_quad, sigma, reach0,
                   base_w, k_w, lam, rows)  # fmt: skip
    # np.argmax: the first largest, or the first NaN
    k = 0
    for i in range(N):
        x = rows[i, 3]
        share[i] = x
        if x != x:
            if rows[k, 3] == rows[k, 3]:
                k = i
        elif x > rows[k, 3]:
            k = i
    return k, largest, peak


_FIELD_PASS = (
    "Tuple((i8, b1))(R1, f8, i8, R2, R2, f8, R2, R2, R2, R1, b1, f8, R1, b1, f8, f8, W2, W2, W1, "
    "W1, W2, W1, W1)"
)


@_jit(_FIELD_PASS)
def _field_pass(p, t, kind, cp, table, s_prev, O, V, M, prm, reverse, delta, share, shift,
                ff_theta, h, disp, moved, q, sc, vec, sc2, accel):  # fmt: skip
    """(status, fed forward): F and its terms into ``sc``/``vec`` for the points ``O``
    displaced by (L4) into ``disp`` if ``shift``; dF/dt along the flow into ``accel``
    when Θ ≥ ``ff_theta``."""
    n = p.shape[0]
    if shift:
        _displaced_points(p, O, delta, share, disp)
        pts = disp
    else:
        pts = O
    status = _safe_field_kernel(p, t, kind, cp, table, s_prev, pts, V, M, prm, reverse, sc, vec)
    if status != OK or not sc[2] >= ff_theta:
        return status, False
    # as outer_loop.accel_along_flow: (F(p + hF, t + h; o + hȯ) − F) / h
    N = pts.shape[0]
    for i in range(N):
        for j in range(n):
            moved[i, j] = pts[i, j] + h * V[i, j]
    for j in range(n):
        q[j] = p[j] + h * vec[0, j]
    vec2 = np.empty_like(vec)
    status = _safe_field_kernel(q, t + h, kind, cp, table, s_prev, moved, V, M, prm, reverse,
                                sc2, vec2)  # fmt: skip
    for j in range(n):
        accel[j] = (vec2[0, j] - vec[0, j]) / h
    return status, True


class TickWorkspace:
    """Scratch arrays of one loop's tick, sized for the last (N, n) seen."""

    def __init__(self) -> None:
        self.shape: tuple[int, int] = (-1, -1)

    def fit(self, N: int, n: int) -> TickWorkspace:
        if self.shape != (N, n):
            self.shape = (N, n)
            self.unc = np.empty(N)
            self.rows = np.empty((N, 4))
            self.share = np.empty(N)
            self.disp = np.empty((N, n))
            self.moved = np.empty((N, n))
            self.q = np.empty(n)
            self.sc = np.empty(len(field_kernel.SCALARS))
            self.sc2 = np.empty(len(field_kernel.SCALARS))
            self.accel = np.empty(n)
        return self


_NO_COV = np.zeros((0, 0, 0))


def margin_pass(
    ws: TickWorkspace,
    p: np.ndarray,
    points: np.ndarray,
    velocities: np.ndarray,
    velocity: np.ndarray,
    position_cov: np.ndarray | None,
    coefficients: tuple[float, float, float, float, float, float, float] | None,
) -> tuple[int, float, float]:
    """(k, largest 3σ bound, peak speed) and the rows in ``ws`` (see ``_margin_pass``);
    ``coefficients`` as flightvf.vehicle_model.margin_coefficients, None: no margin.

    The caller has checked the shapes (the loops read by the points' rows unchecked).
    """
    has_cov = position_cov is not None
    want = coefficients is not None
    c = coefficients if want else (0.0,) * 7
    k, largest, peak = _margin_pass(
        p, points, velocities, velocity, position_cov if has_cov else _NO_COV, has_cov, want,
        *c, ws.unc, ws.rows, ws.share,
    )  # fmt: skip
    return k, largest, peak


def field_pass(
    ws: TickWorkspace,
    p: np.ndarray,
    t: float,
    data: tuple[int, np.ndarray, np.ndarray],
    points: np.ndarray,
    velocities: np.ndarray,
    M: np.ndarray,
    prm: np.ndarray,
    reverse: bool,
    s_prev: float,
    shift: float,
    ff_theta: float,
    h: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(scalars, vectors, dF/dt or None) of F at p for the points displaced by ``shift``
    (δ of this instant, 0: not displaced), see ``_field_pass``; raises ValueError for
    non-finite points or velocities, as the field does. The scalars and dF/dt are the
    workspace's (overwritten by the next tick), the vectors a new array."""
    n = p.shape[0]
    kind, cp, table = data
    # the scalars are read out as floats, the vectors are the terms' own arrays
    sc = ws.sc
    vec = np.empty((len(field_kernel.VECTORS), n))
    status, fed = _field_pass(
        p, t, kind, cp, table, s_prev, points, velocities, M, prm, reverse, shift, ws.share,
        shift > 0.0, ff_theta, h, ws.disp, ws.moved, ws.q, sc, vec, ws.sc2, ws.accel,
    )  # fmt: skip
    field_kernel._raise_status(status)
    return sc, vec, ws.accel if fed else None
