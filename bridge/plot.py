"""``flightvf-commander plot RUN_DIR``: a run directory's ticks.csv -> PNGs.

Writes into the run directory (or ``--out``):

    trajectory.png   top view (x, y) and, for 3-D runs, a 3-D view, per vehicle
    margin.png       barrier B and smooth distance D^h over time, hold intervals shaded
    field.png        ||F|| and Theta over time
    path_error.png   distance to the curve over time
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np


def read_ticks(path: Path) -> dict[int, dict[str, np.ndarray]]:
    """ticks.csv -> {vehicle: {column: array}} (numbers as floats, text columns as str arrays)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out: dict[int, dict[str, list]] = {}
    for r in rows:
        v = int(float(r["vehicle"]))
        d = out.setdefault(v, {})
        for k, val in r.items():
            d.setdefault(k, []).append(val)
    res: dict[int, dict[str, np.ndarray]] = {}
    for v, d in out.items():
        res[v] = {}
        for k, vals in d.items():
            if k in ("mode", "reason"):
                res[v][k] = np.array(vals, dtype=object)
            else:
                res[v][k] = np.array([float(x) if x != "" else np.nan for x in vals])
    return res


def _mission_of(run_dir: Path):
    """The run's mission (from summary.json), or None if it cannot be loaded."""
    import json

    try:
        summary = json.loads((run_dir / "summary.json").read_text())
        from bridge.mission import load_mission

        return load_mission(summary["mission_file"])
    except (OSError, ValueError, KeyError):
        return None


def _reference(mission, t: float):
    """The curve c(s, t) (one vehicle's) and the scenario's obstacle samples at t, or None."""
    if mission is None:
        return None, None
    s = np.linspace(0.0, 2.0 * np.pi, 400)
    try:
        curve = mission.curve.value(s, t)
        pts = mission.scenario.sample_obstacles(t)[0]
    except (ValueError, FloatingPointError):
        return None, None
    return np.asarray(curve), np.asarray(pts)


def _shade_holds(ax, t: np.ndarray, mode: np.ndarray) -> None:
    hold = mode == "hold"
    if not hold.any():
        return
    edges = np.flatnonzero(np.diff(np.r_[0, hold.astype(int), 0]))
    for a, b in zip(edges[::2], edges[1::2]):
        ax.axvspan(t[a], t[min(b, len(t)) - 1], color="orange", alpha=0.25, lw=0)


def plot_run(run_dir: Path, out_dir: Path | None = None) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    out_dir = Path(out_dir) if out_dir is not None else run_dir
    out_dir.mkdir(parents=True, exist_ok=True)
    data = read_ticks(run_dir / "ticks.csv")
    if not data:
        raise ValueError(f"{run_dir / 'ticks.csv'} has no ticks")
    written: list[Path] = []
    mission = _mission_of(run_dir)
    t_end = max(float(np.nanmax(d["t"])) for d in data.values())
    zs = np.concatenate([d["pz"] for d in data.values()])
    if mission is not None:
        three_d = mission.dimension == 3
    else:
        three_d = bool(np.nanmax(zs) - np.nanmin(zs) > 0.2)
    colors = {v: f"C{i}" for i, v in enumerate(sorted(data))}

    fig = plt.figure(figsize=(11, 5) if three_d else (6, 5))
    ax = fig.add_subplot(1, 2 if three_d else 1, 1)
    curve_pts, obst_pts = _reference(mission, t_end)
    if curve_pts is not None:
        ax.plot(curve_pts[:, 0], curve_pts[:, 1], "k--", lw=0.8, label=f"curve at t={t_end:.1f} s")
    if obst_pts is not None and len(obst_pts):
        ax.plot(obst_pts[:, 0], obst_pts[:, 1], ".", color="0.5", ms=1, label="obstacles (end)")
    for v, d in data.items():
        ax.plot(d["px"], d["py"], lw=1, color=colors[v], label=f"vehicle {v}")
        ax.plot(d["px"][:1], d["py"][:1], "o", ms=4, color=colors[v])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("trajectory (top view)")
    ax.legend(fontsize=8)
    if three_d:
        ax3 = fig.add_subplot(1, 2, 2, projection="3d")
        if curve_pts is not None and curve_pts.shape[1] == 3:
            ax3.plot(curve_pts[:, 0], curve_pts[:, 1], curve_pts[:, 2], "k--", lw=0.8)
        if obst_pts is not None and len(obst_pts) and obst_pts.shape[1] == 3:
            ax3.scatter(obst_pts[:, 0], obst_pts[:, 1], obst_pts[:, 2], s=1, color="0.5")
        for v, d in data.items():
            ax3.plot(d["px"], d["py"], d["pz"], lw=1, color=colors[v], label=f"vehicle {v}")
        ax3.set_xlabel("x")
        ax3.set_ylabel("y")
        ax3.set_zlabel("z")
        ax3.set_title("trajectory (3-D)")
    fig.tight_layout()
    written.append(out_dir / "trajectory.png")
    fig.savefig(written[-1], dpi=120)
    plt.close(fig)

    fig, axs = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for v, d in data.items():
        axs[0].plot(d["t"], d["B"], lw=1, label=f"B, vehicle {v}")
        axs[1].plot(d["t"], d["D_h"], lw=1, label=f"D^h, vehicle {v}")
        _shade_holds(axs[0], d["t"], d["mode"])
    axs[0].axhline(0.0, color="k", lw=0.8)
    axs[0].set_ylabel("B [m²]")
    axs[1].set_ylabel("D^h [m²]")
    axs[1].set_xlabel("vehicle time [s]")
    axs[0].set_title("safety margin (holds shaded)")
    for a in axs:
        a.legend(fontsize=8)
    fig.tight_layout()
    written.append(out_dir / "margin.png")
    fig.savefig(written[-1], dpi=120)
    plt.close(fig)

    fig, axs = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for v, d in data.items():
        F = np.sqrt(d["Fx"] ** 2 + d["Fy"] ** 2 + d["Fz"] ** 2)
        axs[0].plot(d["t"], F, lw=1, label=f"vehicle {v}")
        axs[1].plot(d["t"], d["Theta"], lw=1, label=f"vehicle {v}")
    axs[0].set_ylabel("‖F‖ [m/s]")
    axs[1].set_ylabel("Θ")
    axs[1].set_xlabel("vehicle time [s]")
    axs[0].legend(fontsize=8)
    fig.tight_layout()
    written.append(out_dir / "field.png")
    fig.savefig(written[-1], dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 3.5))
    for v, d in data.items():
        ax.plot(d["t"], d["curve_distance"], lw=1, label=f"vehicle {v}")
    ax.set_ylabel("distance to curve [m]")
    ax.set_xlabel("vehicle time [s]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    written.append(out_dir / "path_error.png")
    fig.savefig(written[-1], dpi=120)
    plt.close(fig)
    return written


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="flightvf-commander plot", description=__doc__.splitlines()[0]
    )
    ap.add_argument("run_dir")
    ap.add_argument("--out", default=None, help="where to write the PNGs (default: the run dir)")
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    run = Path(args.run_dir)
    if not (run / "ticks.csv").is_file():
        print(f"plot: {run} has no ticks.csv (is it a commander run directory?)", file=sys.stderr)
        return 2
    try:
        for p in plot_run(run, args.out):
            print(p)
    except ValueError as exc:
        print(f"plot: {exc}", file=sys.stderr)
        return 2
    return 0
