"""Closed-loop kinematic experiments: what the ∂D^h/∂t feed-forward needs from estimation.

Each scenario is flown by the kinematic runner (ṗ = F(p, t), RK4) with the safe
field fed by one obstacle source:

- ``exact``: the true surface samples and their true velocities;
- ``tracked-points``: every surface sample measured as a noisy position
  (σ, ``rate`` Hz, optional latency; stable ids, so association is given),
  tracked by ``ObstacleTracker`` (batched CV point tracks); the field sees the
  tracker's extrapolated points and velocities;
- ``tracked-pose``: the obstacle's pose measured (motion capture: position σ,
  orientation σ_θ), tracked as a rigid body; the field sees its surface
  samples with v + ω × r;
- ``tracked-points-degraded``: points at 50 Hz, σ = 2 cm, 20 ms latency;
- ``tracked-points-faults``: as ``tracked-points`` with a faulty sensor: each
  point measurement lost with probability 10 %, 2 % replaced by outliers
  (offsets ~ N(0, (0.2 m)²) per axis), one NaN row per frame, and a total
  blackout of 0.3 s every 10 s (from t = 2 s), so tracks coast;
- ``no-ff``: the true samples with ȯ = 0 (no feed-forward).

The tracker's q is tuned with ``estimation.tune_q`` for the largest
acceleration of the obstacle's points (pose: of its centre, floored at
0.1 m/s², and 0.1 rad/s² for the rotation): a designer knows the obstacle
class, not its trajectory. The sensors run for 1 s before the flight starts so
tracks are converged at t = 0.

Reported per run: the minimum distance to the true geometry, min B as the field
saw it (on its points), min B on the true samples, time with true distance
below λ, and the RMS error of the point velocities and of ∂D^h/∂t the field used.

Run: ``python -m flightlab.reproduce_tracking [--duration 60] [--out docs/results/...]``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence

import numpy as np

from flightvf.estimation import ObstacleTracker, TrackerConfig, tune_q
from flightvf.estimation import rotations as so
from flightvf.runner import run_kinematic
from flightvf.scenario import Scenario, builtin
from flightvf.smooth_distance import smooth_distance

SCENARIOS = ("paper-2d-dynamic", "paper-3d-dynamic", "crossing-fast")
MODES = (
    "exact",
    "tracked-points",
    "tracked-pose",
    "tracked-points-degraded",
    "tracked-points-faults",
    "no-ff",
)


def max_point_acceleration(scenario: Scenario, duration: float, step: float = 0.02) -> float:
    """Largest |ö_i| over the surface samples, by central differences of ȯ_i."""
    ts = np.arange(0.0, duration + step, step)
    V = np.array([scenario.sample_obstacles(t)[1] for t in ts])
    A = (V[2:] - V[:-2]) / (2 * step)
    return float(np.max(np.linalg.norm(A, axis=-1)))


def max_center_acceleration(scenario: Scenario, duration: float, step: float = 0.02) -> float:
    ts = np.arange(0.0, duration + step, step)
    best = 0.0
    for ob in scenario.obstacles:
        V = np.array([ob.motion.center_velocity(t) for t in ts])
        A = (V[2:] - V[:-2]) / (2 * step)
        best = max(best, float(np.max(np.linalg.norm(A, axis=-1))))
    return best


class TrackedSource:
    """``obstacle_source(t, p)`` backed by an ObstacleTracker fed with simulated sensors.

    Measurements are taken at t_k = k / rate (from t = −warmup) and become
    available at t_k + latency; a call at t ingests everything available and
    returns the tracker's estimate extrapolated to t.
    """

    def __init__(
        self,
        scenario: Scenario,
        mode: str = "points",
        rate: float = 100.0,
        sigma: float = 0.005,
        sigma_theta: float = 0.01,
        latency: float = 0.0,
        seed: int = 0,
        warmup: float = 1.0,
        duration: float | None = None,
        faults: bool = False,
    ) -> None:
        if mode not in ("points", "pose"):
            raise ValueError(f"mode must be 'points' or 'pose', got {mode!r}")
        self.scenario, self.mode = scenario, mode
        self.rate, self.sigma, self.sigma_theta, self.latency = rate, sigma, sigma_theta, latency
        self.rng = np.random.default_rng(seed)
        self.faults = faults
        n = scenario.dimension
        dt = 1.0 / rate
        horizon = scenario.duration if duration is None else duration
        if mode == "points":
            a = max(max_point_acceleration(scenario, horizon), 0.1)
            self.q = tune_q(dt, sigma, a)
            cfg = TrackerConfig(dimension=n, q=self.q, sigma=sigma, max_silence=0.5)
            self.ids = list(range(len(scenario.sample_obstacles(0.0)[0])))
        else:
            a = max(max_center_acceleration(scenario, horizon), 0.1)
            self.q = tune_q(dt, sigma, a)
            self.q_omega = tune_q(dt, sigma_theta, 0.1)
            bodies = {ob.id: ob.body_points for ob in scenario.obstacles}
            cfg = TrackerConfig(
                dimension=n,
                q=self.q,
                sigma=sigma,
                q_omega=self.q_omega,
                sigma_theta=sigma_theta,
                bodies=bodies,
                max_silence=0.5,
            )
            # estimate rows are (body id, j) in obstacle order = sample_obstacles order
        self.tracker = ObstacleTracker(cfg)
        self.k = -int(round(warmup * rate))
        self._cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self.vel_sq_err: list[float] = []
        self._ingest(0.0)

    def _measure(self, tk: float) -> None:
        sc, n = self.scenario, self.scenario.dimension
        if self.mode == "points":
            pts, _ = sc.sample_obstacles(tk)
            z = pts + self.sigma * self.rng.standard_normal(pts.shape)
            if not self.faults:
                self.tracker.update_points(tk, self.ids, z)
                return
            if tk >= 2.0 and (tk - 2.0) % 10.0 < 0.3:
                return  # blackout: nothing arrives, tracks coast
            rng, N = self.rng, len(z)
            out = rng.random(N) < 0.02
            z[out] += 0.2 * rng.standard_normal((int(out.sum()), n))
            z[rng.integers(N)] = np.nan
            seen = np.flatnonzero(rng.random(N) > 0.1)
            self.tracker.update_points(tk, [self.ids[i] for i in seen], z[seen])
            return
        for ob in sc.obstacles:
            c = ob.motion.center(tk) + self.sigma * self.rng.standard_normal(n)
            if n == 2:
                q = so.yaw_to_quat(
                    ob.motion.yaw(tk) + self.sigma_theta * self.rng.standard_normal()
                )
            else:
                noise = so.exp_map(self.sigma_theta * self.rng.standard_normal(3))
                q = so.matrix_to_quat(noise @ ob.motion.rotation(tk))
            self.tracker.update_pose(tk, ob.id, c, q)

    def _ingest(self, t: float) -> None:
        while self.k / self.rate + self.latency <= t + 1e-12:
            self._measure(self.k / self.rate)
            self.k += 1

    def __call__(self, t: float, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        hit = self._cache.get(t)
        if hit is not None:
            return hit
        self._ingest(t)
        e = self.tracker.estimate(t, with_cov=False)
        if len(self._cache) >= 2:
            self._cache.pop(next(iter(self._cache)))
        self._cache[t] = (e.points, e.velocities)
        _, v_true = self.scenario.sample_obstacles(t)
        if self.mode == "points":
            # rows are in track-creation order; point ids index the true samples
            v_true = v_true[np.asarray(e.ids, dtype=int)] if e.ids else v_true[:0]
        if len(e.velocities) == len(v_true):
            self.vel_sq_err.append(float(np.mean(np.sum((e.velocities - v_true) ** 2, axis=1))))
        return self._cache[t]


def source_velocity_rmse(
    name: str, mode: str, duration: float, dt: float = 0.005, seed: int = 0
) -> float:
    """RMS point-velocity error of a tracked source queried on the runner's RK4 time grid
    (t_k and t_k + dt/2), without flying: the tracker never depends on the robot."""
    sc = builtin(name)
    src = make_source(sc, mode, seed, duration)
    for k in range(int(round(duration / dt))):
        src(k * dt, None)
        src(k * dt + 0.5 * dt, None)
    return float(np.sqrt(np.mean(src.vel_sq_err)))


def zero_ff_source(scenario: Scenario):
    def source(t: float, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pts, vel = scenario.sample_obstacles(t)
        return pts, np.zeros_like(vel)

    return source


def scaled_ff_source(scenario: Scenario, alpha: float):
    """True samples with velocities scaled by ``alpha`` (0 = no feed-forward, 1 = exact)."""

    def source(t: float, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pts, vel = scenario.sample_obstacles(t)
        return pts, alpha * vel

    return source


def make_source(scenario: Scenario, mode: str, seed: int, duration: float):
    if mode == "exact":
        return None
    if mode == "no-ff":
        return zero_ff_source(scenario)
    if mode.startswith("ff-x"):
        return scaled_ff_source(scenario, float(mode[4:]))
    if mode == "tracked-points":
        return TrackedSource(scenario, "points", seed=seed, duration=duration)
    if mode == "tracked-pose":
        return TrackedSource(scenario, "pose", seed=seed, duration=duration)
    if mode == "tracked-points-faults":
        return TrackedSource(scenario, "points", seed=seed, duration=duration, faults=True)
    if mode == "tracked-points-degraded":
        return TrackedSource(
            scenario, "points", rate=50.0, sigma=0.02, latency=0.02, seed=seed, duration=duration
        )
    raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")


def run_one(
    name: str,
    mode: str,
    duration: float | None = None,
    dt: float = 0.005,
    seed: int = 0,
    sensor: dict | None = None,
) -> dict:
    """Fly one scenario with one obstacle source; return its figures. ``sensor``
    (rate, sigma, latency, ...) makes a custom ``TrackedSource`` of kind ``mode``
    ("points" or "pose") instead of a named mode."""
    sc = builtin(name)
    duration = sc.duration if duration is None else float(duration)
    if sensor is not None:
        source = TrackedSource(sc, mode, seed=seed, duration=duration, **sensor)
    else:
        source = make_source(sc, mode, seed, duration)
    wall0 = time.perf_counter()
    res = run_kinematic(sc, "safe", dt=dt, duration=duration, obstacle_source=source)
    # B and ∂D^h/∂t on the true samples along the flown trajectory
    lam, h = sc.params.lam, sc.params.h
    B_true, dD_true = np.empty(len(res.t)), np.empty(len(res.t))
    for k, (t, p) in enumerate(zip(res.t, res.p)):
        pts, vel = sc.sample_obstacles(t)
        sd = smooth_distance(p, pts, h, vel)
        B_true[k], dD_true[k] = sd.D_h - 0.5 * lam**2, sd.dD_dt
    m = res.metrics
    near = B_true < sc.params.B_in0  # where the obstacle field is active
    dD_err = res.series["dD_h_dt"] - dD_true
    row = {
        "scenario": name,
        "mode": mode,
        "duration": duration,
        "lambda": lam,
        "min_true_distance": m["min_true_distance"],
        "min_true_distance_t": m["min_true_distance_t"],
        "min_B_field": m["min_B"],
        "min_B_true": float(np.min(B_true)),
        "time_below_lambda": m["time_below_lambda"],
        "collisions": m["collisions"],
        "dDdt_rms_err_near": float(np.sqrt(np.mean(dD_err[near] ** 2))) if near.any() else 0.0,
        "wall_s": time.perf_counter() - wall0,
    }
    if isinstance(source, TrackedSource):
        row["vel_rms_err"] = float(np.sqrt(np.mean(source.vel_sq_err)))
        row["q"] = source.q
        row["tracker_stats"] = {k: v for k, v in source.tracker.stats.items() if v}
        row["sensor"] = {"rate": source.rate, "sigma": source.sigma, "latency": source.latency}
    return row


SWEEP = {"rate": (100.0, 20.0), "sigma": (0.005, 0.02, 0.05), "latency": (0.0, 0.05, 0.1)}


def sweep(name: str = "crossing-fast", duration: float = 10.0, dt: float = 0.005) -> list[dict]:
    """Sensor rate × noise × latency for point tracks on one scenario."""
    rows = []
    for rate in SWEEP["rate"]:
        for sigma in SWEEP["sigma"]:
            for latency in SWEEP["latency"]:
                sensor = {"rate": rate, "sigma": sigma, "latency": latency}
                row = run_one(name, "points", duration, dt, 0, sensor)
                rows.append(row)
                print(
                    f"{name} {sensor} d_min={row['min_true_distance']:.4f} "
                    f"B_true={row['min_B_true']:.4f}",
                    file=sys.stderr,
                    flush=True,
                )
    return rows


FF_SCALES = (0.0, 0.25, 0.5, 0.75, 0.9, 1.0, 1.25)


def ff_sweep(name: str = "crossing-fast", duration: float = 10.0, dt: float = 0.005) -> list[dict]:
    """Exact points, velocities scaled by α: how good must ȯ be?"""
    rows = []
    for a in FF_SCALES:
        row = run_one(name, f"ff-x{a}", duration, dt)
        row["alpha"] = a
        rows.append(row)
        print(
            f"{name} alpha={a} d_min={row['min_true_distance']:.4f} B_true={row['min_B_true']:.4f}",
            file=sys.stderr,
            flush=True,
        )
    return rows


def ff_sweep_markdown(rows: Sequence[dict]) -> str:
    out = [
        "| ȯ scale α | min true dist (m) | min B true (m²) | t < λ (s) | collisions |",
        "|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        out.append(
            f"| {r['alpha']:.2f} | {r['min_true_distance']:.4f} | {r['min_B_true']:.4f} | "
            f"{r['time_below_lambda']:.3f} | {r['collisions']} |"
        )
    return "\n".join(out)


def sweep_markdown(rows: Sequence[dict]) -> str:
    out = [
        "| rate (Hz) | σ (m) | latency (s) | min true dist (m) | min B true (m²) | t < λ (s) | "
        "point vel RMSE (m/s) |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        s = r["sensor"]
        out.append(
            f"| {s['rate']:.0f} | {s['sigma']:.3f} | {s['latency']:.2f} | "
            f"{r['min_true_distance']:.4f} | {r['min_B_true']:.4f} | "
            f"{r['time_below_lambda']:.3f} | {r['vel_rms_err']:.3f} |"
        )
    return "\n".join(out)


def summarise(rows: Sequence[dict]) -> list[dict]:
    """One row per (scenario, mode): the worst seed's safety figures, the mean errors."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["scenario"], r["mode"]), []).append(r)
    out = []
    for rs in groups.values():
        worst = min(rs, key=lambda r: r["min_true_distance"])
        row = dict(worst)
        row["seeds"] = len(rs)
        row["min_true_distance_mean"] = float(np.mean([r["min_true_distance"] for r in rs]))
        row["min_B_true"] = min(r["min_B_true"] for r in rs)
        row["min_B_field"] = min(r["min_B_field"] for r in rs)
        row["time_below_lambda"] = max(r["time_below_lambda"] for r in rs)
        row["collisions"] = max(r["collisions"] for r in rs)
        row["dDdt_rms_err_near"] = float(np.mean([r["dDdt_rms_err_near"] for r in rs]))
        if "vel_rms_err" in worst:
            row["vel_rms_err"] = float(np.mean([r["vel_rms_err"] for r in rs]))
        out.append(row)
    return out


def markdown(rows: Sequence[dict]) -> str:
    """Table of ``summarise``d rows (worst seed for safety, mean for errors)."""
    out = [
        "| scenario | source | seeds | min true dist (m) | (mean) | min B field (m²) | "
        "min B true (m²) | t < λ (s) | collisions | point vel RMSE (m/s) | "
        "∂D^h/∂t RMSE near (m²/s) |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        v = r.get("vel_rms_err")
        vs = "0 (exact)" if r["mode"] == "exact" else ("—" if v is None else f"{v:.3f}")
        mean = r.get("min_true_distance_mean", r["min_true_distance"])
        out.append(
            f"| {r['scenario']} | {r['mode']} | {r.get('seeds', 1)} | "
            f"{r['min_true_distance']:.4f} | {mean:.4f} | "
            f"{r['min_B_field']:.4f} | {r['min_B_true']:.4f} | {r['time_below_lambda']:.3f} | "
            f"{r['collisions']} | {vs} | {r['dDdt_rms_err_near']:.4f} |"
        )
    return "\n".join(out)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    ap.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    ap.add_argument("--duration", type=float, default=None, help="seconds (default: scenario's)")
    ap.add_argument("--dt", type=float, default=0.005)
    ap.add_argument("--seeds", type=int, default=1, help="sensor-noise seeds per tracked mode")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="write the rows as JSON here")
    ap.add_argument(
        "--from-json",
        nargs="+",
        default=None,
        metavar="FILE",
        help="no runs: print the table of rows saved by earlier --json runs",
    )
    ap.add_argument(
        "--sweep",
        action="store_true",
        help="sensor rate x noise x latency sweep on the first scenario (10 s)",
    )
    ap.add_argument(
        "--ff-sweep",
        action="store_true",
        help="exact points, velocities scaled by α, on the first scenario (10 s)",
    )
    args = ap.parse_args(argv)
    if args.ff_sweep:
        rows = ff_sweep(
            args.scenarios[0], 10.0 if args.duration is None else args.duration, args.dt
        )
        print(ff_sweep_markdown(rows))
        if args.json:
            with open(args.json, "w") as f:
                json.dump(rows, f, indent=1, default=str)
        return 0
    if args.sweep:
        rows = sweep(args.scenarios[0], 10.0 if args.duration is None else args.duration, args.dt)
        print(sweep_markdown(rows))
        if args.json:
            with open(args.json, "w") as f:
                json.dump(rows, f, indent=1, default=str)
        return 0
    if args.from_json:
        rows = []
        for path in args.from_json:
            with open(path) as f:
                rows.extend(json.load(f))
        order = {
            (s, m): i for i, (s, m) in enumerate((s, m) for s in args.scenarios for m in args.modes)
        }
        rows = [r for r in rows if (r["scenario"], r["mode"]) in order]
        rows.sort(key=lambda r: order[(r["scenario"], r["mode"])])
        print(markdown(summarise(rows)))
        return 0
    rows = []
    for name in args.scenarios:
        for mode in args.modes:
            k0 = args.first_seed
            seeds = range(k0, k0 + (args.seeds if mode.startswith("tracked") else 1))
            for seed in seeds:
                row = run_one(name, mode, args.duration, args.dt, seed)
                row["seed"] = seed
                rows.append(row)
                print(
                    f"{name:18s} {mode:24s} seed {seed} d_min={row['min_true_distance']:.4f} "
                    f"B_true={row['min_B_true']:.4f} ({row['wall_s']:.0f} s)",
                    file=sys.stderr,
                    flush=True,
                )
    print(markdown(summarise(rows)))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1, default=lambda x: x if math.isfinite(x) else str(x))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
