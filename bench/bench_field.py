"""Benchmark of the core field evaluation (medians of repeated runs).

Targets (issue 17): one F evaluation, time-varying 3-D curve, N = 1 000 obstacle
points ≤ 15 µs and N = 100 000 ≤ 1 ms (the compiled kernel, `flightvf.field_kernel`);
a vectorised grid of 10 000 query points in 2-D with N = 200 ≤ 50 ms. Each
single-point figure is printed beside the numpy reference path
(`safe_field_reference`, the previous implementation) measured in the same run.

    .venv/bin/python bench/bench_field.py [--repeat 7]
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import statistics
import time

import numpy as np

from flightvf.baseline import baseline_field
from flightvf.curves import paper_2d_dynamic_curve, paper_3d_dynamic_curve
from flightvf.params import FieldParams
from flightvf.safe_field import safe_field, safe_field_reference
from flightvf.smooth_distance import smooth_distance

M21 = [[0, -1, 0], [1, 0, 0], [0, 0, 0]]


def cube_points(N: int, side: float = 0.4, center=(1.0, 0.0, 1.0), seed: int = 0) -> np.ndarray:
    """N points on the surface of a cube (random faces, uniform on each face)."""
    rng = np.random.default_rng(seed)
    P = rng.uniform(-0.5, 0.5, size=(N, 3))
    axis = rng.integers(0, 3, N)
    P[np.arange(N), axis] = rng.choice([-0.5, 0.5], N)
    return P * side + np.asarray(center)


CLOCK = time.perf_counter


def median_time(fn, number: int, repeat: int) -> float:
    """Median over ``repeat`` runs of the mean time of ``number`` calls, in seconds.

    The clock is wall time, or process CPU time with ``--cpu`` (less disturbed
    when other jobs share the cores).
    """
    runs = []
    for _ in range(repeat):
        t0 = CLOCK()
        for _ in range(number):
            fn()
        runs.append((CLOCK() - t0) / number)
    return statistics.median(runs)


def naive_safe_field(p, t, curve, O, V, params):
    """Plain per-point Python reference of F (32): loops over obstacle points and
    curve samples, scipy's bounded scalar minimiser for the witness. The yardstick
    for the speed-up ratio (immune to the load of a shared machine)."""
    from scipy.optimize import minimize_scalar

    n = len(p)
    p = [float(x) for x in p]
    K = 64
    best, s0 = math.inf, 0.0
    for k in range(K):
        s = 2 * math.pi * k / K
        c = curve.value(s, t)
        d2 = sum((p[j] - c[j]) ** 2 for j in range(n))
        if d2 < best:
            best, s0 = d2, s
    res = minimize_scalar(
        lambda s: float(np.sum((np.array(p) - curve.value(s, t)) ** 2)),
        bounds=(s0 - 2 * math.pi / K, s0 + 2 * math.pi / K),
        method="bounded",
        options={"xatol": 1e-10},
    )
    s = res.x
    c, cs, css = curve.value(s, t), curve.c_s(s, t), curve.c_ss(s, t)
    ct, cst = curve.c_t(s, t), curve.c_st(s, t)
    D = [p[j] - c[j] for j in range(n)]
    d = math.sqrt(sum(x * x for x in D))
    ncs = math.sqrt(sum(x * x for x in cs))
    G = 2 / math.pi * math.atan(params.k_G * d)
    H = math.sqrt(1 - G * G)
    Phi_S = [(-G * D[j] / d if d > 0 else 0.0) + H * cs[j] / ncs for j in range(n)]
    num = sum(ct[j] * cs[j] for j in range(n)) - sum(D[j] * cst[j] for j in range(n))
    den = sum(D[j] * css[j] for j in range(n)) - ncs * ncs
    sd = num / den
    Phi_T = [ct[j] + cs[j] * sd for j in range(n)]
    a = sum(Phi_S[j] * Phi_T[j] for j in range(n))
    b2 = sum(x * x for x in Phi_T)
    eta = -a + math.sqrt(max(a * a + params.v_r**2 - b2, 0.0))
    Phi = [eta * Phi_S[j] + Phi_T[j] for j in range(n)]
    h = params.h
    logs = []
    for i in range(len(O)):
        di = 0.5 * sum((p[j] - O[i][j]) ** 2 for j in range(n))
        logs.append(-math.log(di) / h)
    m = max(logs)
    L = m + math.log(sum(math.exp(x - m) for x in logs))
    D_h = math.exp(-h * L)
    grad = [0.0] * n
    dDdt = 0.0
    for i in range(len(O)):
        di = 0.5 * sum((p[j] - O[i][j]) ** 2 for j in range(n))
        ai = math.exp(logs[i] - L) * D_h / di
        for j in range(n):
            grad[j] += ai * (p[j] - O[i][j])
            dDdt -= ai * (p[j] - O[i][j]) * V[i][j]
    B = D_h - params.lam**2 / 2
    C = sum(grad[j] * Phi[j] for j in range(n)) + dDdt
    th1 = min(max((B - params.B_in) / (params.B_in0 - params.B_in), 0.0), 1.0)
    th = min(th1 + min(max(params.k_B * C, 0.0), 1.0), 1.0)
    gn = math.sqrt(sum(x * x for x in grad))
    M = params.skew(n)
    T_O = [sum(M[j][k] * grad[k] for k in range(n)) for j in range(n)]
    tn = math.sqrt(sum(x * x for x in T_O))
    G = 2 / math.pi * math.atan(params.k_G * abs(B))
    H = math.sqrt(1 - G * G)
    sgn = (B > 0) - (B < 0)
    Psi_S = [-G * sgn * grad[j] / gn + (H * T_O[j] / tn if tn > 0 else 0.0) for j in range(n)]
    Psi_T = [-grad[j] / gn**2 * dDdt for j in range(n)]
    a = sum(Psi_S[j] * Psi_T[j] for j in range(n))
    b2 = sum(x * x for x in Psi_T)
    eta = -a + math.sqrt(max(a * a + params.v_r**2 - b2, 0.0)) if b2 <= params.v_r**2 else 0.0
    Psi = [eta * Psi_S[j] + Psi_T[j] for j in range(n)]
    return np.array([th * Phi[j] + (1 - th) * Psi[j] for j in range(n)])


def single_point(N: int, p, method=safe_field, terms=False, number=200, repeat=7) -> float:
    curve = paper_3d_dynamic_curve()
    params = FieldParams(M=M21, k_B=40.0)
    O = cube_points(N)
    V = np.tile([0.0, 0.0, 0.125], (N, 1))
    clock = itertools.count(0.0, 0.005)  # a new t every call: no cached samples
    p = np.asarray(p, float)
    return median_time(
        lambda: method(p, next(clock), curve, O, V, params, terms=terms), number, repeat
    )


def grid(P: int = 10_000, N: int = 200, repeat: int = 7) -> float:
    curve = paper_2d_dynamic_curve()
    params = FieldParams(k_B=40.0)
    rng = np.random.default_rng(1)
    theta = rng.uniform(0, 2 * np.pi, N)
    O = np.column_stack([np.cos(theta), np.sin(theta)]) * 0.4
    V = np.zeros_like(O)
    side = int(np.sqrt(P))
    x, y = np.meshgrid(np.linspace(-3, 3, side), np.linspace(-3, 3, side))
    X = np.column_stack([x.ravel(), y.ravel()])
    clock = itertools.count(0.0, 0.005)
    return median_time(lambda: safe_field(X, next(clock), curve, O, V, params), 1, repeat)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--cpu", action="store_true", help="process CPU time instead of wall time")
    args = ap.parse_args(argv)
    global CLOCK
    CLOCK = time.process_time if args.cpu else time.perf_counter
    print(f"clock: {'process CPU' if args.cpu else 'wall'} time, medians of {args.repeat} runs")
    r = args.repeat
    near = [0.7, 0.05, 1.0]  # 0.1 m from the cube: Ψ^h is evaluated and blended
    far = [-2.2, -0.3, -0.1]  # the paper's start: Θ = 1, Ψ^h skipped
    ref = safe_field_reference
    rows = [
        ("F, 3-D dynamic curve, N=1000, near obstacle", single_point(1000, near, repeat=r), 15e-6),
        ("  numpy reference, same case", single_point(1000, near, ref, repeat=r), None),
        ("F, 3-D dynamic curve, N=1000, far (Θ=1)", single_point(1000, far, repeat=r), 15e-6),
        ("  numpy reference, same case", single_point(1000, far, ref, repeat=r), None),
        ("F + FieldTerms, N=1000, near", single_point(1000, near, terms=True, repeat=r), None),
        ("  numpy reference, same case",
         single_point(1000, near, ref, terms=True, repeat=r), None),
        ("baseline F, N=1000, near", single_point(1000, near, baseline_field, repeat=r), None),
        ("F, 3-D dynamic curve, N=100000, near",
         single_point(100_000, near, number=10, repeat=r), 1e-3),
        ("  numpy reference, same case",
         single_point(100_000, near, ref, number=10, repeat=r), None),
        ("grid 10000 points, 2-D dynamic curve, N=200", grid(repeat=r), 50e-3),
    ]  # fmt: skip
    O = cube_points(1000)
    p = np.array(near)
    V = np.tile([0.0, 0.0, 0.125], (1000, 1))
    curve, params = paper_3d_dynamic_curve(), FieldParams(M=M21, k_B=40.0)
    F_ref = naive_safe_field(p, 1.0, curve, O, V, params)
    F = safe_field(p, 1.0, curve, O, V, params)
    print(f"check: |F - F_naive| = {np.max(np.abs(F - F_ref)):.2e}")
    t_naive = median_time(lambda: naive_safe_field(p, 1.0, curve, O, V, params), 3, max(3, r // 2))
    rows.append(("naive per-point Python F, N=1000, near", t_naive, None))
    t_sd = median_time(lambda: smooth_distance(p, O, 0.2, O), 500, r)
    rows.append(("smooth_distance only, N=1000", t_sd, None))
    print(f"{'case':50s} {'median':>12s} {'target':>10s}")
    for name, t, target in rows:
        tgt = "" if target is None else f"{target * 1e6:.0f} µs"
        ok = "" if target is None else ("  ok" if t <= target else "  MISSED")
        print(f"{name:50s} {t * 1e6:10.1f} µs {tgt:>10s}{ok}")
    print(f"speed-up of F (N=1000, near) over the naive reference: {t_naive / rows[0][1]:.0f}x")
    for k in (0, 2, 4, 7):
        print(f"compiled vs numpy reference, {rows[k][0]}: {rows[k + 1][1] / rows[k][1]:.1f}x")
    if hasattr(os, "getloadavg"):
        print(f"load average during the run: {os.getloadavg()[0]:.2f} (2 cores)")


if __name__ == "__main__":
    main()
