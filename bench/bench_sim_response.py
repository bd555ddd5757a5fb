"""Inner-loop figures of the simulated vehicles, in simulated time (deterministic, so
independent of machine load): hover error, 1 m/s velocity step, heading step, takeoff
and landing.

    .venv/bin/python bench/bench_sim_response.py
"""

from __future__ import annotations

import math

import numpy as np

from sim.world import World

DT = 1.0 / 240.0


def _hover(af: str) -> World:
    w = World(airframe=af, airborne=True, positions=[(0.0, 0.0, 1.0)], seed=0)
    w.run(2.0)
    return w


def hover_error(af: str) -> tuple[float, float]:
    w = _hover(af)
    v = w.vehicles[0]
    z, xy = [], []
    for _ in range(round(10.0 / DT)):
        w.step()
        z.append(abs(v._pos[2] - 1.0))
        xy.append(math.hypot(v._pos[0], v._pos[1]))
    return max(z), max(xy)


def velocity_step(af: str, speed: float = 1.0) -> dict:
    w = _hover(af)
    v = w.vehicles[0]
    v.set_velocity_setpoint([speed, 0.0, 0.0])
    vx, z = [], []
    for _ in range(round(5.0 / DT)):
        w.step()
        vx.append(v._lin[0])
        z.append(v._pos[2])
    vx = np.array(vx)
    t = (np.arange(len(vx)) + 1) * DT
    t90 = float(t[np.argmax(vx >= 0.9 * speed)])
    outside = np.flatnonzero(np.abs(vx - speed) > 0.05 * speed)
    settle = float(t[outside[-1] + 1]) if len(outside) and outside[-1] + 1 < len(t) else 0.0
    return {
        "t90": t90,
        "overshoot_pct": 100.0 * (vx.max() - speed) / speed,
        "settle5": settle,
        "z_dev": float(np.max(np.abs(np.array(z) - 1.0))),
    }


def heading_step(af: str, step: float = math.pi / 2) -> float:
    w = _hover(af)
    v = w.vehicles[0]
    v.set_position_setpoint([0.0, 0.0, 1.0], yaw=step)
    for k in range(round(5.0 / DT)):
        w.step()
        if abs(math.remainder(v.true_state.yaw - step, 2 * math.pi)) < 0.1 * step:
            return (k + 1) * DT
    return math.inf


def takeoff_land(af: str, alt: float = 1.0) -> tuple[float, float]:
    w = World(airframe=af)
    v = w.vehicles[0]
    v.takeoff(alt)
    k = 0
    while v.mode == "takeoff" and k < 20 * 240:
        w.step()
        k += 1
    t_up = k * DT
    w.run(2.0)
    v.land()
    k = 0
    while v.armed and k < 30 * 240:
        w.step()
        k += 1
    return t_up, k * DT


def main() -> None:
    print(
        "| airframe | hover max abs(z err), 10 s | hover max xy drift | 1 m/s step: t90 | "
        "overshoot | settle to 5 % | altitude deviation | 90 deg heading step (90 %) | "
        "takeoff to 1 m | land from 1 m to disarm |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for af in ("cf2x", "generic_quad"):
        ez, exy = hover_error(af)
        s = velocity_step(af)
        th = heading_step(af)
        tu, td = takeoff_land(af)
        print(
            f"| {af} | {ez * 1000:.2f} mm | {exy * 1000:.2f} mm | {s['t90']:.2f} s | "
            f"{s['overshoot_pct']:.1f} % | {s['settle5']:.2f} s | {s['z_dev'] * 1000:.1f} mm | "
            f"{th:.2f} s | {tu:.2f} s | {td:.2f} s |"
        )


if __name__ == "__main__":
    main()
