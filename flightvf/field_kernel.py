"""Compiled single-point F (32): the control loop's path, one fused pass per call.

The numpy modules (`curve_field`, `smooth_distance`, `obstacle_field`,
`safe_field`) stay the readable reference; this module computes the same
mathematics for one query point in one numba function, so that a call costs
its arithmetic instead of ~120 numpy calls (tests/test_field_kernel.py proves
both equal for n ∈ {2, 3, 4, 6}).

What the kernel fuses
    * the witness search s* (7) of the analytic curves (`Ellipse`/`Circle`,
      `FigureEight`, the paper's dynamic curves): coarse samples from a cached
      trigonometric table, the same candidates (every coarse local minimum the
      grid's error bound cannot rule out), parabolic vertex and safeguarded
      Newton as `curve_field._witness_one`, then Φ (spec §1) with the same cap
      of the witness condition number in ṡ*;
    * D^h, ∇D^h and ∂D^h/∂t (10)–(16) in two passes over the points (the
      minimum D_O, then the log-domain sum D^h = D_O·S^(−h), S = Σ (D_O/d_i)^(1/h)),
      reading the caller's (N, n) C-contiguous arrays in place (no transpose copy);
    * the finiteness check of the points and velocities, folded into those
      passes (x − x is 0 for a finite x and NaN otherwise), so the points are
      validated by the pass that reads them rather than by separate reductions;
    * Ψ^h (17)–(25) and the blend (26)–(32).

Other curves (splines, user functions) keep the numpy witness search and Φ,
and use the compiled D^h only.

Compilation happens once, eagerly, when this module is imported (explicit
signatures, ``cache=True``: later processes load the machine code from
``__pycache__``), never inside a control loop. Without numba the module
reports ``AVAILABLE = False`` and the fields use the numpy path.
"""

from __future__ import annotations

import math

import numpy as np

from flightvf.curve_field import KAPPA_MAX
from flightvf.curves import Circle, Ellipse, FigureEight, Paper2DDynamicCurve, Paper3DDynamicCurve

try:  # numba is a dependency; the numpy reference remains if it cannot be imported
    import numba
except ImportError:  # pragma: no cover - exercised only without numba
    numba = None

__all__ = ["AVAILABLE", "curve_kernel_data", "smooth_distance_one", "safe_field_one"]

AVAILABLE = numba is not None

_TINY = float(np.finfo(float).tiny)
FAST = {"reassoc", "contract"}
_HUGE = float(np.finfo(float).max)
_NEWTON_TOL = 1e-12
_NEWTON_MAX_ITER = 40
_NEWTON_ACCEPT = 1e-7
_TWO_OVER_PI = 2.0 / math.pi
_TWO_PI = 2.0 * math.pi
_GRAD_FLOOR = 1e-150
_TO_REL_FLOOR = 1e-12
_KAPPA_MAX = KAPPA_MAX

# Curve kinds of the kernel (0: not compiled).
KIND_ELLIPSE, KIND_EIGHT, KIND_PAPER2D, KIND_PAPER3D = 1, 2, 3, 4
# Status codes returned by the kernels.
OK, BAD_POINTS, BAD_VELOCITIES = 0, 1, 2
# Scalar outputs of safe_field_one, in this order.
SCALARS = (
    "Theta1", "Theta2", "Theta", "B", "D_h", "dD_h_dt", "s_star", "curve_distance",
    "C_phi", "eta_Phi", "eta_Psi", "D_O",
)  # fmt: skip
# Vector outputs (rows of the (len(VECTORS), n) array).
VECTORS = ("F", "Phi", "Psi", "grad_D_h", "witness_curve", "Phi_S", "Phi_T", "Psi_S", "Psi_T")


def _jit(signature: str):
    """Eager compilation (cached) of ``signature``, written with the names of `_TYPES`."""

    def wrap(fn):
        if numba is None:
            return fn
        sig = eval(signature, {}, _TYPES)  # noqa: S307 - our own constant strings
        return numba.njit(sig, cache=True, nogil=True, error_model="numpy", fastmath=FAST)(fn)

    return wrap


if numba is not None:
    from numba import types as _t

    # Inputs are typed read-only so that frozen arrays (FieldParams.M, shared obstacle
    # samples) are accepted without a copy; writable arrays convert implicitly.
    _TYPES = {
        "f8": _t.float64,
        "i8": _t.int64,
        "b1": _t.boolean,
        "void": _t.void,
        "Tuple": _t.Tuple,
        "R1": _t.Array(_t.float64, 1, "C", readonly=True),
        "R2": _t.Array(_t.float64, 2, "C", readonly=True),
        "W1": _t.float64[::1],
        "W2": _t.float64[:, ::1],
    }


# --------------------------------------------------------------------------- D^h
@_jit("f8(f8, i8)")
def _ipow(r, k):
    """r^k for an integer k ≥ 1 by repeated squaring (as smooth_distance._power_inv_h)."""
    if k == 5:  # h = 0.2, the default
        r2 = r * r
        return r * (r2 * r2)
    e = r
    base = r
    k -= 1
    while k:
        if k & 1:
            e *= base
        k >>= 1
        if k:
            base *= base
    return e


@_jit("Tuple((f8, f8, f8, i8, i8))(R1, R2, R2, f8, W1, b1)")
def _smooth_distance_kernel(p, O, V, h, grad, want_nearest):
    """D^h, ∂D^h/∂t, D_O, argmin (if ``want_nearest``, else −1) and status; ∇D^h into ``grad``.

    Same formulas as `smooth_distance._single`: d_i = ½‖p − o_i‖², D_O = min d_i,
    e_i = (D_O/d_i)^(1/h) (an integer power when 1/h is an integer ≤ 64),
    S = Σ e_i, D^h = D_O·S^(−h), a_i = e_i·D^h/(S·d_i),
    ∇D^h = Σ a_i (p − o_i), ∂D^h/∂t = −Σ a_i (p − o_i)·ȯ_i.
    """
    N, n = O.shape
    has_v = V.shape[0] == N and N > 0
    q_O = math.inf
    nearest = -1  # not computed unless want_nearest
    # Pass 1: the nearest point (q = 2·d). A NaN or inf coordinate makes q NaN or inf;
    # only then are the coordinates looked at (q also overflows for finite |o − p| > 1e154).
    if n == 3 and not want_nearest:
        # Minimum only, branch-free over a flat view: the compiler vectorises it.
        Of = O.reshape(N * 3)
        p0, p1, p2 = p[0], p[1], p[2]
        bad = False
        for i in range(N):
            k3 = 3 * i
            x0 = Of[k3] - p0
            x1 = Of[k3 + 1] - p1
            x2 = Of[k3 + 2] - p2
            q = x0 * x0 + x1 * x1 + x2 * x2
            q_O = min(q_O, q)
            bad |= not q <= _HUGE
        if bad:
            for k in range(N * 3):
                if not math.isfinite(Of[k]):
                    return 0.0, 0.0, 0.0, 0, BAD_POINTS
    elif n == 2 and not want_nearest:
        Of = O.reshape(N * 2)
        p0, p1 = p[0], p[1]
        bad = False
        for i in range(N):
            k2 = 2 * i
            x0 = Of[k2] - p0
            x1 = Of[k2 + 1] - p1
            q = x0 * x0 + x1 * x1
            q_O = min(q_O, q)
            bad |= not q <= _HUGE
        if bad:
            for k in range(N * 2):
                if not math.isfinite(Of[k]):
                    return 0.0, 0.0, 0.0, 0, BAD_POINTS
    else:
        nearest = 0
        for i in range(N):
            q = 0.0
            for j in range(n):
                x = O[i, j] - p[j]
                q += x * x
            if q < q_O:
                q_O = q
                nearest = i
            elif not q <= _HUGE:
                for j in range(n):
                    if not math.isfinite(O[i, j]):
                        return 0.0, 0.0, 0.0, 0, BAD_POINTS
    # ‖p − o‖² overflows for ‖p − o‖ ≳ 1.3e154: capped at the largest float, as
    # smooth_distance._single (D^h ≤ D_O stays conservative, and finite).
    q_O = min(q_O, _HUGE)
    D_O = 0.5 * q_O
    k = 1.0 / h
    ki = round(k)
    integer = abs(k - ki) < 1e-12 and 1 <= ki <= 64
    kint = int(ki)
    D_Oc = max(D_O, _TINY)
    S = 0.0
    dD = 0.0
    for j in range(n):
        grad[j] = 0.0
    # Pass 2: d_i again (cheaper than storing N of them), the weights and the sums.
    # Scalar accumulators for n = 2, 3 (the flight dimensions) keep the sums in registers.
    if n == 3 and has_v and integer and kint == 5:
        # The control loop's case (3-D, moving points, h = 0.2) without a branch in the
        # loop, so that the compiler vectorises it.
        # Flat views: a constant stride of 3 lets the compiler vectorise the loads.
        Of = O.reshape(N * 3)
        Vf = V.reshape(N * 3)
        g0 = g1 = g2 = 0.0
        p0, p1, p2 = p[0], p[1], p[2]
        for i in range(N):
            k3 = 3 * i
            x0 = Of[k3] - p0
            x1 = Of[k3 + 1] - p1
            x2 = Of[k3 + 2] - p2
            di = max(0.5 * min(x0 * x0 + x1 * x1 + x2 * x2, _HUGE), _TINY)
            inv = 1.0 / di
            r = D_Oc * inv
            r2 = r * r
            e = r * (r2 * r2)
            S += e
            b = e * inv
            g0 += b * x0
            g1 += b * x1
            g2 += b * x2
            dD += b * (x0 * Vf[k3] + x1 * Vf[k3 + 1] + x2 * Vf[k3 + 2])
        grad[0], grad[1], grad[2] = g0, g1, g2
    elif n == 3:
        g0 = g1 = g2 = 0.0
        p0, p1, p2 = p[0], p[1], p[2]
        for i in range(N):
            x0 = O[i, 0] - p0
            x1 = O[i, 1] - p1
            x2 = O[i, 2] - p2
            di = max(0.5 * min(x0 * x0 + x1 * x1 + x2 * x2, _HUGE), _TINY)
            inv = 1.0 / di
            r = D_Oc * inv
            e = _ipow(r, kint) if integer else math.exp(math.log(max(r, _TINY)) * k)
            S += e
            b = e * inv
            g0 += b * x0
            g1 += b * x1
            g2 += b * x2
            if has_v:
                dD += b * (x0 * V[i, 0] + x1 * V[i, 1] + x2 * V[i, 2])
        grad[0], grad[1], grad[2] = g0, g1, g2
    elif n == 2:
        Of = O.reshape(N * 2)
        Vf = V.reshape(V.shape[0] * 2)
        g0 = g1 = 0.0
        p0, p1 = p[0], p[1]
        for i in range(N):
            x0 = Of[2 * i] - p0
            x1 = Of[2 * i + 1] - p1
            di = max(0.5 * min(x0 * x0 + x1 * x1, _HUGE), _TINY)
            inv = 1.0 / di
            r = D_Oc * inv
            e = _ipow(r, kint) if integer else math.exp(math.log(max(r, _TINY)) * k)
            S += e
            b = e * inv
            g0 += b * x0
            g1 += b * x1
            if has_v:
                dD += b * (x0 * Vf[2 * i] + x1 * Vf[2 * i + 1])
        grad[0], grad[1] = g0, g1
    else:
        for i in range(N):
            q = 0.0
            for j in range(n):
                x = O[i, j] - p[j]
                q += x * x
            di = max(0.5 * min(q, _HUGE), _TINY)
            inv = 1.0 / di
            r = D_Oc * inv
            e = _ipow(r, kint) if integer else math.exp(math.log(max(r, _TINY)) * k)
            S += e
            b = e * inv
            if has_v:
                acc = 0.0
                for j in range(n):
                    x = O[i, j] - p[j]
                    grad[j] += b * x
                    acc += x * V[i, j]
                dD += b * acc
            else:
                for j in range(n):
                    grad[j] += b * (O[i, j] - p[j])
    # A NaN or inf velocity makes dD NaN (0·inf is NaN too); only then is V looked at.
    if has_v and not math.isfinite(dD):
        for i in range(N):
            for j in range(n):
                if not math.isfinite(V[i, j]):
                    return 0.0, 0.0, 0.0, 0, BAD_VELOCITIES
    D_h = D_Oc * S ** (-h)
    scale = D_h / S
    for j in range(n):
        grad[j] *= -scale
    return min(D_h, D_O), dD * scale, D_O, nearest, OK


def smooth_distance_one(p: np.ndarray, O: np.ndarray, V: np.ndarray | None, h: float):
    """(D^h, ∇D^h, ∂D^h/∂t, D_O, nearest) for one point, as `smooth_distance._single`.

    ``O`` and ``V`` are (N, n) float arrays (copied only if not C-contiguous);
    raises ValueError if a point or a velocity is not finite.
    """
    n = p.shape[0]
    O = np.ascontiguousarray(O, dtype=float)
    V = _no_velocities(n) if V is None else np.ascontiguousarray(V, dtype=float)
    grad = np.empty(n)
    D_h, dD, D_O, nearest, status = _smooth_distance_kernel(
        np.ascontiguousarray(p, dtype=float), O, V, float(h), grad, True
    )
    _raise_status(status)
    return D_h, grad, dD, D_O, nearest


_EMPTY: dict[int, np.ndarray] = {}


def _no_velocities(n: int) -> np.ndarray:
    """The (0, n) array the kernels read as "no velocities" (static obstacles)."""
    V = _EMPTY.get(n)
    if V is None:
        V = _EMPTY[n] = np.zeros((0, n))
    return V


def _raise_status(status: int) -> None:
    if status == BAD_POINTS:
        raise ValueError("points must be finite (no NaN or inf)")
    if status == BAD_VELOCITIES:
        raise ValueError("velocities must be finite (no NaN or inf)")


# --------------------------------------------------------------------------- curves
@_jit("void(i8, R2, f8, f8, W2)")
def _jet1(kind, cp, s, t, out):
    """Rows c, c_s, c_ss at one s into out[0:3] (as the curves' ``_jet1``)."""
    n = cp.shape[1]
    if kind == KIND_ELLIPSE:
        cs, sn = math.cos(s), math.sin(s)
        for j in range(n):
            u = cs * cp[1, j] + sn * cp[2, j]
            out[0, j] = cp[0, j] + u
            out[1, j] = cs * cp[2, j] - sn * cp[1, j]
            out[2, j] = -u
    elif kind == KIND_EIGHT:
        s1, c1 = math.sin(s), math.cos(s)
        s2, c2 = math.sin(2 * s), math.cos(2 * s)
        for j in range(n):
            out[0, j] = cp[0, j] + s1 * cp[1, j] + s2 * cp[2, j]
            out[1, j] = c1 * cp[1, j] + 2 * c2 * cp[2, j]
            out[2, j] = -s1 * cp[1, j] + -4 * s2 * cp[2, j]
    elif kind == KIND_PAPER2D:
        cs, sn = 1.5 * math.cos(s), 1.5 * math.sin(s)
        out[0, 0] = cs + 1.5 * math.cos(t / 4)
        out[0, 1] = sn
        out[1, 0] = -sn
        out[1, 1] = cs
        out[2, 0] = -cs
        out[2, 1] = -sn
    else:  # KIND_PAPER3D
        cs, sn = math.cos(s), math.sin(s)
        c2, s2 = math.cos(2 * s), math.sin(2 * s)
        ct = math.cos(t / 2)
        out[0, 0] = cs
        out[0, 1] = sn
        out[0, 2] = 0.5 * c2 * ct + 1.0
        out[1, 0] = -sn
        out[1, 1] = cs
        out[1, 2] = -s2 * ct
        out[2, 0] = -cs
        out[2, 1] = -sn
        out[2, 2] = -2.0 * c2 * ct


@_jit("void(i8, R2, f8, f8, W2)")
def _tjet1(kind, cp, s, t, out):
    """c_t, c_st at one s into out[0:2] (zero for the static curves)."""
    n = cp.shape[1]
    for j in range(n):
        out[0, j] = 0.0
        out[1, j] = 0.0
    if kind == KIND_PAPER2D:
        out[0, 0] = -0.375 * math.sin(t / 4)
    elif kind == KIND_PAPER3D:
        st = math.sin(t / 2)
        out[0, 2] = -0.25 * math.cos(2 * s) * st
        out[1, 2] = 0.5 * math.sin(2 * s) * st


@_jit("Tuple((f8, f8))(R1, f8, i8, R2, f8, f8, W2)")
def _newton1(p, t, kind, cp, s, step_max, jet):
    """Safeguarded Newton on g(s) = −(p − c)·c_s (as `curve_field._newton1`)."""
    n = p.shape[0]
    s0 = s
    phi0 = math.nan
    phi = 0.0
    for it in range(_NEWTON_MAX_ITER):
        _jet1(kind, cp, s, t, jet)
        phi = 0.0
        D_cs = 0.0
        D_css = 0.0
        cs2 = 0.0
        for j in range(n):
            D = p[j] - jet[0, j]
            phi += D * D
            D_cs += jet[1, j] * D
            D_css += jet[2, j] * D
            cs2 += jet[1, j] * jet[1, j]
        if it == 0:
            phi0 = phi
        gp = cs2 - D_css
        newton = gp > 1e-3 * cs2
        if not newton:
            gp = cs2
        if gp <= 1e-300:
            break
        step = min(max(D_cs / gp, -step_max), step_max)
        if abs(step) < _NEWTON_TOL:
            break
        if newton and abs(step) < _NEWTON_ACCEPT:
            return s + step, phi
        s += step
    if phi > phi0:
        return s0, phi0
    return s, phi


@_jit("f8(R1, f8, i8, R2, R2, f8, W2)")
def _witness(p, t, kind, cp, table, s_prev, jet):
    """s* (7) as `curve_field._witness_one`; ``table`` rows (s_k, cos, sin, cos 2s, sin 2s)."""
    n = p.shape[0]
    K = table.shape[0]
    ds = _TWO_PI / K
    best = math.inf
    f_k = np.empty(K)
    C2_best = 0.0
    ct2 = math.cos(t / 2)
    ct4 = 1.5 * math.cos(t / 4)
    for k in range(K):
        cs = table[k, 1]
        sn = table[k, 2]
        C2 = 0.0
        Cp = 0.0
        if kind == KIND_PAPER3D:
            c0, c1, c2 = cs, sn, table[k, 5] * ct2 + 1.0
            C2 = c0 * c0 + c1 * c1 + c2 * c2
            Cp = c0 * p[0] + c1 * p[1] + c2 * p[2]
        elif kind == KIND_PAPER2D:
            c0, c1 = table[k, 6] + ct4, table[k, 7]
            C2 = c0 * c0 + c1 * c1
            Cp = c0 * p[0] + c1 * p[1]
        else:
            for j in range(n):
                if kind == KIND_ELLIPSE:
                    c = cp[0, j] + cs * cp[1, j] + sn * cp[2, j]
                else:
                    c = cp[0, j] + sn * cp[1, j] + table[k, 4] * cp[2, j]
                C2 += c * c
                Cp += c * p[j]
        f = C2 - 2.0 * Cp
        f_k[k] = f
        if f < best:
            best = f
            C2_best = C2
    p2 = 0.0
    for j in range(n):
        p2 += p[j] * p[j]
    tol = 1e-12 * (p2 + C2_best)
    # The coarse local minima the grid's error bound cannot rule out, as
    # curve_field._candidates: f_j ≤ both neighbours and f_j − L_j/4 ≤ f_best, L_j the
    # largest second difference at j−1, j, j+1.
    sd = np.empty(K)
    L_max = 0.0
    f_m = f_k[K - 1]
    for k in range(K):
        f_0 = f_k[k]
        f_p = f_k[k + 1] if k + 1 < K else f_k[0]
        sd[k] = max(f_m + f_p - 2.0 * f_0, 0.0)
        L_max = max(L_max, sd[k])
        f_m = f_0
    s_best = math.nan
    phi_best = math.inf
    warm = math.isfinite(s_prev)
    phi_w = math.inf
    if warm:
        s_best, phi_w = _newton1(p, t, kind, cp, s_prev, ds, jet)
        phi_best = phi_w - tol  # ties keep the warm branch
    limit = best + 0.25 * L_max + tol  # no margin_k exceeds it: a cheap first test
    for k in range(K):
        f_0 = f_k[k]
        if f_0 > limit:
            continue
        km = k - 1 if k > 0 else K - 1
        kp = k + 1 if k + 1 < K else 0
        f_m = f_k[km]
        f_p = f_k[kp]
        if not (f_0 <= f_m and f_0 <= f_p):
            continue
        margin = 0.25 * max(sd[k], max(sd[km], sd[kp])) + tol
        if f_0 - margin > best:
            continue
        s0 = table[k, 0]
        if warm:
            # as curve_field._witness_one: skip the warm basin and what cannot beat it
            if abs((s0 - s_best + math.pi) % _TWO_PI - math.pi) <= ds:
                continue
            if f_0 + p2 - margin >= phi_w:
                continue
        curv = f_m - 2.0 * f_0 + f_p
        if curv > 0:
            s0 += min(max(0.5 * ds * (f_m - f_p) / curv, -0.5 * ds), 0.5 * ds)
        s_j, phi_j = _newton1(p, t, kind, cp, s0, ds, jet)
        if phi_j < phi_best or s_best != s_best:  # the first one also if phi overflowed
            s_best, phi_best = s_j, phi_j
    return s_best % _TWO_PI


# --------------------------------------------------------------------------- F
@_jit("i8(R1, f8, i8, R2, R2, f8, R2, R2, R2, R1, b1, W1, W2)")
def _safe_field_kernel(p, t, kind, cp, table, s_prev, O, V, M, prm, reverse, sc, vec):
    """F (32) and its terms for one point; ``prm`` = (v_r, k_G, lam, B_in, B_in0, k_B, h).

    Writes the scalars `SCALARS` into ``sc`` and the vectors `VECTORS` into the rows
    of ``vec``; returns a status code.
    """
    n = p.shape[0]
    v_r, k_G, lam, B_in, B_in0, k_B, h = prm[0], prm[1], prm[2], prm[3], prm[4], prm[5], prm[6]
    v2 = v_r * v_r
    F, Phi, Psi, grad, c = vec[0], vec[1], vec[2], vec[3], vec[4]
    Phi_S, Phi_T, Psi_S, Psi_T = vec[5], vec[6], vec[7], vec[8]
    # Φ (spec §1), as curve_field._curve_field_one.
    jet = np.empty((3, n))
    s_star = _witness(p, t, kind, cp, table, s_prev, jet)
    _jet1(kind, cp, s_star, t, jet)
    d2 = 0.0
    cs2 = 0.0
    for j in range(n):
        c[j] = jet[0, j]
        D = p[j] - c[j]
        d2 += D * D
        cs2 += jet[1, j] * jet[1, j]
    d = math.sqrt(d2)
    ncs = math.sqrt(cs2)
    G = _TWO_OVER_PI * math.atan(k_G * d)
    H = math.sqrt(max(1.0 - G * G, 0.0))
    for j in range(n):
        Nj = -(p[j] - c[j]) / d if d > 0.0 else 0.0
        Tj = jet[1, j] / ncs if cs2 > 0.0 else 0.0
        if reverse:
            Tj = -Tj
        Phi_S[j] = G * Nj + H * Tj
    tj = np.empty((2, n))
    _tjet1(kind, cp, s_star, t, tj)
    if kind == KIND_PAPER2D or kind == KIND_PAPER3D:
        num = 0.0
        den = 0.0
        for j in range(n):
            D = p[j] - c[j]
            num += tj[0, j] * jet[1, j] - D * tj[1, j]
            den += D * jet[2, j]
        den -= cs2
        floor = cs2 / _KAPPA_MAX  # as curve_field: condition number capped at κ_max
        if abs(den) < floor:
            den = floor if den > 0.0 else -floor
        s_dot = num / den if den != 0.0 else 0.0
        for j in range(n):
            Phi_T[j] = tj[0, j] + s_dot * jet[1, j]
    else:
        for j in range(n):
            Phi_T[j] = 0.0
    a = 0.0
    b2 = 0.0
    for j in range(n):
        a += Phi_S[j] * Phi_T[j]
        b2 += Phi_T[j] * Phi_T[j]
    eta_Phi = -a + math.sqrt(max(a * a + v2 - b2, 0.0)) if b2 <= v2 else 0.0
    for j in range(n):
        Phi[j] = eta_Phi * Phi_S[j] + Phi_T[j]
    # D^h (10)–(16).
    D_h, dD_dt, D_O, _, status = _smooth_distance_kernel(p, O, V, h, grad, False)
    if status != OK:
        return status
    # Blend weights (13), (26), (29)–(31), as safe_field.blend_weights.
    B = D_h - 0.5 * lam * lam
    C_phi = 0.0
    for j in range(n):
        C_phi += grad[j] * Phi[j]
    C_phi += dD_dt
    Theta1 = min(max((B - B_in) / (B_in0 - B_in), 0.0), 1.0)
    Theta2 = min(max(k_B * C_phi, 0.0), 1.0)
    Theta = min(Theta1 + Theta2, 1.0)
    # Ψ^h (17)–(25), as obstacle_field._obstacle_field_one.
    # As obstacle_field._obstacle_field_one: directions from g = ∇D^h/max|∂_j D^h| (‖∇D^h‖²
    # overflows for points ≳ 1e154 away) and T_O up to the positive scale of g and M.
    g_max = 0.0
    for j in range(n):
        g_max = max(g_max, abs(grad[j]))
    inv_g = 1.0 / g_max if g_max > 0.0 else 1.0
    gs2 = 0.0
    for j in range(n):
        x = grad[j] * inv_g
        gs2 += x * x
    gs = math.sqrt(gs2)
    gn = g_max * gs
    G = _TWO_OVER_PI * math.atan(k_G * abs(B))
    H = math.sqrt(max(1.0 - G * G, 0.0))
    rate = 0.0
    if gn > _GRAD_FLOOR:
        m_max = 0.0
        for j in range(n):
            for m in range(n):
                m_max = max(m_max, abs(M[j, m]))
        inv_m = 1.0 / m_max if m_max > 0.0 else 1.0
        T_O = np.empty(n)
        tn2 = 0.0
        mh2 = 0.0
        for j in range(n):
            x = 0.0
            for m in range(n):
                Mh = M[j, m] * inv_m
                x += Mh * (grad[m] * inv_g)
                mh2 += Mh * Mh
            T_O[j] = x
            tn2 += x * x
        tn = math.sqrt(tn2)
        sign = 1.0 if B > 0.0 else (-1.0 if B < 0.0 else 0.0)
        rate = dD_dt / gn
        circulate = tn > _TO_REL_FLOOR * math.sqrt(mh2) * gs
        for j in range(n):
            n_hat = grad[j] * inv_g / gs
            Psi_S[j] = (-G * sign) * n_hat
            if circulate:
                Psi_S[j] = Psi_S[j] + (H / tn) * T_O[j]
            Psi_T[j] = -rate * n_hat
    else:
        for j in range(n):
            Psi_S[j] = 0.0
            Psi_T[j] = 0.0
    a = 0.0
    for j in range(n):
        a += Psi_S[j] * Psi_T[j]
    b2 = rate * rate
    eta_Psi = -a + math.sqrt(max(a * a + v2 - b2, 0.0)) if b2 <= v2 else 0.0
    for j in range(n):
        Psi[j] = eta_Psi * Psi_S[j] + Psi_T[j]
        F[j] = Phi[j] if Theta >= 1.0 else Theta * Phi[j] + (1.0 - Theta) * Psi[j]  # (32)
    sc[0], sc[1], sc[2], sc[3], sc[4], sc[5] = Theta1, Theta2, Theta, B, D_h, dD_dt
    sc[6], sc[7], sc[8], sc[9], sc[10], sc[11] = s_star, d, C_phi, eta_Phi, eta_Psi, D_O
    return OK


# --------------------------------------------------------------------------- glue
_TABLES: dict[int, np.ndarray] = {}


def _table(K: int) -> np.ndarray:
    """Coarse grid s_k (as np.linspace(0, 2π, K, endpoint=False)) and its trigonometry."""
    tab = _TABLES.get(K)
    if tab is None:
        s = np.linspace(0.0, 2.0 * np.pi, K, endpoint=False)
        tab = np.ascontiguousarray(
            np.column_stack(
                [s, np.cos(s), np.sin(s), np.cos(2 * s), np.sin(2 * s), 0.5 * np.cos(2 * s),
                 1.5 * np.cos(s), 1.5 * np.sin(s)]
            )
        )  # fmt: skip
        _TABLES[K] = tab
    return tab


def curve_kernel_data(curve) -> tuple[int, np.ndarray, np.ndarray] | None:
    """(kind, parameters (3, n), coarse table) if the kernel knows this curve exactly, else None.

    Only the exact library classes (a subclass may override its value), cached on the curve.
    """
    cached = curve.__dict__.get("_flightvf_kernel")
    if cached is not None:
        return cached if cached[0] else None
    cls = type(curve)
    kind = 0
    cp = np.zeros((3, curve.n))
    if cls in (Ellipse, Circle):
        kind = KIND_ELLIPSE
        cp = np.ascontiguousarray(np.vstack([curve.center, curve._A, curve._B]))
    elif cls is FigureEight:
        kind = KIND_EIGHT
        cp = np.ascontiguousarray(np.vstack([curve.center, curve._A, curve._B]))
    elif cls is Paper2DDynamicCurve:
        kind = KIND_PAPER2D
    elif cls is Paper3DDynamicCurve:
        kind = KIND_PAPER3D
    data = (kind, cp, _table(int(curve.coarse_samples)))
    curve.__dict__["_flightvf_kernel"] = data
    return data if kind else None


def params_vector(params) -> np.ndarray:
    """(v_r, k_G, lam, B_in, B_in0, k_B, h) of FieldParams, cached on the (frozen) params."""
    vec = params.__dict__.get("_flightvf_kernel")
    if vec is None:
        vec = np.array(
            [params.v_r, params.k_G, params.lam, params.B_in, params.B_in0, params.k_B, params.h],
            dtype=float,
        )
        object.__setattr__(params, "_flightvf_kernel", vec)
    return vec


def safe_field_one(p, t, data, O, V, M, params, reverse, s_prev):
    """Run the compiled F for one point; returns (scalars (12,), vectors (9, n)).

    ``p`` (n,) finite float array, ``O``/``V`` (N, n) float (V may be None), N ≥ 1,
    ``data`` from :func:`curve_kernel_data`. Raises ValueError for non-finite points.
    """
    n = p.shape[0]
    kind, cp, table = data
    sc = np.empty(len(SCALARS))
    vec = np.empty((len(VECTORS), n))
    status = _safe_field_kernel(
        p,
        t,
        kind,
        cp,
        table,
        math.nan if s_prev is None else float(s_prev),
        O if O.flags.c_contiguous else np.ascontiguousarray(O),
        _no_velocities(n)
        if V is None
        else (V if V.flags.c_contiguous else np.ascontiguousarray(V)),
        M if M.flags.c_contiguous else np.ascontiguousarray(M, dtype=float),
        params_vector(params),
        bool(reverse),
        sc,
        vec,
    )
    _raise_status(status)
    return sc, vec


def skew_matrix(params, n: int) -> np.ndarray:
    """params.skew(n) (validated), cached on the frozen params per dimension."""
    cache = params.__dict__.get("_flightvf_skew")
    if cache is None:
        cache = {}
        object.__setattr__(params, "_flightvf_skew", cache)
    M = cache.get(n)
    if M is None:
        M = np.ascontiguousarray(params.skew(n), dtype=float)
        cache[n] = M
    return M
