"""Figures in the spirit of the paper's Figs. 1–3 (matplotlib, Agg backend, files only).

* :func:`plot_trajectories` — the baseline beside the safe field: trajectory, the
  obstacle and the curve (at several times when they move), optionally the field
  as arrows (2-D).
* :func:`plot_time_series` — ‖dF/dt‖, B and the true distance over time, both methods.
* :func:`plot_field` — the field of one method at one instant as arrows on a grid.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from flightvf.geometry import Box, Cylinder, Obstacle, Polygon, Sphere, Wall  # noqa: E402
from flightvf.runner import RunResult  # noqa: E402
from flightvf.safe_field import METHODS  # noqa: E402
from flightvf.scenario import Scenario  # noqa: E402

__all__ = ["plot_trajectories", "plot_time_series", "plot_field", "obstacle_outline"]

COLORS = {"safe": "tab:blue", "baseline": "tab:red"}
LABELS = {"safe": "safe field (proposed)", "baseline": "baseline [20]"}


def _box_edges(half: np.ndarray) -> list[np.ndarray]:
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    corners = corners * half
    edges = []
    for i in range(8):
        for j in range(i + 1, 8):
            if np.sum(corners[i] != corners[j]) == 1:
                edges.append(np.stack([corners[i], corners[j]]))
    return edges


def obstacle_outline(ob: Obstacle, t: float) -> list[np.ndarray]:
    """World-frame polylines drawing the obstacle at t (a closed outline in 2-D,
    wireframe edges in 3-D)."""
    shape = ob.shape
    if ob.n == 2:
        if isinstance(shape, Box):
            hx, hy = shape.half
            body = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        elif isinstance(shape, Polygon):
            body = np.asarray(shape.vertices)
        elif isinstance(shape, (Sphere, Cylinder)):
            a = np.linspace(0.0, 2.0 * math.pi, 64, endpoint=False)
            body = shape.radius * np.stack([np.cos(a), np.sin(a)], axis=1)
        elif isinstance(shape, Wall):
            body = shape.surface_points(shape.extent / 2)[[0, -1]]
            return [body @ ob.motion.rotation(t).T + ob.motion.center(t)]
        else:  # pragma: no cover - new shapes fall back to their samples
            body = ob.body_points
        body = np.vstack([body, body[:1]])
        return [body @ ob.motion.rotation(t).T + ob.motion.center(t)]
    if isinstance(shape, Box):
        lines = _box_edges(shape.half)
    elif isinstance(shape, (Sphere, Cylinder)):
        a = np.linspace(0.0, 2.0 * math.pi, 48)
        r = shape.radius
        if isinstance(shape, Sphere):
            lines = [np.stack([r * np.cos(a), r * np.sin(a), 0 * a], 1)]
            lines += [np.stack([r * np.cos(a), 0 * a, r * np.sin(a)], 1)]
            lines += [np.stack([0 * a, r * np.cos(a), r * np.sin(a)], 1)]
        else:
            hz = 0.5 * shape.height
            lines = [np.stack([r * np.cos(a), r * np.sin(a), z + 0 * a], 1) for z in (-hz, hz)]
    else:
        lines = [ob.body_points]
    R, c = ob.motion.rotation(t), ob.motion.center(t)
    return [ln @ R.T + c for ln in lines]


def _snapshot_times(duration: float, moving: bool, k: int = 5) -> np.ndarray:
    return np.linspace(0.0, duration, k) if moving else np.array([0.0])


def _curve_moves(scenario: Scenario) -> bool:
    return not getattr(scenario.curve, "static", False)


def _obstacles_move(scenario: Scenario) -> bool:
    return any(not ob.is_static for ob in scenario.obstacles)


def plot_field(
    scenario: Scenario,
    method: str,
    t: float,
    ax,
    *,
    extent: tuple[float, float, float, float] | None = None,
    grid: int = 25,
) -> None:
    """Arrows of F(p, t) of ``method`` on a grid (2-D scenarios only), grey."""
    if scenario.dimension != 2:
        raise ValueError("plot_field draws 2-D scenarios only")
    if extent is None:
        extent = (*ax.get_xlim(), *ax.get_ylim())
    x0, x1, y0, y1 = extent
    X, Y = np.meshgrid(np.linspace(x0, x1, grid), np.linspace(y0, y1, grid))
    P = np.stack([X.ravel(), Y.ravel()], axis=1)
    pts, vel = scenario.sample_obstacles(t)
    F = METHODS[method](P, t, scenario.curve, pts, vel, scenario.params, reverse=scenario.reverse)
    outside = scenario.true_distance(P, t) > 0.0
    ax.quiver(
        P[outside, 0], P[outside, 1], F[outside, 0], F[outside, 1],
        color="0.6", angles="xy", scale=grid * 1.6, width=0.0025, zorder=0,
    )  # fmt: skip


def _limits(scenario: Scenario, results: Mapping[str, RunResult], pad: float = 0.3):
    """Common axis limits: every trajectory, the curve at its snapshot times, the obstacles."""
    T = max(r.t[-1] for r in results.values())
    pts = [r.p for r in results.values()]
    for tc in _snapshot_times(T, _curve_moves(scenario)):
        pts.append(scenario.curve.sample(128, tc)[1])
    for to in _snapshot_times(T, _obstacles_move(scenario)):
        for ob in scenario.obstacles:
            if not isinstance(ob.shape, Wall):
                pts.extend(obstacle_outline(ob, to))
    allp = np.concatenate(pts)
    return allp.min(axis=0) - pad, allp.max(axis=0) + pad


def _draw_scene_2d(ax, scenario: Scenario, res: RunResult, field_method: str | None, lims) -> None:
    T = res.t[-1]
    curve_times = _snapshot_times(T, _curve_moves(scenario))
    obst_times = _snapshot_times(T, _obstacles_move(scenario))
    p = res.p
    lo, hi = lims
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    if field_method is not None:
        plot_field(scenario, field_method, 0.0, ax)
    for i, tc in enumerate(curve_times):
        _, c = scenario.curve.sample(256, tc)
        c = np.vstack([c, c[:1]])
        alpha = 1.0 if len(curve_times) == 1 else 0.25 + 0.75 * i / (len(curve_times) - 1)
        ax.plot(c[:, 0], c[:, 1], "k--", lw=1.0, alpha=alpha, label="curve" if i == 0 else None)
    for i, to in enumerate(obst_times):
        alpha = 1.0 if len(obst_times) == 1 else 0.2 + 0.8 * i / (len(obst_times) - 1)
        for ob in scenario.obstacles:
            for ln in obstacle_outline(ob, to):
                ax.fill(ln[:, 0], ln[:, 1], color="tab:gray", alpha=0.35 * alpha, lw=0)
                ax.plot(ln[:, 0], ln[:, 1], color="k", lw=0.8, alpha=alpha)
    ax.plot(p[:, 0], p[:, 1], color=COLORS.get(res.method, "tab:green"), lw=1.4, label="robot")
    ax.plot(*p[0], "o", color="k", ms=4)
    k = int(np.argmin(res.true_distance))
    ax.plot(*p[k], "x", color="m", ms=7, label=f"min dist {res.true_distance[k]:.3f} m")
    if len(obst_times) > 1:  # where the moving obstacle was at that moment
        for ob in scenario.obstacles:
            for ln in obstacle_outline(ob, res.t[k]):
                ax.plot(ln[:, 0], ln[:, 1], color="m", lw=1.0, ls="--")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def _draw_scene_3d(ax, scenario: Scenario, res: RunResult, lims) -> None:
    T = res.t[-1]
    for i, tc in enumerate(_snapshot_times(T, _curve_moves(scenario), 3)):
        _, c = scenario.curve.sample(256, tc)
        c = np.vstack([c, c[:1]])
        ax.plot(c[:, 0], c[:, 1], c[:, 2], "k--", lw=0.8, alpha=0.3 + 0.35 * i)
    for i, to in enumerate(_snapshot_times(T, _obstacles_move(scenario), 4)):
        for ob in scenario.obstacles:
            for ln in obstacle_outline(ob, to):
                ax.plot(ln[:, 0], ln[:, 1], ln[:, 2], color="0.3", lw=0.7, alpha=0.3 + 0.2 * i)
    p = res.p
    ax.plot(p[:, 0], p[:, 1], p[:, 2], color=COLORS.get(res.method, "tab:green"), lw=1.2)
    k = int(np.argmin(res.true_distance))
    ax.scatter(*p[k], color="m", marker="x", s=30)
    for ob in scenario.obstacles:
        for ln in obstacle_outline(ob, res.t[k]):
            ax.plot(ln[:, 0], ln[:, 1], ln[:, 2], color="m", lw=0.9, ls="--")
    lo, hi = lims
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(tuple(hi - lo))
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")


def plot_trajectories(
    scenario: Scenario,
    results: Mapping[str, RunResult],
    path: str | Path,
    *,
    field_arrows: bool = True,
    dpi: int = 110,
) -> Path:
    """Trajectories of each method side by side (baseline left, safe right as in the paper)."""
    order = [m for m in ("baseline", "safe") if m in results] + [
        m for m in results if m not in ("baseline", "safe")
    ]
    three = scenario.dimension == 3
    lims = _limits(scenario, results)
    fig = plt.figure(figsize=(5.2 * len(order), 4.8))
    for i, m in enumerate(order):
        res = results[m]
        if three:
            ax = fig.add_subplot(1, len(order), i + 1, projection="3d")
            _draw_scene_3d(ax, scenario, res, lims)
        else:
            ax = fig.add_subplot(1, len(order), i + 1)
            static = not _curve_moves(scenario) and not _obstacles_move(scenario)
            _draw_scene_2d(ax, scenario, res, m if field_arrows and static else None, lims)
            ax.legend(loc="upper right", fontsize=7)
        mt = res.metrics
        ax.set_title(
            f"{LABELS.get(m, m)}\nmin true dist {mt['min_true_distance']:.3f} m "
            f"(λ = {res.lam:g}), max ‖dF/dt‖ {mt['max_dFdt']:.1f}",
            fontsize=9,
        )
    fig.suptitle(scenario.name, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def plot_time_series(
    scenario_name: str, results: Mapping[str, RunResult], path: str | Path, *, dpi: int = 110
) -> Path:
    """‖dF/dt‖ (log), B and the true distance over time, every method overlaid."""
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 6.4), sharex=True)
    lam = None
    for m, res in results.items():
        color = COLORS.get(m, None)
        label = LABELS.get(m, m)
        axes[0].semilogy(res.t[1:], np.maximum(res.dFdt, 1e-6), color=color, lw=0.8, label=label)
        axes[1].plot(res.t, res.B, color=color, lw=0.9, label=label)
        axes[2].plot(res.t, res.true_distance, color=color, lw=0.9, label=label)
        lam = res.lam
    axes[0].set_ylabel("‖dF/dt‖ [m/s²]")
    axes[1].axhline(0.0, color="k", lw=0.7, ls=":")
    axes[1].set_ylabel("B = D^h − λ²/2 [m²]")
    finite = np.concatenate([r.B[np.isfinite(r.B)] for r in results.values()] or [np.zeros(1)])
    if finite.size:
        axes[1].set_ylim(min(-0.01, finite.min() * 1.1), min(finite.max(), 0.6))
    if lam is not None:
        axes[2].axhline(lam, color="k", lw=0.7, ls=":", label=f"λ = {lam:g} m")
    axes[2].axhline(0.0, color="k", lw=0.5)
    d_all = np.concatenate([r.true_distance for r in results.values()])
    axes[2].set_ylim(min(-0.02, d_all.min() - 0.02), min(d_all.max() + 0.05, 1.5))
    axes[2].set_ylabel("true distance [m]")
    axes[2].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper right")
    axes[2].legend(fontsize=7, loc="upper right")
    fig.suptitle(scenario_name, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
