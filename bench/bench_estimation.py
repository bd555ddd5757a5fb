"""Benchmark of flightvf.estimation: 1000 point tracks at 100 Hz (target <= 2 ms per update).

Prints medians over repeated frames:
- ObstacleTracker.update_points for N points, batched and filterpy backends;
- ObstacleTracker.estimate (extrapolation of all tracks to a query time);
- a rigid-body pose update and the estimate of its surface points.

Run: .venv/bin/python bench/bench_estimation.py
"""

from __future__ import annotations

import time

import numpy as np

from flightvf.estimation import ObstacleTracker, TrackerConfig
from flightvf.estimation import rotations as so


def _median_ms(fn, frames: int) -> float:
    times = []
    for k in range(frames):
        t0 = time.perf_counter()
        fn(k)
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def bench_points(n_points: int, batched: bool, frames: int) -> tuple[float, float]:
    rng = np.random.default_rng(0)
    tr = ObstacleTracker(TrackerConfig(dimension=3, q=1.0, sigma=0.005, batched=batched))
    ids = np.arange(n_points)
    p0 = rng.uniform(-3, 3, (n_points, 3))
    v = rng.uniform(-1, 1, (n_points, 3))
    dt = 0.01
    noise = 0.005 * rng.standard_normal((frames + 1, n_points, 3))
    tr.update_points(0.0, ids, p0 + noise[0])  # tracks created outside the timing

    def update(k: int) -> None:
        t = (k + 1) * dt
        tr.update_points(t, ids, p0 + v * t + noise[k + 1])

    upd = _median_ms(update, frames)
    est = _median_ms(lambda k: tr.estimate((frames + 0.5) * dt), max(frames // 2, 5))
    return upd, est


def bench_body(frames: int) -> tuple[float, float]:
    body = np.random.default_rng(1).uniform(-0.2, 0.2, (200, 3))
    tr = ObstacleTracker(TrackerConfig(dimension=3, bodies={"b": body}))
    tr.update_pose(0.0, "b", np.zeros(3), [0, 0, 0, 1])

    def update(k: int) -> None:
        t = (k + 1) * 0.01
        tr.update_pose(t, "b", [0.1 * t, 0, 0], so.yaw_to_quat(t))

    upd = _median_ms(update, frames)
    est = _median_ms(lambda k: tr.estimate(frames * 0.01 + 0.005), frames)
    return upd, est


def main() -> None:
    print("| case | update median (ms) | estimate median (ms) |")
    print("|---|---:|---:|")
    for n in (100, 1000, 10000):
        u, e = bench_points(n, True, 200 if n <= 1000 else 50)
        print(f"| batched, {n} points | {u:.3f} | {e:.3f} |")
    for n in (100, 1000):
        u, e = bench_points(n, False, 20)
        print(f"| filterpy per point, {n} points | {u:.3f} | {e:.3f} |")
    u, e = bench_body(200)
    print(f"| rigid body pose, 200 surface points | {u:.3f} | {e:.3f} |")


if __name__ == "__main__":
    main()
