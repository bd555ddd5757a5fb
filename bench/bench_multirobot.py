"""How the cost of the centralised multi-robot field grows with k.

For k = 2, 3, 4, 8 (and 12) agents in R² (and R³ for comparison) on one circle, time
per evaluation of

* ``points``: building the sampled forbidden set (nearest points + samples),
* ``field``: the whole joint field F(p, t) (points + smooth distance + curve
  field + obstacle field), i.e. one call of the control loop,

with the k(k−1)/2 pair sets (the default) and with all 2^k − k − 1
coincidence sets of the paper. Prints medians as a Markdown table.

    .venv/bin/python bench/bench_multirobot.py [--reps 200]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from flightvf.curves import Circle
from flightvf.multirobot import JointCurve, MultiRobotSystem, box_walls
from flightvf.params import FieldParams


def _median_time(fn, reps: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _system(k: int, m: int, higher: bool, walls: bool) -> MultiRobotSystem:
    center = (0.0,) * m
    curve = JointCurve.shared(Circle(1.0, center=center), k, directions="opposite")
    M = None if (k * m) % 2 == 0 else [[0, -1, 0], [1, 0, 0], [0, 0, 0]]
    box = box_walls((-1.5,) * m, (1.5,) * m) if walls else ()
    return MultiRobotSystem(
        curve,
        0.2,
        FieldParams(B_in=0.005, B_in0=0.02),
        walls=box,
        include_higher_order=higher,
        M=M,
    )


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=200)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    print("| m | k | sets | walls | forbidden sets | sampled points N | points (ms) | field (ms) |")
    print("|---|---|---|---|---|---|---|---|")
    for m in (2, 3):
        for k in (2, 3, 4, 8, 12) if m == 2 else (2, 3, 4, 8):
            for higher in (False, True):
                for walls in (False, True) if not higher else (False,):
                    system = _system(k, m, higher, walls)
                    a = 2 * np.pi * np.arange(k) / k
                    P = np.zeros((k, m))
                    P[:, 0], P[:, 1] = np.cos(a), np.sin(a)
                    P += rng.normal(scale=0.05, size=P.shape)
                    p = system.space.stack(P)
                    pts, _ = system.forbidden_points(p)
                    n_sets = len(system.forbidden_sets())
                    reps = max(10, args.reps // (1 if k <= 4 else 4 if k == 8 else 20))
                    t_pts = _median_time(lambda s=system, p=p: s.forbidden_points(p), reps)
                    t_f = _median_time(lambda s=system, p=p: s.joint_field(p, 0.3), reps)
                    kind = "2^k−k−1" if higher else "pairs"
                    n_walls = 2 * m if walls else "–"
                    print(
                        f"| {m} | {k} | {kind} | {n_walls}"
                        f" | {n_sets} | {pts.shape[0]} | {1e3 * t_pts:.3f} | {1e3 * t_f:.3f} |"
                    )


if __name__ == "__main__":
    main()
