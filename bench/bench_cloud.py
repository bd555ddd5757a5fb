"""Benchmark of the anonymous-cloud tracker (flightvf.estimation.cloud).

Targets (issue 16): ``CloudTracker.update`` <= 2 ms for a 2 000-return scan and
<= 10 ms for 20 000 returns (medians). The scene: K boxes (0.5 m) moving at up to
1 m/s and turning, each seen on its near faces by a sensor at the origin, plus a
static wall; the returns are spread over the objects, with 1 cm noise and 20 %
dropouts, re-sampled every scan (anonymous: new points each time). The tracks
exist before the timing starts (the steady state of a flight).

Wall and process-CPU medians are both printed: on a shared machine the CPU time
is the steadier figure (numpy may use more than one thread, so CPU can exceed wall).

Run: .venv/bin/python bench/bench_cloud.py
"""

from __future__ import annotations

import time

import numpy as np

from flightvf.estimation.cloud import CloudTracker, CloudTrackerConfig


def scene(rng, n_returns: int, t: float, k: int = 6) -> np.ndarray:
    per = n_returns // (k + 1)
    out = []
    for j in range(k):
        ang = 2 * np.pi * j / k
        c = np.array([4 * np.cos(ang), 4 * np.sin(ang), 1.0]) + t * np.array(
            [np.cos(ang + 1), np.sin(ang + 1), 0.0]
        )
        # points on the two faces of a 0.5 m box that face the origin (approximately)
        u = rng.uniform(-0.25, 0.25, (per, 3))
        face = rng.integers(0, 2, per)
        u[face == 0, 0] = -0.25 * np.sign(c[0])
        u[face == 1, 1] = -0.25 * np.sign(c[1])
        psi = 0.3 * t * (1 if j % 2 else -1)
        R = np.array([[np.cos(psi), -np.sin(psi), 0], [np.sin(psi), np.cos(psi), 0], [0, 0, 1]])
        out.append(c + u @ R.T)
    wall = np.column_stack([np.full(per, 7.0), rng.uniform(-5, 5, per), rng.uniform(0.2, 2.5, per)])
    P = np.concatenate(out + [wall])
    keep = rng.random(len(P)) >= 0.2
    return P[keep] + 0.01 * rng.standard_normal((int(keep.sum()), 3))


def bench(n_returns: int, frames: int) -> tuple[float, float, float, int, int]:
    rng = np.random.default_rng(0)
    tr = CloudTracker(CloudTrackerConfig(dimension=3, sigma=0.01))
    dt = 0.1
    scans = [scene(rng, int(n_returns / 0.8), k * dt) for k in range(frames + 5)]
    for k in range(5):
        tr.update(k * dt, scans[k])
    times, cpu, est = [], [], []
    for k in range(5, frames + 5):
        t0, c0 = time.perf_counter(), time.process_time()
        tr.update(k * dt, scans[k])
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        t1 = time.perf_counter()
        e = tr.estimate(k * dt + 0.02)
        est.append(time.perf_counter() - t1)
    n_scan = int(np.median([len(s) for s in scans]))
    return (
        1e3 * float(np.median(times)),
        1e3 * float(np.median(cpu)),
        1e3 * float(np.median(est)),
        n_scan,
        len(e.points),
    )


def main() -> None:
    print(
        "| returns per scan | tracks | update median wall (ms) | update median CPU (ms) "
        "| estimate median (ms) | points out |"
    )
    print("|---:|---:|---:|---:|---:|---:|")
    for n, frames in ((2000, 60), (20000, 30)):
        u, c, e, ns, npts = bench(n, frames)
        print(f"| {ns} | 7 | {u:.2f} | {c:.2f} | {e:.2f} | {npts} |")


if __name__ == "__main__":
    main()
