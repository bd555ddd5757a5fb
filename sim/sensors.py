"""Sensing: the estimated vehicle state, obstacle observations and an optional lidar.

What telemetry reports is not the truth: :class:`StateNoise` sets the rate and
the white noise of the estimate. Obstacles are seen two ways, each with its own
noise, rate and dropout (:class:`ObstacleSensing`): rigid-body poses, as a
motion-capture system gives them, and surface points with stable integer ids
(point k of obstacle j always has the same id), as a tracked depth sensor
would. Two anonymous range sensors are optional, mounted on the vehicle and
measuring in its body frame (FLU) at the scan time, as real ones do: a lidar
(``rayTestBatch``, at most 16 383 rays a call; pattern, range, noise, dropouts,
rate in :class:`LidarConfig`) and a depth camera (:mod:`sim.depth_camera`).
Each scan carries the vehicle's true pose at the scan time, so a receiver can
put it in the world frame (and the truth can be checked).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sim.scan import LidarScan
from sim.state import VehicleState, quat_to_rpy, rpy_to_quat

__all__ = [
    "StateNoise",
    "ObstacleSensing",
    "LidarConfig",
    "RangefinderConfig",
    "RangeReading",
    "rangefinder_directions",
    "cast_rangefinders",
    "PointObservation",
    "PoseObservation",
    "Observations",
    "LidarScan",
    "noisy_state",
    "lidar_directions",
    "cast_lidar",
    "MAX_RAYS_PER_BATCH",
    "N_SECTORS",
    "sector_distances",
    "body_to_world",
]

MAX_RAYS_PER_BATCH = 16383
N_SECTORS = 72  # OBSTACLE_DISTANCE: 72 sectors of 5 degrees


def _check(name: str, value: float, lo: float = 0.0, strict: bool = False) -> None:
    if not math.isfinite(value) or value < lo or (strict and value <= lo):
        raise ValueError(f"{name}: must be {'>' if strict else '>='} {lo}, got {value!r}")


@dataclass(frozen=True)
class StateNoise:
    """Estimated-state rate (Hz) and white-noise standard deviations (m, m/s, rad, rad/s)."""

    rate: float = 50.0
    pos_std: float = 0.002
    vel_std: float = 0.01
    att_std: float = 0.002
    gyro_std: float = 0.005

    def __post_init__(self) -> None:
        _check("rate", self.rate, strict=True)
        for k in ("pos_std", "vel_std", "att_std", "gyro_std"):
            _check(k, getattr(self, k))


def noisy_state(truth: VehicleState, noise: StateNoise, z: np.ndarray) -> VehicleState:
    """The truth plus independent Gaussian noise: ``z`` holds 12 standard normal draws."""
    roll, pitch, yaw = truth.rpy + noise.att_std * z[6:9]
    return VehicleState(
        t=truth.t,
        pos=truth.pos + noise.pos_std * z[0:3],
        vel=truth.vel + noise.vel_std * z[3:6],
        quat_xyzw=np.array(rpy_to_quat(roll, pitch, yaw)),
        rpy=np.array(quat_to_rpy(*rpy_to_quat(roll, pitch, yaw))),
        omega_body=truth.omega_body + noise.gyro_std * z[9:12],
    )


@dataclass(frozen=True)
class ObstacleSensing:
    """Obstacle observation settings for one vehicle's sensors.

    poses: motion-capture rigid-body poses at ``pose_rate`` Hz, position noise
    ``pose_pos_std`` (m) and yaw noise ``pose_yaw_std`` (rad), each message lost
    with probability ``pose_dropout``. points: surface points with stable ids at
    ``point_rate`` Hz, noise ``point_std`` (m), each point lost with probability
    ``point_dropout``; ``point_range`` (m) drops points farther than this from the
    vehicle (None: no limit).
    """

    poses: bool = True
    pose_rate: float = 50.0
    pose_pos_std: float = 0.0
    pose_yaw_std: float = 0.0
    pose_dropout: float = 0.0
    points: bool = True
    point_rate: float = 20.0
    point_std: float = 0.0
    point_dropout: float = 0.0
    point_range: float | None = None

    def __post_init__(self) -> None:
        _check("pose_rate", self.pose_rate, strict=True)
        _check("point_rate", self.point_rate, strict=True)
        for k in ("pose_pos_std", "pose_yaw_std", "point_std"):
            _check(k, getattr(self, k))
        for k in ("pose_dropout", "point_dropout"):
            v = getattr(self, k)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{k}: must be in [0, 1], got {v!r}")
        if self.point_range is not None:
            _check("point_range", self.point_range, strict=True)


@dataclass(frozen=True)
class LidarConfig:
    """A scanning lidar on the vehicle: ``n_azimuth`` × ``n_elevation`` rays.

    Pattern: azimuths evenly over ``azimuth_deg`` (lo, hi; (0, 360) is a full
    turn, body frame, counter-clockwise from the nose), beams evenly between the
    lowest and highest ``elevation_deg``. ``range`` (m) the maximum, ``min_range``
    the minimum range; ``std`` (m) white range noise; each return is lost with
    probability ``dropout``; one scan every 1/``rate`` s. ``mount`` is the sensor's
    position in the body frame (m).
    """

    n_azimuth: int = 180
    n_elevation: int = 1
    elevation_deg: tuple = (0.0, 0.0)  # lowest, highest beam
    range: float = 10.0
    rate: float = 10.0
    std: float = 0.0
    dropout: float = 0.0
    azimuth_deg: tuple = (0.0, 360.0)
    min_range: float = 0.0
    mount: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        n = self.n_azimuth * self.n_elevation
        if self.n_azimuth < 1 or self.n_elevation < 1:
            raise ValueError("n_azimuth, n_elevation: must be >= 1")
        if n > 64 * MAX_RAYS_PER_BATCH:
            raise ValueError(f"lidar: {n} rays is too many")
        _check("range", self.range, strict=True)
        _check("rate", self.rate, strict=True)
        _check("std", self.std)
        _check("min_range", self.min_range)
        if self.min_range >= self.range:
            raise ValueError(f"min_range: must be < range ({self.range}), got {self.min_range}")
        if not 0.0 <= self.dropout <= 1.0:
            raise ValueError(f"dropout: must be in [0, 1], got {self.dropout!r}")
        lo, hi = (float(a) for a in self.azimuth_deg)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi <= lo + 360.0):
            raise ValueError(f"azimuth_deg: need lo < hi <= lo + 360, got {self.azimuth_deg!r}")
        if len(self.mount) != 3 or not all(math.isfinite(float(c)) for c in self.mount):
            raise ValueError(f"mount: need finite (x, y, z), got {self.mount!r}")


# A ring of eight single-beam rangefinders every 45° from the nose, clockwise (YAW_0 ..
# YAW_315), and one looking down (PITCH_270): MAV_SENSOR_ORIENTATION values.
RANGEFINDER_RING = (0, 1, 2, 3, 4, 5, 6, 7, 25)


@dataclass(frozen=True)
class RangefinderConfig:
    """Single-beam rangefinders on the vehicle (one DISTANCE_SENSOR each), at the
    vehicle's centre.

    ``orientations``: a MAV_SENSOR_ORIENTATION per sensor (0 forward, k = YAW_45·k
    clockwise, 25 PITCH_270 down, 24 PITCH_90 up, ...; CUSTOM is not simulated).
    Each reads the nearest surface in its cone of full angle ``fov_deg`` (the centre
    ray and ``cone_rays`` rays on the cone's edge), between ``min_range`` and ``range``
    (m); white range noise ``std`` (m); a reading is lost (no message) with
    probability ``dropout``; ``rate`` readings a second, all sensors at once.
    """

    orientations: tuple = RANGEFINDER_RING
    range: float = 8.0
    min_range: float = 0.1
    fov_deg: float = 3.0
    cone_rays: int = 6
    rate: float = 20.0
    std: float = 0.0
    dropout: float = 0.0

    def __post_init__(self) -> None:
        orients = (self.orientations,) if isinstance(self.orientations, int) else self.orientations
        object.__setattr__(self, "orientations", tuple(int(o) for o in orients))
        if not 1 <= len(self.orientations) <= 255:
            raise ValueError("orientations: 1 to 255 sensors (DISTANCE_SENSOR id is a uint8)")
        _check("range", self.range, strict=True)
        _check("min_range", self.min_range)
        _check("rate", self.rate, strict=True)
        _check("std", self.std)
        if self.min_range >= self.range:
            raise ValueError(f"min_range: must be < range ({self.range}), got {self.min_range}")
        if self.range * 100.0 >= 0xFFFE:
            raise ValueError(f"range: DISTANCE_SENSOR carries cm in a uint16, got {self.range}")
        if not 0.0 <= self.fov_deg < 180.0:
            raise ValueError(f"fov_deg: must be in [0, 180), got {self.fov_deg!r}")
        if not 0 <= self.cone_rays <= 64:
            raise ValueError(f"cone_rays: must be in [0, 64], got {self.cone_rays!r}")
        if not 0.0 <= self.dropout <= 1.0:
            raise ValueError(f"dropout: must be in [0, 1], got {self.dropout!r}")
        rangefinder_directions(self.orientations)  # every orientation must be a rotation


def rangefinder_directions(orientations) -> np.ndarray:
    """Unit beam directions in body FLU, one row per MAV_SENSOR_ORIENTATION (ValueError
    for CUSTOM and values that are not rotations)."""
    from pymavlink.dialects.v20 import common  # noqa: PLC0415

    from flightvf.frames import sensor_direction_frd, sensor_rotation_angles  # noqa: PLC0415

    names = common.enums["MAV_SENSOR_ORIENTATION"]
    out = []
    for o in orientations:
        ang = sensor_rotation_angles(names[o].name) if o in names else None
        if ang is None:
            raise ValueError(f"orientations: {o} is not a simulated MAV_SENSOR_ORIENTATION")
        out.append(sensor_direction_frd(ang[1], ang[2]) * np.array([1.0, -1.0, -1.0]))
    return np.array(out).reshape(-1, 3)


@dataclass(frozen=True)
class RangeReading:
    """All rangefinders at time t: ``distances`` (K,) m, the nearest surface in each
    cone (``inf``: nothing within ``max_range``), ``valid`` (K,) False where the reading
    was lost (not reported), ``orientations`` (K,), ``directions`` (K, 3) body FLU, the
    vehicle's true pose at t and the config's limits."""

    t: float
    orientations: tuple
    directions: np.ndarray
    distances: np.ndarray
    valid: np.ndarray
    vehicle_pos: np.ndarray
    vehicle_quat: np.ndarray
    min_range: float
    max_range: float
    fov_deg: float
    std: float


def _cone(d: np.ndarray, half: float, k: int) -> np.ndarray:
    """The centre ray d (3,) and k rays at angle ``half`` around it."""
    if k == 0 or half <= 0.0:
        return d[None, :]
    a = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(d, a)
    u /= np.linalg.norm(u)
    w = np.cross(d, u)
    phi = 2.0 * np.pi * np.arange(k) / k
    edge = math.cos(half) * d + math.sin(half) * (
        np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * w
    )
    return np.vstack([d[None, :], edge])


def cast_rangefinders(
    client: int,
    t: float,
    pos: np.ndarray,
    quat_xyzw: np.ndarray,
    cfg: RangefinderConfig,
    rng,
    r0: float = 0.0,
    dirs_body: np.ndarray | None = None,
) -> RangeReading:
    """One reading of every rangefinder from a vehicle at pose (pos, quat) at time t:
    per sensor the nearest hit over its cone's rays (``rayTestBatch``, from
    ``max(r0, min_range)`` out), plus noise; lost readings drawn per sensor."""
    import pybullet as p  # noqa: PLC0415

    from sim.state import quat_to_matrix  # noqa: PLC0415

    dirs = rangefinder_directions(cfg.orientations) if dirs_body is None else dirs_body
    R = np.array(quat_to_matrix(*quat_xyzw)).reshape(3, 3)
    half = 0.5 * math.radians(cfg.fov_deg)
    rays = [_cone(d, half, cfg.cone_rays) for d in dirs]
    m = len(rays[0])
    D = np.vstack(rays) @ R.T
    o = np.asarray(pos, dtype=float)
    r_start = max(r0, cfg.min_range)
    res = p.rayTestBatch(
        (o + r_start * D).tolist(), (o + cfg.range * D).tolist(), physicsClientId=client
    )
    frac = np.array([r[2] if r[0] >= 0 else np.inf for r in res]).reshape(len(dirs), m)
    nearest = r_start + frac.min(axis=1) * (cfg.range - r_start)
    noise = rng.standard_normal(len(dirs))
    lost = rng.random(len(dirs)) < cfg.dropout
    dist = np.where(np.isfinite(nearest), nearest + cfg.std * noise, np.inf)
    return RangeReading(
        t=t,
        orientations=cfg.orientations,
        directions=dirs,
        distances=dist,
        valid=~lost,
        vehicle_pos=o.copy(),
        vehicle_quat=np.asarray(quat_xyzw, dtype=float).copy(),
        min_range=cfg.min_range,
        max_range=cfg.range,
        fov_deg=cfg.fov_deg,
        std=cfg.std,
    )


def lidar_directions(cfg: LidarConfig) -> np.ndarray:
    """Unit ray directions in the body frame, (n_azimuth·n_elevation, 3)."""
    a_lo, a_hi = np.radians(cfg.azimuth_deg)
    full = a_hi - a_lo >= 2.0 * np.pi - 1e-9
    az = np.linspace(a_lo, a_hi, cfg.n_azimuth, endpoint=not full and cfg.n_azimuth > 1)
    lo, hi = np.radians(cfg.elevation_deg)
    el = (
        np.array([0.5 * (lo + hi)])
        if cfg.n_elevation == 1
        else np.linspace(lo, hi, cfg.n_elevation)
    )
    A, E = np.meshgrid(az, el)
    return np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(
        -1, 3
    )


@dataclass(frozen=True)
class PointObservation:
    """Surface points seen at time t: ids (N,) int, positions (N, 3) world, ENU."""

    t: float
    ids: np.ndarray
    positions: np.ndarray


@dataclass(frozen=True)
class PoseObservation:
    """A rigid-body pose at time t (motion capture): body index, its scenario id,
    position (3,), quat_xyzw (4,), linear velocity (3,) and angular velocity (3,), world."""

    t: float
    body_index: int
    obstacle_id: str
    position: np.ndarray
    quat_xyzw: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray


@dataclass
class Observations:
    """Everything observed since the previous call, oldest first."""

    points: list = field(default_factory=list)
    poses: list = field(default_factory=list)
    lidar: list = field(default_factory=list)  # LidarScan
    depth: list = field(default_factory=list)  # LidarScan (kind "depth")
    ranges: list = field(default_factory=list)  # RangeReading (single-beam rangefinders)

    def __bool__(self) -> bool:
        return bool(self.points or self.poses or self.lidar or self.depth or self.ranges)


class VehicleSensors:
    """One vehicle's obstacle sensors; the world calls :meth:`update` every step."""

    def __init__(
        self,
        world,
        vehicle,
        cfg: ObstacleSensing,
        lidar: LidarConfig | None,
        depth=None,
        rangefinders: RangefinderConfig | None = None,
    ) -> None:
        self.world = world
        self.vehicle = vehicle
        self.cfg = cfg
        self.lidar = lidar
        self.depth = depth  # sim.depth_camera.DepthCameraConfig | None
        self._depth_period = max(1, round(1.0 / (depth.rate * world.dt))) if depth else 0
        self.rng = np.random.default_rng([int(world.seed), 7919, vehicle.index])
        dt = world.dt
        self._pose_period = max(1, round(1.0 / (cfg.pose_rate * dt)))
        self._point_period = max(1, round(1.0 / (cfg.point_rate * dt)))
        self._lidar_period = max(1, round(1.0 / (lidar.rate * dt))) if lidar else 0
        self._dirs = lidar_directions(lidar) if lidar else None
        self.rangefinders = rangefinders
        self._range_period = max(1, round(1.0 / (rangefinders.rate * dt))) if rangefinders else 0
        self._range_dirs = (
            rangefinder_directions(rangefinders.orientations) if rangefinders else None
        )
        self._k = 0
        self._buf = Observations()
        n_obs = max(1, len(world.obstacles))
        self.max_buffered = {
            "points": 64, "poses": 256 * n_obs, "lidar": 16, "depth": 16, "ranges": 64,
        }  # fmt: skip
        self.dropped = {"points": 0, "poses": 0, "lidar": 0, "depth": 0, "ranges": 0}
        # Stable point ids: point k of obstacle j is id base_j + k, in scenario order.
        self.id_base = []
        n = 0
        for ob in world.obstacles:
            self.id_base.append(n)
            n += len(ob.obstacle.body_points)
        self.n_points = n
        self._ids = np.arange(n)
        self._ids.setflags(write=False)
        has_obs = len(world.obstacles) > 0
        # Zero noise and dropout and no range sensor: every draw of ``rng`` would be
        # multiplied by 0 or compared with 0, and nothing else reads it, so the poses and
        # point scans skip the draws (the same bytes; the draws of a 386-point scan cost
        # ~20 us, a third of the sensors' work in a lockstep tick).
        self._noise_free = (
            lidar is None
            and depth is None
            and rangefinders is None
            and cfg.pose_pos_std == 0.0
            and cfg.pose_yaw_std == 0.0
            and cfg.pose_dropout == 0.0
            and cfg.point_std == 0.0
            and cfg.point_dropout == 0.0
        )
        self.active = (
            (has_obs and (cfg.poses or cfg.points))
            or lidar is not None
            or depth is not None
            or rangefinders is not None
        )

    @property
    def periods(self) -> tuple[int, ...]:
        """The step periods of this vehicle's enabled sensors: :meth:`update` does
        something only in a step whose count one of them divides (the world skips the
        call in the others and sets ``_k``)."""
        cfg = self.cfg
        out = []
        if len(self.world.obstacles):
            if cfg.poses:
                out.append(self._pose_period)
            if cfg.points:
                out.append(self._point_period)
        for cfg_, period in (
            (self.lidar, self._lidar_period),
            (self.depth, self._depth_period),
            (self.rangefinders, self._range_period),
        ):
            if cfg_ is not None:
                out.append(period)
        return tuple(sorted(set(out)))

    def take(self) -> Observations:
        out, self._buf = self._buf, Observations()
        return out

    def _push(self, kind: str, item) -> None:
        # Bounded: a world nobody reads (a benchmark, an in-process flight) must not
        # grow without limit; the oldest observations go first and are counted.
        lst = getattr(self._buf, kind)
        lst.append(item)
        cap = self.max_buffered[kind]
        if len(lst) > cap:
            del lst[0 : len(lst) - cap]
            self.dropped[kind] += 1

    def update(self, t: float) -> None:
        self._k += 1
        k = self._k
        cfg = self.cfg
        obstacles = self.world.obstacles
        if len(obstacles):
            if cfg.poses and k % self._pose_period == 0:
                self._poses(t, obstacles)
            if cfg.points and k % self._point_period == 0:
                self._points(t, obstacles)
        if self.lidar is not None and k % self._lidar_period == 0:
            self._scan(t)
        if self.depth is not None and k % self._depth_period == 0:
            self._depth(t)
        if self.rangefinders is not None and k % self._range_period == 0:
            pos, quat = self._pose_now()
            r0 = self.vehicle.airframe.collision_radius * 1.5
            reading = cast_rangefinders(
                self.world.client, t, pos, quat, self.rangefinders, self.rng, r0, self._range_dirs
            )
            self._push("ranges", reading)

    def _poses(self, t: float, obstacles) -> None:
        cfg = self.cfg
        rng = self.rng
        draw = not self._noise_free
        for ob in obstacles:
            if draw:
                u = rng.random()
                z = rng.standard_normal(4)
                if u < cfg.pose_dropout:
                    continue
            pos, yaw, vel, omega = ob.observed(t)
            if draw:
                yaw = yaw + cfg.pose_yaw_std * z[3]
                pos = pos + cfg.pose_pos_std * z[:3]
            else:
                # pos + 0.0 * z, the same floats (a -0.0 coordinate, which no motion
                # yields, comes out +0.0, as for half the draws).
                pos = pos + 0.0
            self._push(
                "poses",
                PoseObservation(
                    t=t,
                    body_index=ob.index,
                    obstacle_id=ob.obstacle.id,
                    position=pos,
                    quat_xyzw=np.array([0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)]),
                    velocity=vel.copy(),  # each observation its own arrays, as before
                    angular_velocity=omega.copy(),
                ),
            )

    def _points(self, t: float, obstacles) -> None:
        cfg = self.cfg
        rng = self.rng
        P = obstacles.points_at(t)
        ids = self._ids
        if self._noise_free:
            keep = None
        else:
            noise = rng.standard_normal(P.shape)
            keep = rng.random(len(P)) >= cfg.point_dropout
            if cfg.point_std > 0.0:
                P = P + cfg.point_std * noise
        if cfg.point_range is not None:
            near = np.linalg.norm(P - np.asarray(self.vehicle._pos), axis=1) <= cfg.point_range
            keep = near if keep is None else keep & near
        if keep is None or keep.all():
            self._push("points", PointObservation(t=t, ids=ids, positions=P))
        else:
            self._push("points", PointObservation(t=t, ids=ids[keep], positions=P[keep]))

    def _pose_now(self) -> tuple[np.ndarray, np.ndarray]:
        import pybullet as p  # noqa: PLC0415 (only the range sensors need the engine here)

        # The pose now (the vehicle's cached one is from before the last physics step).
        pos, quat = p.getBasePositionAndOrientation(
            self.vehicle.body, physicsClientId=self.world.client
        )
        return np.asarray(pos, dtype=float), np.asarray(quat, dtype=float)

    def _scan(self, t: float) -> None:
        pos, quat = self._pose_now()
        r0 = self.vehicle.airframe.collision_radius * 1.5
        self._push(
            "lidar",
            cast_lidar(self.world.client, t, pos, quat, self._dirs, self.lidar, self.rng, r0),
        )

    def _depth(self, t: float) -> None:
        from sim.depth_camera import render_depth  # noqa: PLC0415

        pos, quat = self._pose_now()
        self._push("depth", render_depth(self.world.client, t, pos, quat, self.depth, self.rng))


def body_to_world(points_body: np.ndarray, pos: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    """x_world = p + R(q) x_body for (K, 3) rows."""
    from sim.state import quat_to_matrix  # noqa: PLC0415

    R = np.array(quat_to_matrix(*quat_xyzw)).reshape(3, 3)
    return np.asarray(pos, dtype=float) + np.asarray(points_body, dtype=float) @ R.T


def cast_lidar(
    client: int,
    t: float,
    pos: np.ndarray,
    quat_xyzw: np.ndarray,
    dirs_body: np.ndarray,
    cfg: LidarConfig,
    rng,
    r0: float = 0.0,
) -> LidarScan:
    """One lidar scan from a vehicle at pose (pos, quat) at time t.

    ``rayTestBatch`` in chunks of at most 16 383 rays from the sensor's mount,
    starting ``max(r0, min_range)`` out (outside the vehicle's own shape). The
    range gets white noise ``cfg.std``; each return is lost with probability
    ``cfg.dropout``. Returns hit points in the body frame (what is reported)
    and in the world frame (the same, noisy, for convenience)."""
    import pybullet as p  # noqa: PLC0415 (only the lidar needs the engine here)

    from sim.state import quat_to_matrix  # noqa: PLC0415

    R = np.array(quat_to_matrix(*quat_xyzw)).reshape(3, 3)
    d = dirs_body @ R.T
    mount = np.asarray(cfg.mount, dtype=float)
    o = np.asarray(pos, dtype=float) + R @ mount
    r_start = max(r0, cfg.min_range)
    start = o + r_start * d
    end = o + cfg.range * d
    ids_all, frac_all = [], []
    for a in range(0, len(d), MAX_RAYS_PER_BATCH):
        res = p.rayTestBatch(
            start[a : a + MAX_RAYS_PER_BATCH].tolist(),
            end[a : a + MAX_RAYS_PER_BATCH].tolist(),
            physicsClientId=client,
        )
        ids_all += [r[0] for r in res]
        frac_all += [r[2] for r in res]
    body = np.asarray(ids_all, dtype=int)
    hit = body >= 0
    if cfg.dropout > 0.0:
        hit &= rng.random(len(body)) >= cfg.dropout
    frac = np.asarray(frac_all, dtype=float)[hit]
    rng_ = r_start + frac * (cfg.range - r_start)
    if cfg.std > 0.0 and len(rng_):
        rng_ = rng_ + cfg.std * rng.standard_normal(len(rng_))
    pb = mount + rng_[:, None] * dirs_body[hit]
    hits = o + rng_[:, None] * d[hit]
    return LidarScan(
        t=t,
        origin=o,
        hits=hits,
        body_ids=body[hit],
        points_body=pb,
        vehicle_pos=np.asarray(pos, dtype=float).copy(),
        vehicle_quat=np.asarray(quat_xyzw, dtype=float).copy(),
        max_range=cfg.range,
        kind="lidar",
    )


def lidar_scan(
    client: int, vehicle, dirs_body: np.ndarray, cfg: LidarConfig, rng
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hit points (K, 3), world, hit body ids (K,) and the origin (3,) of rays cast from
    the vehicle (its pose now)."""
    import pybullet as p  # noqa: PLC0415

    pos, quat = p.getBasePositionAndOrientation(vehicle.body, physicsClientId=client)
    r0 = vehicle.airframe.collision_radius * 1.5
    scan = cast_lidar(client, 0.0, np.asarray(pos), np.asarray(quat), dirs_body, cfg, rng, r0)
    return scan.hits, scan.body_ids, scan.origin


def sector_distances(points_body: np.ndarray, max_range: float) -> np.ndarray:
    """Body-frame (FLU) horizontal returns -> the 72 OBSTACLE_DISTANCE distances (cm).

    Sector i is centred on the clockwise angle 5 i degrees from the nose and holds
    the smallest range in it; ``max_distance + 1`` where nothing returned (the
    sensor looked and saw nothing, PX4's and ArduPilot's convention)."""
    max_cm = min(int(round(max_range * 100)), 0xFFFE - 1)
    d = np.full(N_SECTORS, max_cm + 1, dtype=np.int64)
    if len(points_body):
        x, y = points_body[:, 0], points_body[:, 1]
        r = np.hypot(x, y)
        cw = np.degrees(-np.arctan2(y, x)) % 360.0
        i = np.round(cw / (360.0 / N_SECTORS)).astype(int) % N_SECTORS
        np.minimum.at(d, i, np.clip(np.round(r * 100).astype(np.int64), 0, max_cm))
    return d
