"""A noisy, lossy obstacle sensor for campaign runs: what the field sees instead of the truth.

At every sensor tick (``rate`` Hz) each obstacle surface point is observed with
probability ``1 − dropout``; an observation is the true point plus Gaussian noise
(σ = ``noise`` m) and its velocity plus Gaussian noise (σ = ``velocity_noise``
m/s). Between observations a point is extrapolated at its last measured
velocity, so a dropped point goes stale instead of vanishing — dropping it
would *raise* D^h (spec §2: the smooth distance is only conservative over the
full set). The first tick observes every point (initial detection).

Deterministic: the noise comes from the run's own sensor stream and depends only
on the tick number, not on how often the integrator queries the sensor.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from collections.abc import Callable

    from sim.scan import LidarScan
    from sim.sensors import LidarConfig
    from sim.world import World


class NoisySensor:
    """``obstacle_source(t, p) -> (points, velocities)`` for ``run_kinematic``."""

    def __init__(self, obstacles, n: int, rng: np.random.Generator, sensor: dict):
        self.obstacles = list(obstacles)
        self.n = n
        self.rng = rng
        self.noise = float(sensor["noise"])
        self.velocity_noise = float(sensor["velocity_noise"])
        self.dropout = float(sensor["dropout"])
        self.period = 1.0 / float(sensor["rate"])
        self.tick = -1
        self.pos: np.ndarray | None = None
        self.vel: np.ndarray | None = None
        self.t_meas: np.ndarray | None = None
        self.observed = 0
        self.dropped = 0

    def _truth(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        if not self.obstacles:
            return np.zeros((0, self.n)), np.zeros((0, self.n))
        pv = [o.sample(t) for o in self.obstacles]
        return np.concatenate([a for a, _ in pv]), np.concatenate([b for _, b in pv])

    def _observe(self, tick: int) -> None:
        t = tick * self.period
        pts, vel = self._truth(t)
        m = len(pts)
        if self.pos is None:
            seen = np.ones(m, dtype=bool)
            self.pos, self.vel, self.t_meas = pts.copy(), vel.copy(), np.full(m, t)
        else:
            seen = self.rng.random(m) >= self.dropout
        noise_p = self.rng.normal(scale=1.0, size=(m, self.n)) * self.noise
        noise_v = self.rng.normal(scale=1.0, size=(m, self.n)) * self.velocity_noise
        self.pos[seen] = pts[seen] + noise_p[seen]
        self.vel[seen] = vel[seen] + noise_v[seen]
        self.t_meas[seen] = t
        self.observed += int(seen.sum())
        self.dropped += int(m - seen.sum())

    def __call__(self, t: float, p=None) -> tuple[np.ndarray, np.ndarray]:
        tick = max(0, math.floor(t / self.period + 1e-9))
        if tick > self.tick:
            # Integrators query at t, t + dt/2, t + dt; ticks skipped between two queries
            # are not observed (the sensor is slower than the query rate otherwise).
            self._observe(tick)
            self.tick = tick
        age = (t - self.t_meas)[:, None]
        return self.pos + self.vel * age, self.vel.copy()


# The anonymous tracker's settings for a 2-D lidar, as the kinematic sensing experiment
# flies them (flightlab.reproduce_sensing): σ = 3 cm is the cluster measurement (what a
# changing view does to an ICP fit), not the 1 cm of one range.
LIDAR_TRACKER = {"sigma": 0.03, "q": 0.5, "q_yaw": 0.1, "sigma_yaw": 0.01}
GROUND_CLEARANCE = 0.15  # m: returns lower than this are the ground, not an obstacle


def lidar_config(sensor: dict) -> LidarConfig:
    """The ``sim.sensors.LidarConfig`` of a run's lidar model: one horizontal row of
    ``beams`` rays over ``fov`` degrees centred on the nose, ``range`` m, range noise σ =
    ``noise``, each return lost with probability ``dropout``, ``rate`` scans a second."""
    from sim.sensors import LidarConfig

    half = 0.5 * float(sensor["fov"])
    return LidarConfig(
        n_azimuth=int(sensor["beams"]),
        azimuth_deg=(-half, half),
        range=float(sensor["range"]),
        rate=float(sensor["rate"]),
        std=float(sensor["noise"]),
        dropout=float(sensor["dropout"]),
    )


class LidarSensor:
    """``obstacle_source(t, q) -> (points, velocities)`` for ``flightlab.fly.fly_world``:
    obstacles reach the field only through the world's lidar on vehicle 0.

    Each scan since the last call (body-frame FLU returns, ``sim.sensors.cast_lidar``)
    goes to the world frame with the vehicle's *estimated* pose interpolated at the scan
    time (what its estimator reported at the ticks around it: the commander's
    ``PoseHistory`` does the same with telemetry), loses the ground returns, and is one
    ``CloudTracker.update``; the field gets ``CloudTracker.estimate(t)``. The truth is
    read only to score the estimate (``summary``: RMS error of the point velocities).
    """

    def __init__(self, world: World, sensor: dict, tracker: dict | None = None) -> None:
        from flightvf.estimation.cloud import CloudTracker, CloudTrackerConfig

        if world.lidar_config is None:
            raise ValueError("LidarSensor: the world has no lidar (World(lidar=...))")
        self.world = world
        self.scenario = world.scenario
        self.n = int(self.scenario.dimension)
        self.cfg = world.lidar_config
        self.vehicle = world.vehicles[0]
        self.ground = (world.ground_z if world.ground_z is not None else -math.inf) + (
            GROUND_CLEARANCE
        )
        self.tracker = CloudTracker(
            CloudTrackerConfig(dimension=self.n, **{**LIDAR_TRACKER, **(tracker or {})})
        )
        self._pose_t: list[float] = []
        self._pose: list[tuple[np.ndarray, np.ndarray]] = []
        self.last_scan: float | None = None
        self.scans = 0
        self.returns: list[int] = []
        self.max_tracks = 0
        self._vel_sq_err: list[float] = []

    # ------------------------------------------------------------------ pose
    def _record_pose(self) -> None:
        st = self.vehicle.estimated_state()
        if self._pose_t and st.t <= self._pose_t[-1]:
            return
        self._pose_t.append(float(st.t))
        self._pose.append((np.asarray(st.pos, dtype=float), np.asarray(st.quat_xyzw, float)))
        if len(self._pose_t) > 64:  # a scan is never older than a few ticks
            del self._pose_t[:32], self._pose[:32]

    def pose_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Estimated (position, quat xyzw) at t: linear / normalised-lerp between the
        estimates around t, the nearest one outside them."""
        ts = self._pose_t
        i = int(np.searchsorted(ts, t))
        if i <= 0:
            return self._pose[0]
        if i >= len(ts):
            return self._pose[-1]
        a = (t - ts[i - 1]) / (ts[i] - ts[i - 1])
        (p0, q0), (p1, q1) = self._pose[i - 1], self._pose[i]
        if float(q0 @ q1) < 0.0:
            q1 = -q1
        q = (1.0 - a) * q0 + a * q1
        return (1.0 - a) * p0 + a * p1, q / np.linalg.norm(q)

    # ------------------------------------------------------------------ scans
    def _sees(self, pos: np.ndarray, quat: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        """The lidar's view at this scan, ``sees(world points) -> in view`` (range and
        azimuth; no occlusion): a track out of view is kept, one in view without
        returns is dropped after ``max_silence`` (CloudTracker)."""
        x, y, z, w = quat
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        rmax = float(self.cfg.range)
        lo, hi = (math.radians(a) for a in self.cfg.azimuth_deg)
        full = hi - lo >= 2.0 * math.pi - 1e-9

        def sees(P: np.ndarray) -> np.ndarray:
            rel = P[:, :2] - pos[:2]
            ok = np.hypot(rel[:, 0], rel[:, 1]) <= rmax
            if not full:
                b = (np.arctan2(rel[:, 1], rel[:, 0]) - yaw - lo) % (2.0 * math.pi)
                ok &= b <= hi - lo
            return ok

        return sees

    def _update(self, scan: LidarScan) -> None:
        from flightvf.estimation.cloud import scan_to_world

        pos, quat = self.pose_at(scan.t)
        W = scan_to_world(scan.points_body, pos, quat)
        W = W[W[:, 2] > self.ground]
        self.tracker.update(scan.t, W[:, : self.n], sees=self._sees(pos, quat))
        self.scans += 1
        self.returns.append(len(W))
        self.last_scan = scan.t

    def __call__(self, t: float, q=None) -> tuple[np.ndarray, np.ndarray]:
        self._record_pose()
        for scan in self.world.obstacle_observations(0).lidar:
            self._update(scan)
        if self.last_scan is None:
            z = np.zeros((0, self.n))
            return z, z.copy()
        est = self.tracker.estimate(max(t, self.last_scan))
        self.max_tracks = max(self.max_tracks, len(self.tracker.track_ages(t)))
        if len(est.points):
            from flightlab.reproduce_sensing import true_velocity_at

            e = est.velocities - true_velocity_at(self.scenario, est.points, t)
            self._vel_sq_err.append(float(np.mean(np.sum(e * e, axis=1))))
        return est.points, est.velocities

    def summary(self) -> dict:
        """Row columns: scans, median returns per scan, most tracks at once, RMS error of
        the point velocities the field got (against the rigid-body truth at each point)."""
        err = self._vel_sq_err
        stats = self.tracker.stats
        return {
            "lidar_scans": self.scans,
            "lidar_returns_median": float(np.median(self.returns)) if self.returns else 0.0,
            "cloud_tracks_max": self.max_tracks,
            "cloud_created": int(stats.get("created", 0)),
            "cloud_gated": int(stats.get("gated", 0)),
            "point_velocity_rmse": float(np.sqrt(np.mean(err))) if err else math.nan,
        }


class TrackedSensor:
    """``obstacle_source(t, q) -> (points, velocities)`` for ``flightlab.fly.fly_world``:
    the obstacles as the commander knows them from a motion-capture or id-carrying point
    stream (``[obstacles] use = "points"`` or ``"poses"``).

    The world's sensors observe every obstacle surface point with its id (or every
    body's pose) at ``rate`` Hz, with noise σ = ``noise`` m and each observation lost
    with probability ``dropout``; the observations go into the commander's
    ``ObstacleTracker`` as ``bridge.obstacles.MavlinkObstacles`` configures it (σ the
    sensor's, tracks never faster than the airframe, kept for the commander's 3 s), and
    the field gets its estimate at t: positions, velocities, and ``position_cov``, whose
    3σ along the line of sight the margin adds per point as the commander's does.
    """

    def __init__(self, world: World, use: str, sensor: dict, speed_max: float) -> None:
        from flightvf.estimation import ObstacleTracker, TrackerConfig

        if use not in ("points", "poses"):
            raise ValueError(f"TrackedSensor: use must be 'points' or 'poses', got {use!r}")
        self.world = world
        self.scenario = world.scenario
        self.n = int(self.scenario.dimension)
        self.use = use
        noise = float(sensor["noise"])
        self.tracker = ObstacleTracker(
            TrackerConfig(
                dimension=self.n,
                sigma=max(noise, 1e-3),  # the tracker's noise model needs a σ > 0
                max_silence=3.0,
                max_speed=float(speed_max),
                bodies={o.id: o.body_points for o in self.scenario.obstacles},
            )
        )
        self.position_cov: np.ndarray | None = None
        self.updates = 0
        self._vel_sq_err: list[float] = []

    def __call__(self, t: float, q=None) -> tuple[np.ndarray, np.ndarray]:
        n = self.n
        obs = self.world.obstacle_observations(0)
        if self.use == "points":
            for o in obs.points:
                self.tracker.update_points(o.t, o.ids.tolist(), o.positions[:, :n])
                self.updates += 1
        else:
            for o in obs.poses:
                self.tracker.update_pose(o.t, o.obstacle_id, o.position[:n], o.quat_xyzw)
                self.updates += 1
        if not self.updates:
            z = np.zeros((0, n))
            self.position_cov = np.zeros((0, n, n))
            return z, z.copy()
        est = self.tracker.estimate(t, with_cov="position")
        self.position_cov = est.pos_cov
        if len(est.points):
            from flightlab.reproduce_sensing import true_velocity_at

            e = est.velocities - true_velocity_at(self.scenario, est.points, t)
            self._vel_sq_err.append(float(np.mean(np.sum(e * e, axis=1))))
        return est.points, est.velocities

    def summary(self) -> dict:
        """Row columns: updates, the tracker's refusals, RMS error of the point velocities
        the field got (against the rigid-body truth at each point)."""
        err = self._vel_sq_err
        stats = self.tracker.stats
        return {
            "tracked_updates": self.updates,
            "tracked_gated": int(stats.get("gated", 0)),
            "tracked_speed_gated": int(stats.get("speed_gated", 0)),
            "tracked_restarted": int(stats.get("restarted", 0)),
            "point_velocity_rmse": float(np.sqrt(np.mean(err))) if err else math.nan,
        }
