"""Fly a scenario's vector field with the simulated quadrotor, in process (no MAVLink).

The commander flies the field through MAVLink; this loop does the same thing
directly, to see what the vehicle's dynamics (inner loop, tilt and acceleration
limits, rotor lag, drag) do to the kinematic result: at ``rate`` Hz it evaluates
F(p, t) at the vehicle's position and sends it as the velocity setpoint. A 2-D
scenario is flown at its altitude (the vertical setpoint holds it). Safety is
measured two ways: the centre's signed distance to the true geometry (the figure
of the kinematic runner) and the distance from the vehicle's collision shape
(``world.safety``).

    .venv/bin/python -m flightlab.fly paper-2d-dynamic --duration 30 --gif run.gif \\
        --plot run.png --kinematic
"""

from __future__ import annotations

import argparse
import math
import pathlib
from dataclasses import dataclass, field

import numpy as np

from flightvf.outer_loop import OuterLoop
from flightvf.safe_field import METHODS
from flightvf.trace import Trace, compute_metrics
from sim.world import World, resolve_scenario

__all__ = [
    "FlightResult",
    "fly_field",
    "fly_world",
    "scenario_loop_config",
    "flight_metrics",
    "overview_camera",
    "main",
]


@dataclass
class FlightResult:
    """Time series at the field rate and summary figures (``metrics``)."""

    t: np.ndarray
    p: np.ndarray  # (K, 3) vehicle position (truth)
    F: np.ndarray  # (K, n) field
    v: np.ndarray  # (K, 3) vehicle velocity (truth)
    center_distance: np.ndarray  # (K,) centre to true geometry (signed)
    curve_distance: np.ndarray  # (K,)
    series: dict = field(default_factory=dict)  # every field term per tick (flightvf.trace)
    metrics: dict = field(default_factory=dict)


def scenario_loop_config(scenario, *, max_speed: float | None = None, **overrides):
    """The outer loop a scenario is flown with: the commander's defaults for a mission
    made of it (max speed 2 v_r, the scenario's altitude), so every runner flies one law."""
    from flightvf.outer_loop import OuterLoopConfig

    v_max = 2.0 * scenario.params.v_r if max_speed is None else float(max_speed)
    return OuterLoopConfig(
        dimension=scenario.dimension,
        max_speed=v_max,
        altitude=float(scenario.altitude),
        **overrides,
    )


def fly_world(
    world: World,
    loop: OuterLoop,
    duration: float,
    *,
    rate: float = 50.0,
    source=None,
    use_estimate: bool = True,
    on_step=None,
) -> FlightResult:
    """Fly ``loop`` (flightvf.outer_loop) with vehicle 0 of ``world`` for ``duration`` s.

    Every ``1/rate`` s (whole physics steps) the loop reads the vehicle's state (its
    estimator's, as the commander does, or the truth), the obstacle samples from
    ``source(t, q)`` (default: the scenario's exact samples; a source with a
    ``position_cov`` (N, n, n) after the call has it added to the margin) and sends its setpoint;
    safety is measured on the true state. ``on_step`` replaces ``world.step(k)`` (e.g.
    to record frames). A failed evaluation holds position, as the commander does.
    """
    sc = world.scenario
    n = sc.dimension
    if source is None:

        def source(t, q):
            return sc.sample_obstacles(t)

    k_steps = max(1, round(1.0 / (rate * world.dt)))
    ticks = int(round(duration / (k_steps * world.dt)))
    v = world.vehicles[0]
    trace = Trace()
    for _ in range(ticks):
        t = world.t
        st = v.estimated_state() if use_estimate else v.true_state
        pts, vel = source(t, np.asarray(st.pos[:n], dtype=float))
        # A tracking source's covariance goes into the margin, as the commander's does.
        out = loop.step(
            t, st.pos, pts, vel, st.vel, position_cov=getattr(source, "position_cov", None)
        )
        ok = out.velocity is not None and v.set_velocity_setpoint(
            out.velocity.tolist(), accel_ff=None if out.accel is None else out.accel.tolist()
        )
        if not ok:
            v.hold()
        truth = v.true_state
        d = float(sc.true_distance(truth.pos[:n], t)) if sc.obstacles else math.inf
        F = out.F if out.F is not None else np.zeros(n)
        trace.append(t, truth.pos, F, d, out.terms)
        trace.add("v", np.asarray(truth.vel, dtype=float))
        trace.add("setpoint", out.velocity if out.velocity is not None else np.zeros(3))
        trace.add("saturated", bool(out.saturated))
        trace.add("margin", float(out.margin))
        trace.add("approach_speed", float(out.approach_speed))
        if on_step is None:
            world.step(k_steps)
        else:
            on_step(k_steps)
    t, P, F, series = trace.arrays()
    res = FlightResult(
        t=t,
        p=P,
        F=F,
        v=series.get("v", np.zeros((0, 3))),
        center_distance=series["true_distance"],
        curve_distance=series["curve_distance"],
        series=series,
    )
    res.metrics = flight_metrics(res, world, n, sc.params.lam)
    return res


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
    loop = OuterLoop(
        sc.curve,
        sc.params,
        scenario_loop_config(sc, accel_feedforward=accel_ff),
        method=method or sc.method,
        reverse=sc.reverse,
    )
    duration = sc.duration if duration is None else float(duration)
    rec = None
    on_step = None
    if recorder_fps:
        from sim.render import Recorder  # noqa: PLC0415

        rec = Recorder(w, fps=recorder_fps, camera=camera or overview_camera(sc))

        def on_step(k: int) -> None:
            for _ in range(k):
                w.step()
                rec.poll()

    res = fly_world(w, loop, duration, rate=rate, use_estimate=use_estimate, on_step=on_step)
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


def flight_metrics(r: FlightResult, w: World, n: int, lam: float) -> dict:
    """The trace's safety figures (flightvf.trace) and the simulator's body-to-body truth."""
    m = compute_metrics(
        r.t, r.p[:, :n], r.F, r.center_distance, r.series["B"], r.curve_distance, lam,
        D_O=r.series["D_O"],
    )  # fmt: skip
    track = np.linalg.norm(r.v[:, :n] - r.F, axis=1) if len(r.t) else np.zeros(0)
    return {
        **m,
        "duration": float(w.t),
        "min_center_distance": m["min_true_distance"],
        "min_body_distance": float(w.safety.min_distance),
        "collisions": int(w.safety.collisions),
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
        if isinstance(val, list):
            continue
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
