"""Real-time factor of the simulator: 240 Hz physics, the inner loop of every vehicle every
step, DIRECT mode, no camera. Prints medians over repeats (targets: 1 vehicle >= 100x,
10 vehicles >= 10x), by wall clock and by this process's CPU time (the machine may be
shared: CPU time is what the simulator itself costs).

    .venv/bin/python bench/bench_sim.py [--repeats 5] [--seconds 20]
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time

import pybullet as p

from sim.sensors import LidarConfig
from sim.world import World

LIDAR = LidarConfig(n_azimuth=360, n_elevation=3, elevation_deg=(-15.0, 15.0), range=10.0)


def _fly(world: World, seconds: float) -> tuple[float, float]:
    """Wall and CPU seconds to simulate ``seconds`` with changing velocity setpoints (1 Hz)."""
    vs = world.vehicles
    t0 = time.perf_counter()
    c0 = time.process_time()
    for k in range(round(seconds)):
        a = 0.7 * k
        for i, v in enumerate(vs):
            v.set_velocity_setpoint(
                [0.5 * math.cos(a + i), 0.5 * math.sin(a + i), 0.0], yaw_rate=0.2
            )
        world.run(1.0)
    return time.perf_counter() - t0, time.process_time() - c0


def rtf(
    n: int, seconds: float, repeats: int, scenario=None, airframe: str = "cf2x", **kw
) -> tuple[float, float]:
    """Median real-time factors (wall clock, CPU time of this process)."""
    wall, cpu = [], []
    for r in range(repeats):
        w = World(
            scenario, n_vehicles=n, airborne=True, spacing=1.0, airframe=airframe, seed=r, **kw
        )
        dw, dc = _fly(w, seconds)
        wall.append(seconds / dw)
        cpu.append(seconds / dc)
        w.close()
    return statistics.median(wall), statistics.median(cpu)


def bare_bullet(seconds: float, repeats: int) -> tuple[float, float]:
    out, cpu = [], []
    for _ in range(repeats):
        c = p.connect(p.DIRECT)
        p.setTimeStep(1 / 240, physicsClientId=c)
        p.createMultiBody(
            0, p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c), physicsClientId=c
        )
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=0.06, height=0.025, physicsClientId=c)
        p.createMultiBody(0.027, col, basePosition=[0, 0, 1], physicsClientId=c)
        n = round(seconds * 240)
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(n):
            p.stepSimulation(physicsClientId=c)
        out.append(seconds / (time.perf_counter() - t0))
        cpu.append(seconds / (time.process_time() - c0))
        p.disconnect(c)
    return statistics.median(out), statistics.median(cpu)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=20.0)
    a = ap.parse_args()
    rows = [
        ("bare Bullet step, 1 body, no controller", bare_bullet(a.seconds, a.repeats), None),
        ("cf2x, 1 vehicle, no obstacles", rtf(1, a.seconds, a.repeats), 100.0),
        ("cf2x, 10 vehicles, no obstacles", rtf(10, a.seconds, a.repeats), 10.0),
        ("generic_quad, 1 vehicle", rtf(1, a.seconds, a.repeats, airframe="generic_quad"), 100.0),
        (
            "cf2x, 1 vehicle, paper-2d-dynamic (moving obstacle, safety, sensing)",
            rtf(1, a.seconds, a.repeats, scenario="paper-2d-dynamic"),
            None,
        ),
        (
            "cf2x, 1 vehicle, crossing-fast + lidar 360 x 3 rays at 10 Hz",
            rtf(1, a.seconds, a.repeats, scenario="crossing-fast", lidar=LIDAR),
            None,
        ),
        (
            "cf2x, 10 vehicles, paper-2d-dynamic",
            rtf(10, a.seconds, a.repeats, scenario="paper-2d-dynamic"),
            None,
        ),
    ]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"median real-time factor, {a.repeats} repeats of {a.seconds:g} s simulated, 240 Hz, "
        f"{os.cpu_count()} CPUs, load average {load:.1f} at the end"
    )
    print("| case | wall-clock RTF | CPU-time RTF | target |")
    print("|---|---:|---:|---:|")
    for name, (x, y), target in rows:
        tgt = f">= {target:g}x" if target else ""
        print(f"| {name} | {x:.1f}x | {y:.1f}x | {tgt} |")


if __name__ == "__main__":
    main()
