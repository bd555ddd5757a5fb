"""The outer loop's tick for one vehicle in one compiled call (flightvf.outer_loop).

:meth:`flightvf.outer_loop.OuterLoop.step` with the vehicle margin is a dozen
steps over the same obstacle points: the radial 3σ bound of each point's
covariance, every point's margin (L2)–(L3), the peak obstacle speed, the
displaced points (L4), F with its terms, and F once more along the flow for dF/dt.
Each is compiled already, but called from Python one after the other they cost
more in the calls (argument checks, temporaries, a FieldParams, ~20 Python
frames) than in the arithmetic, and on the tick after an observation frame,
with the caches cold, that glue took the larger part of the tick: measured
after 9 ms off the CPU, estimate + compute cost ~0.3 ms more than back to back
whether there were 1 or 1 000 obstacle points, so what a cold tick pays for is
the code and the Python objects it touches, not the obstacle arrays.

- :func:`margin_pass`: radial bounds, point margins, the largest one, peak speed,
  in one loop over the points (the margin kernel's five loops, fused: each point
  read once, the same arithmetic in the same order, so the same bits);
- ``_field_pass``: displaced points, F (32) with its terms, and the
  feed-forward field at p + hF, t + h with the points moved on;
- :func:`tick_pass`, what the loop calls: the two with the margin held and the
  field's parameters inflated between them, as
  :class:`flightvf.outer_loop.MarginGovernor` and
  :func:`flightvf.vehicle_model.inflated_params_vector` do (the reference rules;
  the governor's state is read before and written after).

Nothing is computed here that flightvf.margin_kernel, flightvf.field_kernel and
the governor do not compute; the Python step stays the reference
(``OuterLoop.step(..., compiled=False)``) and ``tests/test_tick_kernel.py``
checks both give the same outputs, and the fused loop the bits of the five.

The scratch arrays live in a :class:`TickWorkspace` owned by the loop, so a tick
allocates only what it returns.
"""

from __future__ import annotations

import math

import numpy as np

from flightvf import field_kernel
from flightvf.field_kernel import OK, _safe_field_kernel
from flightvf.margin_kernel import (  # _jit: eager, cached compilation, the one place
    _displaced_points,
    _jit,
    _radial_variance3,
    numba,
)

__all__ = ["AVAILABLE", "TickWorkspace", "margin_pass", "tick_pass"]

AVAILABLE = numba is not None and field_kernel.AVAILABLE


@_jit("Tuple((i8, f8, f8, f8, f8, f8))(R1, R2, R2, R1, A3, b1, b1, f8, f8, f8, f8, f8, f8, f8, W1)")
def _margin_pass(p, O, V, v, P, has_cov, want_margin, c_lin, c_quad, sigma, reach0, base_w, k_w,
                 lam, share):  # fmt: skip
    """(index k of the largest ramped δ_i or −1, largest 3σ bound, peak speed, and the
    δ_k, w_k, width_k of that point); the δ_i into ``share``.

    One loop over the points for what ``_radial_bounds``, the largest bound,
    ``_peak_speed``, ``_point_margins`` and the argmax do in five: each point's
    position, velocity and covariance is read once, while in cache. On the tick after
    an observation frame those arrays come cold, and every further pass over 1 000
    points went back for them. The arithmetic is those loops', in their order, so the
    numbers are the same to the bit (``tests/test_tick_kernel.py``).
    """
    N, n = O.shape
    largest = 0.0
    peak = 0.0
    k = -1
    delta_k = w_k = width_k = 0.0
    best = 0.0  # share[k]
    u = np.empty(n)  # p − o_i; n = 3 (the commander's) keeps it in registers instead
    for i in range(N):
        # --- _peak_speed: NaN once any speed is NaN, as numpy's max
        s2 = 0.0
        for j in range(n):
            s2 += V[i, j] * V[i, j]
        speed = math.sqrt(s2)
        if peak == peak and (speed > peak or speed != speed):
            peak = speed
        # --- the distance as every loop forms it, (p − o_i)·(p − o_i) summed in order;
        # then _radial_bounds' 3·√(u_iᵀ P_i u_i) (the trace at r_i = 0) and (L2)'s
        # (p − o_i)·v
        var = 0.0
        if n == 3:
            d0 = p[0] - O[i, 0]
            d1 = p[1] - O[i, 1]
            d2 = p[2] - O[i, 2]
            r = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            if has_cov:
                var = _radial_variance3(P, i, d0, d1, d2, r)
            dv = d0 * v[0] + d1 * v[1] + d2 * v[2]
        else:
            r2 = 0.0
            dv = 0.0
            for j in range(n):
                d = p[j] - O[i, j]
                u[j] = d
                r2 += d * d
                dv += d * v[j]
            r = math.sqrt(r2)
            if has_cov:
                if r > 0.0:
                    for j in range(n):
                        for m in range(n):
                            var += (u[j] / r) * P[i, j, m] * (u[m] / r)
                else:
                    for j in range(n):
                        var += P[i, j, j]
        unc = 0.0
        if has_cov:
            unc = 3.0 * math.sqrt(max(var, 0.0))
            # as the reference's float(np.max(...)): a NaN bound is the largest
            if i == 0 or (largest == largest and (unc > largest or unc != unc)):
                largest = unc
        if not want_margin:
            continue
        # --- _point_margins: w_i (L2), the ramped δ_i (L3)
        w = -dv / r + speed if r > 0.0 else 0.0
        if not (w > 0.0) or not math.isfinite(w):
            w = 0.0
        delta = w * c_lin + w * w * c_quad + sigma
        if has_cov and unc > 0.0:
            delta += unc
        width = max(base_w, k_w * w)
        ramp = (delta + reach0 + 2.0 * width - (r - lam)) / width
        ramp = min(max(ramp, 0.0), 1.0)
        x = delta * ramp
        share[i] = x
        # --- np.argmax: the first largest, or the first NaN
        if k < 0 or (best == best and (x != x or x > best)):
            k = i
            best = x
            delta_k, w_k, width_k = x, w, width
    return k, largest, peak, delta_k, w_k, width_k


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


BAD_CLEARANCE = 100  # the inflated λ, B_in, B_in0 are not valid FieldParams
FF_NEVER, FF_ALWAYS, FF_IN_THE_CLEAR = 0, 1, 2  # MarginGovernor.feedforward_threshold's cases

_TICK_PASS = (
    "Tuple((i8, b1, f8, f8, f8, f8, f8))(R1, f8, i8, R2, R2, f8, R2, R2, R1, A3, R2, R1, b1, b1, "
    "f8, f8, f8, f8, f8, f8, f8, b1, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, b1, i8, f8, "
    "W1, W2, W2, W1, W1, W2, W1, W1, W1)"
)


@_jit(_TICK_PASS)
def _tick_pass(p, t, kind, cp, table, s_prev, O, V, v, P, M, prm0, has_cov, want_margin,
               c_lin, c_quad, sigma, reach0, base_w, k_w, lam_c,
               holding, last_t, last_d, last_w, last_width, a_e, c_sum, width_rate,
               lam, r_in, r_in0, reverse, ff_mode, h,
               share, disp, moved, q, sc, vec, sc2, accel, prm):  # fmt: skip
    """The whole compiled tick in one call: ``_margin_pass``, the margin held as
    MarginGovernor.held holds it (``holding``: a previous tick, earlier, to fall from),
    the field's parameters inflated as vehicle_model.inflated_params_vector inflates
    them (into ``prm``), then ``_field_pass``. Returns (status, fed forward, largest 3σ
    bound, peak speed, held δ, w, width); status BAD_CLEARANCE where the inflated
    parameters are invalid (the caller raises as the reference does).

    Between the two passes the reference runs a dozen Python steps; on the tick after the
    CPU was away each of them went back to memory for its code and data.
    """
    k, largest, peak, delta_k, w_k, width_k = _margin_pass(
        p, O, V, v, P, has_cov, want_margin, c_lin, c_quad, sigma, reach0, base_w, k_w, lam_c,
        share,
    )  # fmt: skip
    now_d = now_w = now_width = 0.0
    if k >= 0 and delta_k > 0.0:
        now_d, now_w, now_width = delta_k, w_k, width_k
    # MarginGovernor.held; max(a, b) as Python's: b only if b > a
    hd, hw, hwidth = now_d, now_w, now_width
    if holding:
        dt = t - last_t
        d_rate = a_e * c_sum + last_w
        x = last_d - d_rate * dt
        hd = x if x > now_d else now_d
        x = last_w - a_e * dt
        hw = x if x > now_w else now_w
        x = last_width - width_rate * dt
        hwidth = x if x > now_width else now_width
    margin_on = hd > 0.0
    if margin_on:
        # vehicle_model._inflated_clearance, with the width given
        base = r_in0 - r_in
        width = base if base > hwidth else hwidth
        lam_e = lam + hd
        r_in_e = r_in + hd
        r_in0_e = r_in_e + width
        B_in = 0.5 * (r_in_e * r_in_e - lam_e * lam_e)
        B_in0 = 0.5 * (r_in0_e * r_in0_e - lam_e * lam_e)
        if not (0.0 < lam_e < math.inf and 0.0 < B_in < B_in0 < math.inf):
            return BAD_CLEARANCE, False, largest, peak, hd, hw, hwidth
        for j in range(7):
            prm[j] = prm0[j]
        prm[2] = lam_e
        prm[3] = B_in
        prm[4] = B_in0
        field_prm = prm
    else:
        field_prm = prm0
    if ff_mode == FF_ALWAYS:
        ff_theta = -math.inf
    elif ff_mode == FF_IN_THE_CLEAR and not margin_on:
        ff_theta = 1.0
    else:
        ff_theta = math.inf
    shift = now_d if margin_on else 0.0
    status, fed = _field_pass(
        p, t, kind, cp, table, s_prev, O, V, M, field_prm, reverse, shift, share, shift > 0.0,
        ff_theta, h, disp, moved, q, sc, vec, sc2, accel,
    )  # fmt: skip
    # the witness obstacle point p − ∇D^h after the kernel's rows, as FieldTerms has it
    w_row = vec.shape[0] - 1
    for j in range(p.shape[0]):
        vec[w_row, j] = p[j] - vec[3, j]
    return status, fed, largest, peak, hd, hw, hwidth


class TickWorkspace:
    """Scratch arrays of one loop's tick, sized for the last (N, n) seen."""

    def __init__(self) -> None:
        self.shape: tuple[int, int] = (-1, -1)

    def fit(self, N: int, n: int) -> TickWorkspace:
        if self.shape != (N, n):
            self.shape = (N, n)
            self.share = np.empty(N)
            self.disp = np.empty((N, n))
            self.moved = np.empty((N, n))
            self.q = np.empty(n)
            self.sc = np.empty(len(field_kernel.SCALARS))
            self.sc2 = np.empty(len(field_kernel.SCALARS))
            self.accel = np.empty(n)
            self.prm = np.empty(7)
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
) -> tuple[int, float, float, float, float, float]:
    """(k, largest 3σ bound, peak speed, δ_k, w_k, width_k) and the δ_i in ``ws.share``
    (see ``_margin_pass``); ``coefficients`` as
    flightvf.vehicle_model.margin_coefficients, None: no margin.

    The caller has checked the shapes (the loops read by the points' rows unchecked).
    """
    has_cov = position_cov is not None
    want = coefficients is not None
    c = coefficients if want else (0.0,) * 7
    return _margin_pass(
        p, points, velocities, velocity, position_cov if has_cov else _NO_COV, has_cov, want,
        *c, ws.share,
    )  # fmt: skip


def tick_pass(
    ws: TickWorkspace,
    p: np.ndarray,
    t: float,
    data: tuple[int, np.ndarray, np.ndarray],
    points: np.ndarray,
    velocities: np.ndarray,
    velocity: np.ndarray,
    position_cov: np.ndarray | None,
    M: np.ndarray,
    prm0: np.ndarray,
    coefficients: tuple[float, float, float, float, float, float, float] | None,
    hold: tuple[bool, float, float, float, float],
    rates: tuple[float, float, float],
    radii: tuple[float, float, float],
    reverse: bool,
    ff_mode: int,
    s_prev: float,
    h: float,
) -> tuple[int, bool, float, float, float, float, float, np.ndarray]:
    """``_tick_pass``: (status, fed forward, largest 3σ bound, peak speed, held δ, w,
    width, the vectors (10, n): field_kernel.VECTORS, then the witness obstacle point).

    ``hold`` = (holding, t, δ, w, width) of the last tick, ``rates`` = (a_e,
    τ_e + T + t_s of the configured policy, 2 v_r), ``radii`` = (λ, r_in, r_in0) of the
    uninflated parameters ``prm0``. The scalars, dF/dt and the inflated parameters are the
    workspace's (overwritten by the next tick), the vectors a new array.
    """
    n = p.shape[0]
    kind, cp, table = data
    has_cov = position_cov is not None
    want = coefficients is not None
    c = coefficients if want else (0.0,) * 7
    vec = np.empty((len(field_kernel.VECTORS) + 1, n))
    out = _tick_pass(
        p, t, kind, cp, table, s_prev, points, velocities, velocity,
        position_cov if has_cov else _NO_COV, M, prm0, has_cov, want, *c, *hold, *rates,
        *radii, reverse, ff_mode, h, ws.share, ws.disp, ws.moved, ws.q, ws.sc, vec, ws.sc2,
        ws.accel, ws.prm,
    )  # fmt: skip
    return (*out, vec)
