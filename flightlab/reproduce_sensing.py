"""Obstacles as range sensors see them: anonymous lidar / depth clouds -> velocities -> F.

The kinematic runner flies a scenario (ṗ = F(p, t), RK4) while the simulator's
PyBullet world provides the sensor: at each scan time the obstacle bodies are put
at their pose of that time and a lidar (``rayTestBatch``) or a depth camera
(PyBullet depth image) is cast from the vehicle's position p (lifted to the
scenario's altitude in 2-D), heading along its direction of travel. The returns
are in the body frame, go to the world frame with the pose at the scan time
(``scan_to_world``), lose the ground, and go to the anonymous
``CloudTracker`` (no ids): the field flies on its points and velocities.

Sources (``--modes``):

- ``exact``: the true surface samples and velocities;
- ``points-ids``: every surface sample with its stable id, 100 Hz, σ = 5 mm
  (``reproduce_tracking``'s ``tracked-points``: association given);
- ``lidar``: a 360° lidar, 10 Hz, 720 × 1 (2-D) or 360 × 16 beams over ±30° (3-D);
- ``lidar-sectors``: the same lidar as PX4/ArduPilot get it on OBSTACLE_DISTANCE:
  72 sectors of 5°, the minimum range per sector in cm (2-D only);
- ``depth``: one forward depth camera 73° × 58°, 64 × 48, 15 Hz, 5 m;
- ``depth-ring``: four of them (0/90/180/270°);
- ``no-ff``: the true samples with ȯ = 0.

Every sensor with range noise (lidar σ = 1 cm, depth σ = 5 mm + 0.002 z² m⁻¹) and
20 % of the returns lost. Reported: closed-loop min true distance and collisions,
the RMS error of the point velocities the field used against the simulator's
truth (the rigid-body velocity of the nearest obstacle at each reported point),
and the velocity NEES of the cluster tracks.

Run: ``python -m flightlab.reproduce_sensing --duration 60 [--json out.json]``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence

import numpy as np

from flightvf.estimation.cloud import (
    CloudTracker,
    CloudTrackerConfig,
    scan_to_world,
    sectors_to_points,
)
from flightvf.runner import run_kinematic
from flightvf.scenario import Scenario, builtin

SCENARIOS = ("paper-2d-dynamic", "paper-3d-dynamic", "crossing-fast", "two-crossing")


def two_crossing_data() -> dict:
    """crossing-fast with a second ball crossing along x, out of phase: two anonymous
    objects that pass close to each other near the circle's centre (association). The
    scenario file's data (a dict), for a simulator process to load as well."""
    from importlib import resources  # noqa: PLC0415

    import tomllib  # noqa: PLC0415

    text = resources.files("flightvf.scenarios").joinpath("crossing-fast.toml").read_text()
    data = tomllib.loads(text)
    data["name"] = "two-crossing"
    data["description"] = "Two balls crossing the circular path, along y and along x"
    b2 = {
        "id": "ball2",
        "shape": "sphere",
        "radius": 0.2,
        "spacing": 0.05,
        "motion": {"offset": [0.0, 0.0, 1.0], "amplitude": [3.0, 0.0, 0.0],
                   "omega": [0.25, 0.0, 0.0], "phase": [1.5, 0.0, 0.0]},
    }  # fmt: skip
    data["obstacles"] = list(data["obstacles"]) + [b2]
    return data


def two_crossing() -> Scenario:
    """The two-crossing scenario (:func:`two_crossing_data`)."""
    from flightvf.scenario import scenario_from_dict  # noqa: PLC0415

    return scenario_from_dict(two_crossing_data())


def scenario(name: str) -> Scenario:
    return two_crossing() if name == "two-crossing" else builtin(name)


GROUND_CLEARANCE = 0.15  # m: returns below this height are the ground (depth noise ~ z²)
MODES = ("exact", "points-ids", "lidar", "lidar-sectors", "depth", "depth-ring", "no-ff")


def true_velocity_at(scenario: Scenario, pts: np.ndarray, t: float) -> np.ndarray:
    """Rigid-body velocity of the nearest obstacle at each point: v_c + ω e_z × (o − c)."""
    n = scenario.dimension
    if len(pts) == 0:
        return np.zeros((0, n))
    d = np.array([np.abs(np.atleast_1d(ob.true_distance(pts, t))) for ob in scenario.obstacles])
    j = np.argmin(d, axis=0)
    out = np.zeros_like(pts)
    for k, ob in enumerate(scenario.obstacles):
        m = j == k
        if not m.any():
            continue
        c = ob.motion.center(t)
        r = pts[m] - c
        v = np.tile(ob.motion.center_velocity(t), (int(m.sum()), 1))
        w = float(ob.motion.yaw_rate)
        v[:, 0] -= w * r[:, 1]
        v[:, 1] += w * r[:, 0]
        out[m] = v
    return out


class SensedCloudSource:
    """``obstacle_source(t, p)``: a simulated range sensor on the kinematic vehicle,
    an anonymous ``CloudTracker`` on its scans."""

    def __init__(
        self,
        scenario: Scenario,
        sensor: str = "lidar",
        *,
        seed: int = 0,
        noise: bool = True,
        dropout: float = 0.2,
        tracker: dict | None = None,
    ) -> None:
        import pybullet as pb  # noqa: PLC0415

        from sim.depth_camera import DepthCameraConfig  # noqa: PLC0415
        from sim.sensors import LidarConfig, lidar_directions  # noqa: PLC0415
        from sim.world import World  # noqa: PLC0415

        self.sc = scenario
        self.n = scenario.dimension
        self.sensor = sensor
        self.world = World(scenario, seed=seed)
        self._pb = pb
        # the kinematic vehicle is a point: park the simulator's body out of sight
        v = self.world.vehicles[0]
        pb.resetBasePositionAndOrientation(
            v.body, [0.0, 0.0, -100.0], [0, 0, 0, 1], physicsClientId=self.world.client
        )
        self.rng = np.random.default_rng([seed, 11])
        if sensor in ("lidar", "lidar-sectors"):
            if self.n == 2 or sensor == "lidar-sectors":
                self.lidar = LidarConfig(
                    n_azimuth=720, range=8.0, rate=10.0, std=0.01 * noise, dropout=dropout
                )
            else:
                self.lidar = LidarConfig(
                    n_azimuth=360,
                    n_elevation=16,
                    elevation_deg=(-30.0, 30.0),
                    range=8.0,
                    rate=10.0,
                    std=0.01 * noise,
                    dropout=dropout,
                )
            self.dirs = lidar_directions(self.lidar)
            self.rate = self.lidar.rate
        elif sensor in ("depth", "depth-ring"):
            self.depth = DepthCameraConfig(
                width=64,
                height=48,
                far=5.0,
                rate=15.0,
                std=0.005 * noise,
                std_quadratic=0.002 * noise,
                dropout=dropout,
                yaw_offsets_deg=(0.0,) if sensor == "depth" else (0.0, 90.0, 180.0, 270.0),
                mount=(0.0, 0.0, 0.0),
            )
            self.rate = self.depth.rate
        else:
            raise ValueError(
                f"sensor must be lidar, lidar-sectors, depth or depth-ring: {sensor!r}"
            )
        # σ of the cluster measurement: not the sensor's noise (1 cm) but what a
        # changing view does to an ICP fit (measured: 1 cm gives spurious velocities
        # of 0.4 m/s near a static cube seen from a passing vehicle; 3 cm does not)
        cfg = dict(dimension=self.n, sigma=0.03, q=0.5, q_yaw=0.1, sigma_yaw=0.01)
        if self.n == 3:
            cfg.update(min_points=4)
        if sensor == "lidar-sectors":
            cfg.update(cluster_distance=0.35, sigma=0.05, min_points=1)
        cfg.update(tracker or {})
        self.tracker = CloudTracker(CloudTrackerConfig(**cfg))
        self.next_scan = -math.inf
        self.yaw = 0.0
        self._p_prev: np.ndarray | None = None
        self._cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self.vel_sq_err: list[float] = []
        self.nees: list[float] = []
        self.scan_points: list[int] = []
        self.update_s: list[float] = []

    def close(self) -> None:
        self.world.close()

    def _pose(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pos = np.zeros(3)
        pos[: self.n] = p
        if self.n == 2:
            pos[2] = self.sc.altitude
        if self._p_prev is not None:
            d = p[:2] - self._p_prev[:2]
            if float(np.hypot(*d)) > 1e-6:
                self.yaw = math.atan2(d[1], d[0])
        self._p_prev = np.array(p, dtype=float)
        return pos, np.array([0.0, 0.0, math.sin(0.5 * self.yaw), math.cos(0.5 * self.yaw)])

    def _scan(self, t: float, p: np.ndarray) -> None:
        from sim.depth_camera import render_depth  # noqa: PLC0415
        from sim.sensors import cast_lidar, sector_distances  # noqa: PLC0415

        pos, quat = self._pose(p)
        self.world.obstacles.update(t)
        c = self.world.client
        if self.sensor.startswith("lidar"):
            scan = cast_lidar(c, t, pos, quat, self.dirs, self.lidar, self.rng, 0.05)
        else:
            scan = render_depth(c, t, pos, quat, self.depth, self.rng)
        pb_ = scan.points_body
        if self.sensor == "lidar-sectors":
            d = sector_distances(pb_, self.lidar.range)
            xy = sectors_to_points(d, 5.0, 0.0, 5, int(round(self.lidar.range * 100)))
            pb_ = np.column_stack([xy, np.zeros(len(xy))])
        W = scan_to_world(pb_, pos, quat)
        W = W[W[:, 2] > GROUND_CLEARANCE]  # the ground is not an obstacle of the field
        P = W[:, : self.n]
        self.scan_points.append(len(P))
        sees = self._sees(pos, quat)
        t0 = time.perf_counter()
        self.tracker.update(t, P, sees=sees)
        self.update_s.append(time.perf_counter() - t0)
        self._nees(t)

    def _sees(self, pos: np.ndarray, quat: np.ndarray):
        """The sensor's view this scan as ``sees(world points) -> bool`` (no occlusion)."""
        from sim.state import quat_to_matrix  # noqa: PLC0415

        R = np.array(quat_to_matrix(*quat)).reshape(3, 3)
        n = self.n

        def lift(W: np.ndarray) -> np.ndarray:
            if n == 3:
                return W
            return np.column_stack([W, np.full(len(W), self.sc.altitude)])

        if self.sensor.startswith("lidar"):
            cfg = self.lidar
            lo, hi = np.radians(cfg.elevation_deg)
            half = 0.5 * np.radians(max(360.0 / cfg.n_azimuth, 1.0))

            def sees(W: np.ndarray) -> np.ndarray:
                b = (lift(W) - pos) @ R
                r = np.linalg.norm(b, axis=1)
                el = np.arcsin(np.clip(b[:, 2] / np.maximum(r, 1e-9), -1, 1))
                ok = r <= cfg.range
                if n == 3:
                    ok &= (el >= lo - half) & (el <= hi + half)
                return ok

            return sees
        cfg = self.depth
        th = np.tan(np.radians(cfg.hfov_deg) / 2)
        tv = np.tan(np.radians(cfg.fov_deg) / 2)
        yaws = np.radians(cfg.yaw_offsets_deg)

        def sees(W: np.ndarray) -> np.ndarray:
            b = (lift(W) - pos) @ R
            ok = np.zeros(len(b), dtype=bool)
            for a in yaws:
                x = np.cos(a) * b[:, 0] + np.sin(a) * b[:, 1]
                y = -np.sin(a) * b[:, 0] + np.cos(a) * b[:, 1]
                z = b[:, 2]
                ok |= (x > cfg.near) & (x < cfg.far) & (np.abs(y) <= th * x) & (np.abs(z) <= tv * x)
            return ok

        return sees

    def _nees(self, t: float) -> None:
        n = self.n
        for tr in self.tracker.tracks:
            if tr.last_seen != t or tr.hits < 5:
                continue
            vt = true_velocity_at(self.sc, tr.p[None, :], t)[0]
            e = tr.v - vt
            Pvv = tr.kf.P[n:, n:]
            self.nees.append(float(e @ np.linalg.solve(Pvv, e)))

    def __call__(self, t: float, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        hit = self._cache.get(t)
        if hit is not None:
            return hit
        if t >= self.next_scan:
            self._scan(t, np.asarray(p, dtype=float))
            self.next_scan = (
                t + 1.0 / self.rate
                if math.isinf(self.next_scan)
                else self.next_scan + 1.0 / self.rate
            )
            if self.next_scan <= t:
                self.next_scan = t + 1.0 / self.rate
        e = self.tracker.estimate(t)
        if len(self._cache) >= 2:
            self._cache.pop(next(iter(self._cache)))
        self._cache[t] = (e.points, e.velocities)
        if len(e.points):
            vt = true_velocity_at(self.sc, e.points, t)
            self.vel_sq_err.append(float(np.mean(np.sum((e.velocities - vt) ** 2, axis=1))))
        return self._cache[t]


def make_source(scenario: Scenario, mode: str, seed: int, duration: float):
    if mode == "exact":
        return None
    if mode == "no-ff":
        from flightlab.reproduce_tracking import zero_ff_source  # noqa: PLC0415

        return zero_ff_source(scenario)
    if mode == "points-ids":
        from flightlab.reproduce_tracking import TrackedSource  # noqa: PLC0415

        return TrackedSource(scenario, "points", seed=seed, duration=duration)
    return SensedCloudSource(scenario, mode, seed=seed)


def run_one(name: str, mode: str, duration: float | None = None, dt: float = 0.005,
            seed: int = 0) -> dict:  # fmt: skip
    sc = scenario(name)
    duration = sc.duration if duration is None else float(duration)
    src = make_source(sc, mode, seed, duration)
    wall0 = time.perf_counter()
    try:
        res = run_kinematic(sc, "safe", dt=dt, duration=duration, obstacle_source=src)
    finally:
        if isinstance(src, SensedCloudSource):
            src.close()
    m = res.metrics
    row = {
        "scenario": name,
        "mode": mode,
        "seed": seed,
        "duration": duration,
        "min_true_distance": m["min_true_distance"],
        "time_below_lambda": m["time_below_lambda"],
        "collisions": m["collisions"],
        "min_B_field": m["min_B"],
        "wall_s": time.perf_counter() - wall0,
    }
    if isinstance(src, SensedCloudSource):
        row["vel_rms_err"] = float(np.sqrt(np.mean(src.vel_sq_err))) if src.vel_sq_err else None
        nees = np.array(src.nees)
        n = sc.dimension
        if len(nees):
            from scipy.stats import chi2  # noqa: PLC0415

            lo, hi = chi2.ppf([0.025, 0.975], n)
            row["nees_mean"] = float(nees.mean())
            row["nees_dof"] = n
            row["nees_in_95"] = float(np.mean((nees >= lo) & (nees <= hi)))
        row["scan_points_median"] = float(np.median(src.scan_points))
        row["update_ms_median"] = 1e3 * float(np.median(src.update_s))
        row["tracker_stats"] = {k: v for k, v in src.tracker.stats.items() if v}
    elif src is not None and hasattr(src, "vel_sq_err"):
        row["vel_rms_err"] = float(np.sqrt(np.mean(src.vel_sq_err)))
    return row


def markdown(rows: Sequence[dict]) -> str:
    head = (
        "| scenario | source | min true dist (m) | t < λ (s) | collisions | point vel RMSE (m/s) "
        "| NEES mean (dof) | NEES in 95 % | returns/scan | update ms |\n"
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|\n"
    )
    out = []
    for r in rows:
        v = r.get("vel_rms_err")
        nm = r.get("nees_mean")
        vs = "—" if v is None else f"{v:.3f}"
        ns = "—" if nm is None else "{:.2f} ({})".format(nm, r["nees_dof"])
        n95 = "—" if nm is None else "{:.0f} %".format(100 * r["nees_in_95"])
        up = "—" if "update_ms_median" not in r else "{:.2f}".format(r["update_ms_median"])
        pts = r.get("scan_points_median", "—")
        out.append(
            f"| {r['scenario']} | {r['mode']} | {r['min_true_distance']:.4f} | "
            f"{r['time_below_lambda']:.3f} | {r['collisions']} | {vs} | {ns} | {n95} | "
            f"{pts} | {up} |"
        )
    return head + "\n".join(out) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    ap.add_argument("--modes", nargs="+", default=list(MODES))
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--nees", action="store_true", help="only the NEES consistency experiment")
    a = ap.parse_args(argv)
    if a.nees:
        for kw in ({}, {"sigma": 0.02}, {"n_returns": 20}, {"dropout": 0.0}):
            print(json.dumps({**kw, **nees_experiment(seed=a.seed, **kw)}), flush=True)
        return 0
    rows = []
    for name in a.scenarios:
        for mode in a.modes:
            if mode == "lidar-sectors" and scenario(name).dimension != 2:
                continue
            row = run_one(name, mode, a.duration, seed=a.seed)
            rows.append(row)
            print(json.dumps({k: v for k, v in row.items() if k != "tracker_stats"}), flush=True)
    print(markdown(rows))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


def nees_experiment(
    runs: int = 20, steps: int = 100, dt: float = 0.1, q: float = 0.5, sigma: float = 0.01,
    dropout: float = 0.2, n_returns: int = 60, seed: int = 0,
) -> dict:  # fmt: skip
    """Velocity NEES of the cloud tracker on a truth drawn from its own motion model.

    A 0.6 m square (2-D) whose centre follows the CV model with white acceleration of
    density q (the tracker's q), seen from the origin on its near faces by
    ``n_returns`` anonymous returns *re-sampled at random every scan* (a sensor's
    returns do not stick to body points), noise σ, ``dropout`` lost. Reported: the
    mean NEES of the velocity (2 dof expected) and the fraction of samples inside
    the χ²₂ 95 % interval."""
    from scipy.stats import chi2  # noqa: PLC0415

    rng = np.random.default_rng(seed)
    nees = []
    side = 0.6
    for _ in range(runs):
        tr = CloudTracker(CloudTrackerConfig(dimension=2, sigma=sigma, q=q, yaw_rate=False))
        c = np.array([3.0, 0.0])
        v = rng.normal(0.0, 0.5, 2)
        for k in range(steps):
            # exact CV sample of one step
            L = np.linalg.cholesky(q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]))
            for j in range(2):
                w = L @ rng.standard_normal(2)
                c[j] += v[j] * dt + w[0]
                v[j] += w[1]
            # random points on the two faces seen from the origin
            u = rng.uniform(-side / 2, side / 2, n_returns)
            face = rng.integers(0, 2, n_returns)
            pts = np.where(
                face[:, None] == 0,
                np.column_stack([np.full(n_returns, -side / 2 * np.sign(c[0])), u]),
                np.column_stack([u, np.full(n_returns, -side / 2 * np.sign(c[1]))]),
            )
            keep = rng.random(n_returns) >= dropout
            Z = c + pts[keep] + sigma * rng.standard_normal((int(keep.sum()), 2))
            tr.update(k * dt, Z)
            if k >= 20 and len(tr.tracks) == 1:
                t0 = tr.tracks[0]
                e = t0.v - v
                nees.append(float(e @ np.linalg.solve(t0.kf.P[2:, 2:], e)))
    nees = np.array(nees)
    lo, hi = chi2.ppf([0.025, 0.975], 2)
    return {
        "samples": len(nees),
        "nees_mean": float(nees.mean()),
        "in_95": float(np.mean((nees >= lo) & (nees <= hi))),
        "q": q,
        "sigma": sigma,
        "n_returns": n_returns,
    }


if __name__ == "__main__":
    sys.exit(main())
