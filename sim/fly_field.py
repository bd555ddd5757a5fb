"""Fly a scenario's vector field with the simulated quadrotor, in process (no MAVLink).

The commander flies the field through MAVLink; this loop does the same thing
directly, to see what the vehicle's dynamics (inner loop, tilt and acceleration
limits, rotor lag, drag) do to the kinematic result: at ``rate`` Hz it evaluates
F(p, t) at the vehicle's position and sends it as the velocity setpoint. A 2-D
scenario is flown at its altitude (the vertical setpoint holds it). Safety is
measured two ways: the centre's signed distance to the true geometry (the figure
of the kinematic runner) and the distance from the vehicle's collision shape
(``world.safety``).

    .venv/bin/python -m sim.fly_field paper-2d-dynamic --duration 30 --gif run.gif \\
        --plot run.png --kinematic
"""

from __future__ import annotations

import argparse
import math
import pathlib
from dataclasses import dataclass, field

import numpy as np

from flightvf.safe_field import METHODS
from sim.world import World, resolve_scenario

__all__ = ["FlightResult", "fly_field", "overview_camera", "main"]

_KZ = 1.5  # 1/s, altitude hold gain for 2-D scenarios


@dataclass
class FlightResult:
    """Time series at the field rate and summary figures (``metrics``)."""

    t: np.ndarray
    p: np.ndarray  # (K, 3) vehicle position
    F: np.ndarray  # (K, n) field
    v: np.ndarray  # (K, 3) vehicle velocity
    center_distance: np.ndarray  # (K,) centre to true geometry (signed)
    curve_distance: np.ndarray  # (K,)
    metrics: dict = field(default_factory=dict)


def fly_field(
    scenario,
    method: str | None = None,
    duration: float | None = None,
    rate: float = 50.0,
    airframe: str = "cf2x",
    seed: int = 0,
    use_estimate: bool = False,
    accel_ff: bool = True,
    recorder_fps: float | None = None,
    camera=None,
    **world_kw,
) -> tuple[FlightResult, World, object]:
    """Fly the field; returns (result, world, recorder or None). The world stays open."""
    scenario = resolve_scenario(scenario)
    if scenario is None:
        raise ValueError("fly_field: a scenario is needed")
    w = World(
        scenario,
        airframe=airframe,
        seed=seed,
        positions=[_start(scenario)],
        airborne=True,
        ground=_needs_ground(scenario),
        **world_kw,
    )
    sc = w.scenario
    method = method or sc.method
    if method not in METHODS:
        raise ValueError(f"method: one of {sorted(METHODS)}, got {method!r}")
    field_fn = METHODS[method]
    duration = sc.duration if duration is None else float(duration)
    n = sc.dimension
    k_steps = max(1, round(1.0 / (rate * w.dt)))
    ticks = int(duration / (k_steps * w.dt))
    v = w.vehicles[0]
    rec = None
    if recorder_fps:
        from sim.render import Recorder  # noqa: PLC0415

        rec = Recorder(w, fps=recorder_fps, camera=camera or overview_camera(sc))
    s_prev = None
    F_prev = None
    rate_eff = 1.0 / (k_steps * w.dt)
    out = {k: [] for k in ("t", "p", "F", "v", "cd", "dc")}
    for _ in range(ticks):
        t = w.t
        st = v.estimated_state() if use_estimate else v.true_state
        p = st.pos
        q = p[:n]
        pts, vel = sc.sample_obstacles(t)
        ft = field_fn(
            q, t, sc.curve, pts, vel, sc.params, reverse=sc.reverse, s_prev=s_prev, terms=True
        )
        s_prev = ft.s_star
        F = np.asarray(ft.F, dtype=float)
        if n == 2:
            sp = [F[0], F[1], _KZ * (sc.altitude - p[2])]
        else:
            sp = F.tolist()
        ff = None
        if accel_ff and F_prev is not None:
            # dF/dt along the flight by a backward difference: the velocity loop then
            # need not lag a turning setpoint (PX4 offboard takes the same feed-forward).
            a = (F - F_prev) * rate_eff
            ff = [a[0], a[1], 0.0] if n == 2 else a.tolist()
        F_prev = F
        if not v.set_velocity_setpoint(sp, accel_ff=ff):
            v.hold()
        truth = v.true_state
        out["t"].append(t)
        out["p"].append(truth.pos)
        out["v"].append(truth.vel)
        out["F"].append(F)
        out["cd"].append(float(ft.curve_distance))
        out["dc"].append(float(sc.true_distance(truth.pos[:n], t)) if sc.obstacles else math.inf)
        if rec is None:
            w.step(k_steps)
        else:
            for _ in range(k_steps):
                w.step()
                rec.poll()
    res = FlightResult(
        t=np.array(out["t"]),
        p=np.array(out["p"]),
        F=np.array(out["F"]),
        v=np.array(out["v"]),
        center_distance=np.array(out["dc"]),
        curve_distance=np.array(out["cd"]),
    )
    res.metrics = _metrics(res, w, n)
    return res, w, rec


def overview_camera(sc, width: int = 480, height: int = 360):
    """A camera looking down at the whole curve (over the scenario's duration)."""
    from sim.render import Camera  # noqa: PLC0415

    s = np.linspace(0.0, 2.0 * math.pi, 64)
    ts = np.linspace(0.0, float(sc.duration), 9)  # a moving curve: where it goes over the run
    C = np.concatenate([np.asarray(sc.curve.value(s, t), dtype=float) for t in ts])
    lo, hi = C.min(axis=0), C.max(axis=0)
    mid = 0.5 * (lo + hi)
    z = float(sc.altitude) if sc.dimension == 2 else float(mid[2])
    extent = float(np.max(hi[:2] - lo[:2]))
    return Camera(
        target=(float(mid[0]), float(mid[1]), 0.5 * z),
        distance=max(2.0, 1.2 * extent),
        yaw=0.0,
        pitch=-85.0 if sc.dimension == 2 else -50.0,
        width=width,
        height=height,
    )


def _start(sc) -> tuple[float, float, float]:
    s = [float(x) for x in sc.start]
    return (s[0], s[1], float(sc.altitude)) if sc.dimension == 2 else (s[0], s[1], s[2])


def _needs_ground(sc) -> bool:
    # The paper's 3-D scenario starts below z = 0: fly it without a ground plane.
    return not (sc.dimension == 3 and float(sc.start[2]) < 0.2)


def _metrics(r: FlightResult, w: World, n: int) -> dict:
    last = r.t >= r.t[-1] - 10.0 if len(r.t) else np.zeros(0, bool)
    track = np.linalg.norm(r.v[:, :n] - r.F, axis=1) if len(r.t) else np.zeros(0)
    return {
        "duration": float(w.t),
        "min_center_distance": float(np.min(r.center_distance)) if len(r.t) else math.inf,
        "min_body_distance": float(w.safety.min_distance),
        "collisions": int(w.safety.collisions),
        "path_error_last10s": float(np.mean(r.curve_distance[last])) if last.any() else math.nan,
        "velocity_tracking_rms": float(np.sqrt(np.mean(track**2))) if len(track) else math.nan,
        "velocity_tracking_max": float(np.max(track)) if len(track) else math.nan,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Fly a scenario's field with the simulated vehicle")
    ap.add_argument("scenario", help="builtin name or path to a scenario .toml")
    ap.add_argument("--method", choices=sorted(METHODS), default=None)
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--rate", type=float, default=50.0, help="field rate (Hz)")
    ap.add_argument("--airframe", default="cf2x")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--estimate", action="store_true", help="evaluate F at the noisy estimate")
    ap.add_argument("--gif", type=pathlib.Path, help="write an animation (.gif or .mp4)")
    ap.add_argument("--fps", type=float, default=10.0)
    ap.add_argument("--plot", type=pathlib.Path, help="write a trajectory plot (.png)")
    ap.add_argument(
        "--kinematic", action="store_true", help="overlay the kinematic runner's path on the plot"
    )
    a = ap.parse_args(argv)
    res, w, rec = fly_field(
        a.scenario,
        method=a.method,
        duration=a.duration,
        rate=a.rate,
        airframe=a.airframe,
        seed=a.seed,
        use_estimate=a.estimate,
        recorder_fps=a.fps if a.gif else None,
    )
    for k, val in res.metrics.items():
        print(f"{k}: {val:.4g}" if isinstance(val, float) else f"{k}: {val}")
    if rec is not None:
        print("animation:", rec.save(a.gif))
    if a.plot:
        from sim.render import plot_trajectory  # noqa: PLC0415

        sc = w.scenario
        P, labels = res.p[:, None, :], [f"simulated {a.airframe}"]
        if a.kinematic:
            from flightvf.runner import run_kinematic  # noqa: PLC0415

            kin = run_kinematic(sc, method=a.method or sc.method, dt=0.005, duration=w.t)
            tk, Pk = np.asarray(kin.t), np.asarray(kin.p)
            cols = [np.interp(res.t, tk, Pk[:, j]) for j in range(Pk.shape[1])]
            if sc.dimension == 2:
                cols.append(np.full(len(res.t), float(sc.altitude)))
            P = np.stack([res.p, np.column_stack(cols)], axis=1)
            labels.append("kinematic (RK4)")
        title = f"{sc.name}, {a.method or sc.method} field, {w.t:g} s"
        path = plot_trajectory({"t": res.t, "p": P}, a.plot, sc, title=title, labels=labels)
        print("plot:", path)
    w.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
