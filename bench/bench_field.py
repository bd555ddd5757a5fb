"""Benchmark of the core field evaluation (medians of repeated runs).

Targets (issue 2): one F evaluation, time-varying 3-D curve, N = 1 000 obstacle
points ≤ 150 µs and N = 100 000 ≤ 5 ms; a vectorised grid of 10 000 query
points in 2-D with N = 200 ≤ 50 ms.

    .venv/bin/python bench/bench_field.py [--repeat 7]
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import time

import numpy as np

from flightvf.baseline import baseline_field
from flightvf.curves import paper_2d_dynamic_curve, paper_3d_dynamic_curve
from flightvf.params import FieldParams
from flightvf.safe_field import safe_field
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
    rows = [
        ("F, 3-D dynamic curve, N=1000, near obstacle", single_point(1000, near, repeat=r), 150e-6),
        ("F, 3-D dynamic curve, N=1000, far (Θ=1)", single_point(1000, far, repeat=r), 150e-6),
        ("F + FieldTerms, N=1000, near", single_point(1000, near, terms=True, repeat=r), None),
        ("baseline F, N=1000, near", single_point(1000, near, baseline_field, repeat=r), None),
        ("F, 3-D dynamic curve, N=100000, near",
         single_point(100_000, near, number=10, repeat=r), 5e-3),
        ("grid 10000 points, 2-D dynamic curve, N=200", grid(repeat=r), 50e-3),
    ]  # fmt: skip
    O = cube_points(1000)
    p = np.array(near)
    t_sd = median_time(lambda: smooth_distance(p, O, 0.2, O), 500, r)
    rows.append(("smooth_distance only, N=1000", t_sd, None))
    print(f"{'case':50s} {'median':>12s} {'target':>10s}")
    for name, t, target in rows:
        tgt = "" if target is None else f"{target * 1e6:.0f} µs"
        ok = "" if target is None else ("  ok" if t <= target else "  MISSED")
        print(f"{name:50s} {t * 1e6:10.1f} µs {tgt:>10s}{ok}")


if __name__ == "__main__":
    main()
