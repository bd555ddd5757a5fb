"""Reproduce the paper's multi-robot runs (§IV-A4, Fig. 4) and a 4-robot run with walls.

Each run integrates the joint single integrator ṗ = F(p, t) in R^{km} with the
kinematic runner's RK4 (:func:`flightvf.runner.integrate`) and reports

=====================  =============================================================
metric                 definition
=====================  =============================================================
min_pair_distance      min over steps and pairs of ‖p_i − p_j‖ (m); must stay ≥ ρ
min_wall_distance      min over steps, agents and walls of the signed wall distance (m)
min_B                  min over steps of the joint barrier B = D^h − λ²/2 (m²), ≥ 0
path_error_last10s     mean over the last 10 s and the agents of each agent's distance
                       to its own workspace curve (m)
path_error_last10s_max max of the same (m)
joint_curve_error      mean over the last 10 s of ‖p − c(s*, t)‖ in R^{km} (m)
mean_speed_last10s     mean agent speed over the last 10 s (m/s); ≈ 0 means deadlock
max_dFdt               max over steps of ‖ΔF‖/dt of the joint field (m/s²)
=====================  =============================================================

Usage::

    python -m flightlab.reproduce_multirobot [--duration 30] [--dt 0.01] [--out docs/results]

writes ``multirobot_fig4.png`` (k = 2 and k = 3 on one circle in opposite
directions, like the paper's Fig. 4), ``multirobot_walls.png`` (k = 4 in a
walled box, and the deadlock limitation), ``multirobot_drones.png`` (top view
of two drones in R³) and prints the run table as Markdown.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from flightvf.curves import Circle
from flightvf.multirobot import (
    JointCurve,
    MultiRobotSystem,
    box_walls,
    pairwise_distances,
    wall_distances,
)
from flightvf.params import FieldParams
from flightvf.runner import integrate

__all__ = ["SCENARIOS", "LIMITATIONS", "MultiRobotSetup", "MultiRobotRun", "build", "run", "main"]

# Physical separation between agent centres (robots of 0.2 m diameter touching).
RHO = 0.2
# B_in/B_in0 in configuration-space m²: avoidance starts when a pair is ~0.45 m apart.
PARAMS = FieldParams(v_r=1.0, k_G=2.0, B_in=0.005, B_in0=0.02, k_B=10.0, h=0.2)


@dataclass
class MultiRobotSetup:
    """A multi-robot run: the system, start positions (k, m) and duration (s)."""

    name: str
    system: MultiRobotSystem
    start: np.ndarray
    duration: float
    description: str


def _ring(k: int, radius: float, offset: float = 0.3) -> np.ndarray:
    a = offset + 2.0 * np.pi * np.arange(k) / k
    return radius * np.stack([np.cos(a), np.sin(a)], axis=1)


def _opposite_on_circle(k: int, params: FieldParams, walls=()) -> MultiRobotSystem:
    curve = JointCurve.shared(Circle(1.0), k, directions="opposite")
    return MultiRobotSystem(curve, RHO, params, walls=walls)


def _fig4_k2(params: FieldParams) -> MultiRobotSetup:
    return MultiRobotSetup(
        "fig4-k2",
        _opposite_on_circle(2, params),
        _ring(2, 1.3),
        30.0,
        "k=2 on the unit circle, opposite directions (Fig. 4 left)",
    )


def _fig4_k3(params: FieldParams) -> MultiRobotSetup:
    return MultiRobotSetup(
        "fig4-k3",
        _opposite_on_circle(3, params),
        _ring(3, 1.3),
        30.0,
        "k=3 on the unit circle, directions +,-,+ (Fig. 4 right)",
    )


def _walls_k4(params: FieldParams) -> MultiRobotSetup:
    walls = box_walls((-1.2, -1.2), (1.2, 1.2))
    return MultiRobotSetup(
        "walls-k4",
        _opposite_on_circle(4, params, walls),
        _ring(4, 0.8),
        30.0,
        "k=4 on the unit circle, directions +,-,+,-, box walls |x|,|y| <= 1.2",
    )


# The paper's (21) for every drone: circulation about z only, so avoidance stays horizontal.
M_21 = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]


def _drones_k2_3d(params: FieldParams) -> MultiRobotSetup:
    curve = JointCurve.shared(Circle(1.0, center=(0.0, 0.0, 1.0)), 2, directions="opposite")
    a = 0.3
    start = np.array(
        [[1.3 * np.cos(a), 1.3 * np.sin(a), 0.8], [-1.3 * np.cos(a), -1.3 * np.sin(a), 1.2]]
    )
    return MultiRobotSetup(
        "drones-k2-3d",
        MultiRobotSystem(curve, RHO, params, M=M_21),
        start,
        30.0,
        "k=2 drones in R^3 on a circle at z=1, opposite directions, per-agent M = (21)",
    )


def _deadlock_k4(params: FieldParams) -> MultiRobotSetup:
    walls = box_walls((-1.0, -1.0), (1.0, 1.0))
    curve = JointCurve.shared(Circle(1.2), 4, directions="opposite")
    return MultiRobotSetup(
        "deadlock-k4",
        MultiRobotSystem(curve, RHO, params, walls=walls),
        _ring(4, 0.6),
        30.0,
        "k=4 on a circle of radius 1.2 that leaves the box |x|,|y| <= 1.0 (known limitation)",
    )


SCENARIOS: dict[str, Callable[[FieldParams], MultiRobotSetup]] = {
    "fig4-k2": _fig4_k2,
    "fig4-k3": _fig4_k3,
    "walls-k4": _walls_k4,
    "drones-k2-3d": _drones_k2_3d,
}
# Runs that show a limitation of the method rather than reproduce the paper:
# safe, but not path-following (see docs/results/multirobot.md).
LIMITATIONS: dict[str, Callable[[FieldParams], MultiRobotSetup]] = {"deadlock-k4": _deadlock_k4}


def build(name: str, params: FieldParams | None = None) -> MultiRobotSetup:
    """The setup of a named scenario (see :data:`SCENARIOS` and :data:`LIMITATIONS`).

    ``params`` replaces the gains :data:`PARAMS` (its ``lam`` is ignored: λ = ρ/√2).
    """
    known = {**SCENARIOS, **LIMITATIONS}
    if name not in known:
        raise ValueError(f"unknown multi-robot scenario {name!r}; known: {sorted(known)}")
    return known[name](PARAMS if params is None else params)


@dataclass
class MultiRobotRun:
    """Time series and metrics of one multi-robot run."""

    setup: MultiRobotSetup
    dt: float
    t: np.ndarray  # (T,)
    positions: np.ndarray  # (T, k, m)
    pair_distance: np.ndarray  # (T, k(k−1)/2)
    wall_distance: np.ndarray  # (T, k, W)
    B: np.ndarray  # (T,)
    curve_error: np.ndarray  # (T, k) workspace distance of each agent to its curve
    joint_curve_error: np.ndarray  # (T,)
    F: np.ndarray  # (T, k, m)
    metrics: dict[str, float] = field(default_factory=dict)
    wall_time: float = 0.0


def _curve_image_distance(points: np.ndarray, curve_pts: np.ndarray) -> np.ndarray:
    """min over dense curve samples of ‖x − c‖ for x (T, m) → (T,)."""
    out = np.empty(points.shape[0])
    step = max(1, 4_000_000 // max(1, curve_pts.size))
    for i in range(0, points.shape[0], step):
        diff = points[i : i + step, None, :] - curve_pts[None]
        out[i : i + step] = np.sqrt(np.min(np.einsum("tkm,tkm->tk", diff, diff), axis=1))
    return out


def run(
    setup: MultiRobotSetup, *, dt: float = 0.01, duration: float | None = None
) -> MultiRobotRun:
    """Integrate the joint field of ``setup`` and compute the metrics."""
    system = setup.system
    space = system.space
    duration = setup.duration if duration is None else float(duration)
    system.check_start(setup.start)
    p0 = space.stack(setup.start)
    logs: dict[str, list] = {"B": [], "jce": [], "F": []}
    s_prev: list[float | None] = [None]

    def record(t: float, p: np.ndarray) -> None:
        ft = system.joint_field(p, t, s_prev=s_prev[0], terms=True)
        s_prev[0] = float(ft.s_star)
        logs["B"].append(float(ft.B))
        logs["jce"].append(float(ft.curve_distance))
        logs["F"].append(np.asarray(ft.F))

    record(0.0, p0)
    wall0 = time.perf_counter()
    t, P = integrate(system.rhs, p0, 0.0, duration, dt, callback=lambda tt, p: record(tt, p))
    wall_time = time.perf_counter() - wall0
    pos = space.unstack(P)
    pairs = pairwise_distances(pos)
    walls = wall_distances(pos, system.walls)
    curve = system.curve
    cerr = np.empty((t.size, space.k))
    if curve.static:
        for i in range(space.k):
            cerr[:, i] = _curve_image_distance(pos[:, i], curve.agent_curve_points(i))
    else:
        for j, tj in enumerate(t):
            for i in range(space.k):
                cerr[j, i] = _curve_image_distance(
                    pos[j : j + 1, i], curve.agent_curve_points(i, tj)
                )[0]
    F = space.unstack(np.array(logs["F"]))
    result = MultiRobotRun(
        setup,
        dt,
        t,
        pos,
        pairs,
        walls,
        np.array(logs["B"]),
        cerr,
        np.array(logs["jce"]),
        F,
        wall_time=wall_time,
    )
    result.metrics = _metrics(result)
    return result


def _metrics(r: MultiRobotRun) -> dict[str, float]:
    last = r.t >= r.t[-1] - 10.0
    speeds = np.linalg.norm(r.F, axis=2)
    dF = np.linalg.norm(np.diff(r.F.reshape(r.F.shape[0], -1), axis=0), axis=1) / r.dt
    return {
        "rho": r.setup.system.rho,
        "lam": r.setup.system.lam,
        "min_pair_distance": float(r.pair_distance.min()) if r.pair_distance.size else math.inf,
        "min_wall_distance": float(r.wall_distance.min()) if r.wall_distance.size else math.inf,
        "min_B": float(r.B.min()),
        "path_error_last10s": float(r.curve_error[last].mean()),
        "path_error_last10s_max": float(r.curve_error[last].max()),
        "joint_curve_error": float(r.joint_curve_error[last].mean()),
        "mean_speed_last10s": float(speeds[last].mean()),
        "max_dFdt": float(dF.max()) if dF.size else 0.0,
        "duration": float(r.t[-1]),
        "steps": float(r.t.size - 1),
        "wall_time": r.wall_time,
    }


# ------------------------------------------------------------------------- output
COLORS = ["tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange", "tab:brown"]


def _plot_run(ax_xy, ax_d, r: MultiRobotRun) -> None:
    system = r.setup.system
    for i in range(system.space.k):
        c = system.curve.agent_curve_points(i, r.t[-1])[:, :2]
        ax_xy.plot(*np.vstack([c, c[:1]]).T, color="black", lw=0.8)
    for i in range(system.space.k):
        col = COLORS[i % len(COLORS)]
        xy = r.positions[:, i, :2]  # top view for drones
        ax_xy.plot(*xy.T, color=col, lw=1.0, label=f"agent {i + 1}")
        ax_xy.plot(*xy[0], "o", color=col, ms=4)
        ax_xy.add_patch(_circle(xy[-1], system.rho / 2, col))
    for w in system.walls:
        if w.m == 2:
            _draw_wall(ax_xy, w)
    ax_xy.set_aspect("equal")
    ax_xy.set_xlim(-1.6, 1.6)
    ax_xy.set_ylim(-1.6, 1.6)
    ax_xy.set_title(r.setup.name)
    ax_xy.legend(fontsize=6, loc="upper right")
    for (i, j), d in zip(system.space.pairs, r.pair_distance.T):
        ax_d.plot(r.t, d, lw=0.8, label=f"{i + 1}-{j + 1}")
    ax_d.axhline(system.rho, color="black", ls="--", lw=0.8, label="ρ")
    if r.wall_distance.size:
        ax_d.plot(r.t, r.wall_distance.min(axis=(1, 2)), color="gray", lw=0.8, label="wall")
        ax_d.axhline(system.lam, color="gray", ls=":", lw=0.8, label="λ (walls)")
    ax_d.set_ylim(0.0, 1.0)
    ax_d.set_xlabel("t (s)")
    ax_d.set_ylabel("distance (m)")
    ax_d.legend(fontsize=6, ncol=3, loc="upper right")


def _circle(center, radius, color):
    from matplotlib.patches import Circle as CirclePatch

    return CirclePatch(tuple(center), radius, fill=False, color=color, lw=0.8)


def _draw_wall(ax, w) -> None:
    p = np.asarray(w.point)
    tng = np.array([-w.normal[1], w.normal[0]])
    seg = np.stack([p - 5 * tng, p + 5 * tng])
    ax.plot(*seg.T, color="gray", lw=2.0)


def figure(runs: list[MultiRobotRun], path: pathlib.Path) -> None:
    """Top: trajectories over the curve(s); bottom: pair and wall distances against ρ."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(runs), figsize=(4.2 * len(runs), 7.2), squeeze=False)
    for c, r in enumerate(runs):
        _plot_run(axes[0, c], axes[1, c], r)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def table(runs: list[MultiRobotRun]) -> str:
    """The run table as Markdown."""
    head = (
        "| run | k | ρ (m) | λ = ρ/√2 | min pair dist (m) | min wall dist (m) | min B (m²) "
        "| path error last 10 s mean / max (m) | mean speed last 10 s (m/s) | max ‖dF/dt‖ | "
        "wall time (s) |"
    )
    rows = [head, "|" + "---|" * 11]
    for r in runs:
        m = r.metrics
        wall = "–" if not math.isfinite(m["min_wall_distance"]) else f"{m['min_wall_distance']:.3f}"
        rows.append(
            f"| {r.setup.name} | {r.setup.system.space.k} | {m['rho']:.2f} | {m['lam']:.4f} | "
            f"{m['min_pair_distance']:.3f} | {wall} | {m['min_B']:.2e} | "
            f"{m['path_error_last10s']:.3f} / {m['path_error_last10s_max']:.3f} | "
            f"{m['mean_speed_last10s']:.3f} | {m['max_dFdt']:.2f} | {m['wall_time']:.1f} |"
        )
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=None, help="override every run's duration")
    ap.add_argument("--dt", type=float, default=0.01)
    ap.add_argument("--out", type=pathlib.Path, default=pathlib.Path("docs/results"))
    ap.add_argument("--B-in", type=float, default=PARAMS.B_in, help="B_in (m², config space)")
    ap.add_argument("--B-in0", type=float, default=PARAMS.B_in0, help="B_in0 (m², config space)")
    ap.add_argument("--scenario", action="append", choices=sorted({**SCENARIOS, **LIMITATIONS}))
    args = ap.parse_args(argv)
    names = args.scenario or list(SCENARIOS) + list(LIMITATIONS)
    params = PARAMS.replace(B_in=args.B_in, B_in0=args.B_in0)
    runs = {n: run(build(n, params), dt=args.dt, duration=args.duration) for n in names}
    fig4 = [runs[n] for n in ("fig4-k2", "fig4-k3") if n in runs]
    if fig4:
        figure(fig4, args.out / "multirobot_fig4.png")
    if "walls-k4" in runs or "deadlock-k4" in runs:
        walled = [runs[n] for n in ("walls-k4", "deadlock-k4") if n in runs]
        figure(walled, args.out / "multirobot_walls.png")
    if "drones-k2-3d" in runs:
        figure([runs["drones-k2-3d"]], args.out / "multirobot_drones.png")
    print(table(list(runs.values())))
    bad = [n for n, r in runs.items() if r.metrics["min_pair_distance"] < r.metrics["rho"]]
    if bad:
        print(f"SAFETY VIOLATED in {bad}")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
