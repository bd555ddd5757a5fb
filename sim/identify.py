"""Identify an airframe's closed-loop response to velocity setpoints: the lag distance (L1).

For each step size w (speed-up from hover and braking from w to rest, along x and
along z) the vehicle flies the inner loop of ``sim.control`` in the simulator and
we integrate the position deficit against the single integrator that would follow
the setpoint exactly, e(w) = |∫ (u − v) dt| (4 s after the step; the response has
settled by then). The model d(w) = w·τ_e + w²/(2 a_e) of
``flightvf.vehicle_model`` is then fitted as an *upper envelope*: a_e is the
acceleration the vehicle sustains in the largest steps (the saturated norm of the
velocity loop's demand, measured, times 0.95), and τ_e the smallest lag for which
d(w) >= e(w) at every measured step. The result is stored in the airframe's TOML
file as its ``[response]`` table (``--write``), read back by
``Airframe.response``.

    python -m sim.identify cf2x [--write]
"""

from __future__ import annotations

import argparse
import math
import re
from dataclasses import dataclass

import numpy as np

from sim.airframes import AIRFRAME_DIR, load_airframe
from sim.world import World

__all__ = ["StepResult", "step_response", "identify", "main"]

DT = 1.0 / 240.0
SETTLE = 4.0  # s after the step
ACCEL_SHARE = 0.95  # of the measured sustained acceleration


@dataclass(frozen=True)
class StepResult:
    axis: str  # "x" or "z"
    kind: str  # "speed-up" or "brake"
    w: float  # step size, m/s
    deficit: float  # |∫(u − v) dt|, m
    peak_accel: float  # m/s², largest |dv/dt| (1/240 s differences, 5-sample mean)


def _hover(airframe: str, z: float = 3.0) -> World:
    w = World(airframe=airframe, airborne=True, positions=[(0.0, 0.0, z)], seed=0, ground=False)
    w.run(2.0)
    return w


def step_response(airframe: str, w: float, axis: str = "x", kind: str = "speed-up") -> StepResult:
    """One step of size ``w`` along ``axis``: from hover to w, or from w (settled) to rest."""
    j = {"x": 0, "z": 2}[axis]
    world = _hover(airframe)
    v = world.vehicles[0]
    sp = [0.0, 0.0, 0.0]
    if kind == "brake":
        sp[j] = w
        v.set_velocity_setpoint(sp)
        world.run(SETTLE)
        sp = [0.0, 0.0, 0.0]
        u = 0.0
    elif kind == "speed-up":
        sp[j] = w
        u = w
    else:
        raise ValueError(f"kind: 'speed-up' or 'brake', got {kind!r}")
    v.set_velocity_setpoint(sp)
    vel = []
    for _ in range(round(SETTLE / DT)):
        world.step()
        vel.append(float(v._lin[j]))
    world.close()
    vel = np.asarray(vel)
    deficit = abs(float(np.sum(u - vel) * DT))
    acc = np.abs(np.convolve(np.diff(vel) / DT, np.ones(5) / 5.0, mode="valid"))
    return StepResult(axis, kind, float(w), deficit, float(acc.max()) if acc.size else 0.0)


def _fit(results: list[StepResult]) -> tuple[float, float]:
    """(τ_e, a_e) of one axis: a_e from its largest steps, τ_e the smallest upper bound."""
    w_top = max(r.w for r in results)
    accel = ACCEL_SHARE * min(r.peak_accel for r in results if r.w >= 0.99 * w_top)
    lag = max(0.0, max((r.deficit - r.w * r.w / (2.0 * accel)) / r.w for r in results))
    return math.ceil(lag * 1000.0) / 1000.0, math.floor(accel * 100.0) / 100.0


def identify(airframe: str, steps: int = 6) -> tuple[dict, list[StepResult]]:
    """Fit (τ_e, a_e) per axis over speed-up and braking steps up to the speed limits.

    Horizontal steps go up to ``max_velocity_xy``, vertical ones up to the smaller of
    the climb and descent limits (a 3-D field asks for both directions).
    """
    af = load_airframe(airframe)
    lim = af.limits
    fit: dict = {"speed_max": float(lim.max_velocity_xy), "radius": float(af.collision_radius)}
    results: list[StepResult] = []
    v_z = min(lim.max_velocity_up, lim.max_velocity_down)
    for axis, v_max in (("x", lim.max_velocity_xy), ("z", v_z)):
        axis_results = [
            step_response(airframe, float(w), axis, kind)
            for w in np.linspace(v_max / steps, v_max, steps)
            for kind in ("speed-up", "brake")
        ]
        name = "xy" if axis == "x" else "z"
        fit[f"lag_{name}"], fit[f"accel_{name}"] = _fit(axis_results)
        results += axis_results
    return fit, results


def _write(airframe: str, fit: dict) -> str:
    path = AIRFRAME_DIR / f"{airframe}.toml"
    text = path.read_text()
    table = (
        f"[response]                   # identified: python -m sim.identify {airframe} --write\n"
        "# d(w) = w*lag + w^2/(2*accel) bounds every measured step (flightvf.vehicle_model)\n"
        f"lag_xy = {fit['lag_xy']}  # s, horizontal: effective dead time + lag\n"
        f"accel_xy = {fit['accel_xy']}  # m/s^2, horizontal acceleration of large steps\n"
        f"lag_z = {fit['lag_z']}\n"
        f"accel_z = {fit['accel_z']}\n"
    )
    if "[response]" in text:
        text = re.sub(r"\[response\].*?(?=\n\[|\Z)", table.rstrip("\n"), text, flags=re.S)
    else:
        text = text.rstrip("\n") + "\n\n" + table
    path.write_text(text)
    return str(path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("airframe", help="a shipped airframe name (cf2x, generic_quad)")
    ap.add_argument("--steps", type=int, default=6, help="step sizes per axis")
    ap.add_argument("--write", action="store_true", help="store [response] in the airframe file")
    a = ap.parse_args(argv)
    fit, results = identify(a.airframe, a.steps)
    print(f"{'axis':4s} {'kind':9s} {'w':>5s} {'deficit':>8s} {'model':>7s} {'peak a':>7s}")
    for r in results:
        name = "xy" if r.axis == "x" else "z"
        model = r.w * fit[f"lag_{name}"] + r.w * r.w / (2.0 * fit[f"accel_{name}"])
        print(
            f"{r.axis:4s} {r.kind:9s} {r.w:5.2f} {r.deficit:8.3f} {model:7.3f} {r.peak_accel:7.2f}"
        )
    print(
        f"{a.airframe}: horizontal lag = {fit['lag_xy']} s, accel = {fit['accel_xy']} m/s^2; "
        f"vertical lag = {fit['lag_z']} s, accel = {fit['accel_z']} m/s^2"
    )
    if a.write:
        print("written:", _write(a.airframe, fit))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
