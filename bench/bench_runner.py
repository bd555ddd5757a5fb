"""Benchmark: the kinematic runner on the paper's 3-D dynamic scenario, 40 s at 200 Hz.

Target (issue 2): <= 5 s wall for the safe field. RK4 makes 4 field evaluations per
step, 8000 steps -> 32 001 evaluations. Prints medians over repeated runs and the
per-evaluation cost of the field alone, to show where the time goes.

    .venv/bin/python bench/bench_runner.py [--repeats 3] [--duration 40]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from flightvf.runner import run_kinematic
from flightvf.safe_field import METHODS
from flightvf.scenario import builtin


def field_cost(sc, method: str, reps: int = 2000) -> float:
    """Median-free mean cost of one field evaluation along a recorded trajectory [µs]."""
    res = run_kinematic(sc, method, dt=0.02, duration=reps * 0.02)
    f = METHODS[method]
    t0 = time.perf_counter()
    for t, p in zip(res.t, res.p):
        pts, vel = sc.sample_obstacles(t)
        f(p, t, sc.curve, pts, vel, sc.params, reverse=sc.reverse)
    return (time.perf_counter() - t0) / len(res.t) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--dt", type=float, default=0.005)
    ap.add_argument("--scenario", default="paper-3d-dynamic")
    args = ap.parse_args()
    sc = builtin(args.scenario)
    n_points = len(sc.sample_obstacles(0.0)[0])
    load = os.getloadavg()[0]
    print(
        f"{args.scenario}: {args.duration:g} s at {1 / args.dt:g} Hz, N = {n_points} points "
        f"(load average {load:.1f} on {os.cpu_count()} CPUs)"
    )
    for method in ("safe", "baseline"):
        walls, cpus = [], []
        for _ in range(args.repeats):
            r = run_kinematic(sc, method, dt=args.dt, duration=args.duration)
            walls.append(r.wall_time)
            cpus.append(r.cpu_time)
        med = statistics.median(walls)
        per_eval = med / r.evaluations * 1e6
        cost = field_cost(sc, method)
        t0 = time.perf_counter()
        for t in np.linspace(0.0, 40.0, 4000):
            sc.sample_obstacles(t)
            sc.true_distance(r.p[0], t)
        geo = (time.perf_counter() - t0) / 4000 * 1e6
        runs = ", ".join(f"{w:.2f}" for w in walls)
        print(
            f"  {method:8s} wall median {med:6.2f} s (runs: {runs}), "
            f"process CPU median {statistics.median(cpus):6.2f} s; "
            f"{r.evaluations} evaluations, {per_eval:.0f} µs each in the loop; "
            f"field alone {cost:.0f} µs; sample+true distance {geo:.0f} µs"
        )


if __name__ == "__main__":
    main()
