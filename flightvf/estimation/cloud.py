"""Anonymous point clouds -> obstacle points with velocities (lidar, depth camera, sectors).

A range sensor returns anonymous points, re-sampled every scan, only on the near
side, from a moving vehicle. :class:`CloudTracker` turns a sequence of such scans
(already in the world frame, see :func:`scan_to_world`) into points o_i and
velocities ȯ_i for the field:

1. **Validate** (counted as the point tracker counts): non-finite or out-of-range
   returns are refused one by one; a scan older than the last one
   (``out_of_order``) or at the same time (``duplicate_timestamp``) is refused whole.
2. **Downsample** on a voxel grid of edge ``voxel``: one point (the mean) per voxel.
3. **Segment**: grid cells of edge ``cluster_distance`` that share a face, edge or
   corner are one cluster (connected components, ``scipy.sparse.csgraph``); a
   cluster with fewer than ``min_points`` returns is ``clutter``.
4. **Associate** clusters with tracks: each track predicts its centroid to the scan
   time; the cost is the squared Mahalanobis distance d² = eᵀ S⁻¹ e of the centroid
   innovation e, S = P_pp + s² I (P_pp the track's position covariance, s the
   centroid's own uncertainty: visibility changes move the centroid of what is seen,
   by up to ``gate_floor`` plus a third of the cluster's extent). Pairs beyond the
   χ²_n quantile ``gate_probability`` are impossible; the rest go to the optimal
   assignment (``scipy.optimize.linear_sum_assignment``). A cluster near a track
   but outside its gate is counted as ``gated`` and starts a track of its own.
5. **Measure** each matched track's motion by aligning its recent points (its
   model, predicted to the scan time) with the new cluster: ICP, point to point,
   about the vertical axis (yaw) and in translation, trimmed. The aligned reference
   point is the position measurement z_p of a constant-velocity Kalman filter
   (``filterpy.kalman.KalmanFilter``, state x = [p, v], F = [[I, dt I], [0, I]],
   Q = q [[dt³/3, dt²/2], [dt²/2, dt]] ⊗ I, H = [I 0], R = σ² I); the aligned yaw is
   the measurement of a second, scalar filter on [ψ, ω] (same model, q_yaw, σ_yaw),
   **only where the shape allows it**: a cluster whose horizontal outline is a
   circle (fit residual below ``round_tolerance`` of its radius) has no observable
   yaw, and its ω stays 0. If ICP fails (too few pairs) the centroid shift is the
   measurement, with a larger R. A measurement that would give the track a speed
   above ``max_speed`` is refused (``speed_gated``): no obstacle moves that fast, the
   association is wrong (a long cluster's wide gate took in another object, 1.3 m
   away in 0.1 s: 13 m/s, and a margin of 30 m that switched the obstacle field off).
   The track keeps its prediction and the cluster starts a track of its own.
6. **Every point of a cluster gets its velocity** ȯ = v + ω e_z × (o − p).
   A track slower than ``static_speed`` (and turning slower than
   ``static_yaw_rate``) is **static** and reports ȯ = 0 exactly: the static
   background (walls, parked objects) is static, not jittering with the noise.
7. **Out of view is not gone**: with ``update(..., sees=...)`` (the sensor's field
   of view and range this scan) a track the sensor did not look at is kept for
   ``max_unseen`` s (extrapolated for ``max_silence``, then held) instead of being
   dropped after ``max_silence``: a forward camera turning away from an obstacle
   must not delete it from the field.
8. **Unseen parts stay**: a track keeps the points it saw over the last
   ``keep_points`` s in its own frame (voxelised, newest per voxel) and reports them
   all, moved with its estimated motion; a track that sees nothing coasts for
   ``max_silence`` s with its points. So a scan that misses part of an obstacle
   (occlusion, dropouts, field of view) removes no point from what the field sees
   and cannot make D^h larger: the reported set contains the current scan's points.

2-D (x, y) and 3-D (x, y, z, z up) clouds.

How it is computed: the per-point and per-pair work is compiled (numba), one
module per step: :mod:`.cloud_grid` (voxels, connected cells), :mod:`.cloud_assign`
(gating costs), :mod:`.cloud_align` (ICP, chamfer cost, roundness, model update)
on the uniform grid of :mod:`.cloud_nn` (exact nearest neighbours), and
:mod:`.cloud_kalman` (filterpy's CV predict and update equations, in place on the
tracks' filterpy ``KalmanFilter`` state). The assignment stays scipy's. The
previous numpy/scipy implementation is kept as :mod:`.cloud_reference`; the two give
the same clusters, tracks and velocities up to rounding (``tests/test_cloud_fast.py``)
and ``bench/bench_cloud.py`` measures both in the same run. The kernels are compiled
(or loaded from the on-disk cache) when the first tracker is built, never inside
``update``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from . import (
    cloud_align,
    cloud_assign,
    cloud_grid,
    cloud_kalman,
    cloud_measure,
    cloud_nn,
    cloud_random,
)
from .tracker import ObstacleEstimate

__all__ = [
    "CLOUD_REASONS",
    "CloudTrackerConfig",
    "CloudTracker",
    "CloudTrack",
    "CloudUpdateReport",
    "scan_to_world",
    "sectors_to_points",
    "voxel_downsample",
    "cluster_cells",
    "warm_up",
]

CLOUD_REASONS = (
    "non_finite",
    "non_finite_time",
    "out_of_range",
    "out_of_order",
    "duplicate_timestamp",
    "clutter",
    "gated",
    "speed_gated",
)


@dataclass(frozen=True)
class CloudTrackerConfig:
    """Settings of :class:`CloudTracker`, validated in one place (``ValueError`` names
    the field). Lengths in m, times in s, q in m²/s³ (rad²/s³ for q_yaw)."""

    dimension: int = 3
    voxel: float = 0.05
    cluster_distance: float = 0.25
    min_points: int = 2
    q: float = 0.5
    sigma: float = 0.03
    q_yaw: float = 1.0
    sigma_yaw: float = 0.03
    yaw_rate: bool = True
    round_tolerance: float = 0.08
    gate_probability: float = 0.9999
    gate_floor: float = 0.1
    sigma_v0: float = 2.0
    sigma_w0: float = 1.0
    max_silence: float = 0.5
    max_unseen: float = 5.0
    keep_points: float = 0.5
    static_speed: float = 0.08
    static_yaw_rate: float = 0.1
    icp_iterations: int = 4
    icp_max_points: int = 150
    # The alias re-start (step 5) runs when ICP and the centroid shift disagree by more
    # than this many voxels. Half a voxel (2.5 cm) fired on ~45 % of the matched tracks
    # of re-sampled scans (their centroids jitter by ~2.4 cm a scan) and won once in
    # ~140 re-starts; the lattice aliases it is for (1° beams on a face at 1.5–3.2 m) are
    # still corrected at one voxel (tests/test_estimation_cloud.py, the beam lattice).
    realign_threshold: float = 1.0
    max_speed: float = 10.0
    max_abs_position: float = 1e6
    seed: int = 0

    def __post_init__(self) -> None:
        if self.dimension not in (2, 3):
            raise ValueError(f"dimension: must be 2 or 3, got {self.dimension!r}")
        for k in ("voxel", "cluster_distance", "q", "sigma", "q_yaw", "sigma_yaw",
                  "sigma_v0", "sigma_w0", "max_silence", "max_unseen",
                  "max_abs_position"):  # fmt: skip
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{k}: must be a finite number > 0, got {v!r}")
        for k in ("keep_points", "static_speed", "static_yaw_rate", "gate_floor",
                  "round_tolerance", "realign_threshold"):  # fmt: skip
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{k}: must be a finite number >= 0, got {v!r}")
        if not (isinstance(self.max_speed, (int, float)) and self.max_speed > 0):
            raise ValueError(
                f"max_speed: must be a number > 0 (inf: no limit), got {self.max_speed!r}"
            )
        if not 0.0 < self.gate_probability < 1.0:
            raise ValueError(f"gate_probability: must be in (0, 1), got {self.gate_probability}")
        if self.min_points < 1 or self.icp_iterations < 0 or self.icp_max_points < 3:
            raise ValueError("min_points >= 1, icp_iterations >= 0, icp_max_points >= 3")
        if self.voxel > self.cluster_distance:
            raise ValueError(
                f"voxel: must be <= cluster_distance ({self.cluster_distance}), got {self.voxel}"
            )


@dataclass
class CloudUpdateReport:
    """What one scan did: points used, clusters, matched/created tracks, refusals."""

    accepted: int = 0
    clusters: int = 0
    matched: int = 0
    created: list[int] = field(default_factory=list)
    rejected: dict[str, int] = field(default_factory=dict)


def scan_to_world(points_body: np.ndarray, pos: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    """Body-frame returns (K, 3) to world: x = p + R(q) x_b, with the vehicle's pose at
    the scan time (position (3,), unit quaternion x, y, z, w)."""
    x, y, z, w = (float(c) for c in quat_xyzw)
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    return np.asarray(pos, dtype=float) + np.asarray(points_body, dtype=float).reshape(-1, 3) @ R.T


def sectors_to_points(
    distances_cm: np.ndarray,
    increment_deg: float,
    angle_offset_deg: float,
    min_cm: int,
    max_cm: int,
) -> np.ndarray:
    """OBSTACLE_DISTANCE (MAV_FRAME_BODY_FRD) to 2-D points in the body frame FLU, (K, 2).

    Sector i is centred on the clockwise angle angle_offset + i·increment from the
    nose; its value in cm is a return at that distance, ``max_cm + 1`` no obstacle,
    UINT16_MAX unknown; values below ``min_cm`` are not measurements."""
    d = np.asarray(distances_cm, dtype=np.int64)
    i = np.flatnonzero((d >= min_cm) & (d <= max_cm))
    theta_cw = np.radians(angle_offset_deg + increment_deg * i)
    r = d[i] * 0.01
    return np.stack([r * np.cos(theta_cw), -r * np.sin(theta_cw)], axis=1)


def voxel_downsample(P: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """The mean point of each occupied voxel (V, n), in flat-key order, and the voxel
    of each input row (K,)."""
    P = np.ascontiguousarray(P, dtype=float)
    if len(P) == 0:
        return np.zeros((0, P.shape[1])), np.zeros(0, dtype=np.int64)
    return cloud_grid.voxel_means(P, float(voxel))


def cluster_cells(P: np.ndarray, size: float) -> tuple[np.ndarray, int]:
    """Connected components of the grid cells of edge ``size`` occupied by P (K, n):
    cells touching by a face, edge or corner are connected. Returns a label per row
    (numbered in the order of each cluster's first cell) and the number of clusters."""
    P = np.ascontiguousarray(P, dtype=float)
    lab, m = cloud_grid.cell_labels(P, float(size), _OFFSETS[P.shape[1]])
    return lab, int(m)


_OFFSETS = {n: cloud_grid.neighbour_offsets(n) for n in (2, 3)}
_FLAG_STATS = (
    (cloud_measure.FALLBACK, "icp_fallback"),
    (cloud_measure.REALIGNED, "icp_realigned"),
    (cloud_measure.YAW_GATED, "yaw_gated"),
)
_WARM = False


def warm_up() -> None:
    """Compile every kernel for the argument types ``update`` passes (or load it from
    numba's on-disk cache), once per process: a first call inside a control loop
    would otherwise cost seconds. Called by :class:`CloudTracker`'s constructor."""
    global _WARM
    if _WARM:
        return
    rng = np.random.default_rng(0)
    for n in (2, 3):
        cfg = CloudTrackerConfig(dimension=n, voxel=0.05, cluster_distance=0.25)
        tr = CloudTracker.__new__(CloudTracker)
        tr._setup(cfg)
        box = rng.uniform(-0.3, 0.3, (60, n)) + 2.0
        for k in range(4):  # create, match, measure with yaw (an elongated box)
            P = box * np.r_[1.0, 0.3, np.ones(n - 2)] + 0.05 * k
            tr.update(0.1 * k, P)
        V = np.ascontiguousarray(box)
        c = V[0].copy()
        cloud_align.fit_costs(V, V, c, c, 0.0, c, 0.0, 0.1)
        cloud_align.second_start_wins(V, V, c, c, 0.0, c, 0.0, 0.1)
        st = cloud_random.load_state(np.random.default_rng(0))
        for yaw in (False, True):
            cloud_measure.measure(
                np.zeros(2 * n), np.eye(2 * n), np.zeros(2), np.eye(2), V, np.zeros(len(V)),
                0.0, c, 0.3, V + 0.1, c, st, yaw, 0.08, 0.03, 0.03, 0.1, 0.05, 4, 150, 15.0,
                0.05, 0.1, 0.5,
            )  # fmt: skip
            cloud_measure.predict_measure(
                np.zeros(2 * n), np.eye(2 * n), np.zeros(2), np.eye(2), V, np.zeros(len(V)),
                0.0, c, 0.3, V + 0.1, c, st, yaw, 0.08, 0.03, 0.03, 0.1, 0.05, 4, 150, 15.0,
                0.05, 0.1, 0.5, 0.1, 0.5, 1.0, 10.0,
            )  # fmt: skip
        cloud_nn.min_distance_grid(V, cloud_nn.build(V, 0.1), 0.1)
        cloud_assign.fragment_distance(V, V, c, 0.0, 0.3, 0.3)
        b = np.array([0, len(V)])
        cloud_assign.fragment_owners(V, b[:1], b[1:], b[:1], V, b[:1], b[1:], V[:1], c[:1], 0.3)
        X = np.zeros((1, 2 * n, 1))
        cloud_assign.track_gate_costs(
            X, np.eye(2 * n)[None], np.zeros(1), V[:1], np.ones(1), V[:1], np.ones(1), 0.1,
            1e-4, 11.0, 0.25,
        )  # fmt: skip
        cloud_kalman.cv_predict(np.zeros(2), np.eye(2), 0.1, 1.0)
        cloud_kalman.position_update(np.zeros(2), np.eye(2), np.zeros(1), 1.0)
        cloud_kalman.cv_predict(np.zeros(2 * n), np.eye(2 * n), 0.1, 1.0)
        cloud_kalman.track_predict(
            np.zeros(2 * n), np.eye(2 * n), np.zeros(2), np.eye(2), 0.1, 1.0, 1.0
        )
        cloud_kalman.position_update(np.zeros(2 * n), np.eye(2 * n), np.zeros(n), 1.0)
        voxel_downsample(V, 0.05)
        cluster_cells(V, 0.25)
        cloud_grid.segment_kept(V, 0.05, 0.25, _OFFSETS[n], 2)
        cloud_grid.valid_rows(V, 1e6)
    _WARM = True


def _rot(psi: float, n: int) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    if n == 2:
        return np.array([[c, -s], [s, c]])
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _cv_filter(n: int, x0: np.ndarray, P0: np.ndarray) -> KalmanFilter:
    kf = KalmanFilter(dim_x=2 * n, dim_z=n)
    kf.x = x0.reshape(-1, 1).astype(float)
    kf.P = P0.astype(float)
    kf.H = np.hstack([np.eye(n), np.zeros((n, n))])
    return kf


def _cv_FQ(n: int, dt: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of the continuous white-noise-acceleration model:
    F = [[I, dt I], [0, I]], Q = q [[dt³/3 I, dt²/2 I], [dt²/2 I, dt I]]."""
    I = np.eye(n)
    F = np.eye(2 * n)
    F[:n, n:] = dt * I
    Q = np.empty((2 * n, 2 * n))
    Q[:n, :n] = (q * dt**3 / 3.0) * I
    Q[:n, n:] = Q[n:, :n] = (q * dt**2 / 2.0) * I
    Q[n:, n:] = (q * dt) * I
    return F, Q


class CloudTrack:
    """One cluster track: a filterpy CV filter on its reference point p, a scalar
    filterpy CV filter on its yaw ψ, and its model points in its own frame
    (rel = R(ψ)ᵀ (o − p)) with the time each was last seen.

    The filters' state (``kf.x``, ``kf.P``, ``yaw.x``, ``yaw.P``) is filterpy's; their
    predict and update are evaluated by :mod:`.cloud_kalman` (the same equations)."""

    def __init__(self, tid: int, t: float, pts: np.ndarray, cfg: CloudTrackerConfig) -> None:
        n = cfg.dimension
        self.id = tid
        self.n = n
        c = pts.mean(axis=0)
        P0 = np.diag([cfg.sigma**2] * n + [cfg.sigma_v0**2] * n)
        self.kf = _cv_filter(n, np.concatenate([c, np.zeros(n)]), P0)
        self.yaw = KalmanFilter(dim_x=2, dim_z=1)
        self.yaw.x = np.zeros((2, 1))
        self.yaw.P = np.diag([1e-12, cfg.sigma_w0**2])
        self.yaw.H = np.array([[1.0, 0.0]])
        self.yaw_observable = False
        self.t = t  # time of the filters' state
        self.last_seen = t
        self.created = t
        self.hits = 1
        self.centroid_offset = np.zeros(n)  # last measured centroid - p, in the track frame
        self.rel = np.ascontiguousarray(pts - c)
        self.rel_t = np.full(len(pts), float(t))
        self.extent = float(np.max(np.linalg.norm(pts - c, axis=1))) if len(pts) else 0.0
        self.out_of_view = False
        self._views = (self.kf.x, self.yaw.x, self.kf.x.reshape(-1), self.yaw.x.reshape(-1))

    def __getstate__(self) -> dict:
        # the views are views only in this process's memory: a copy (deepcopy, pickle)
        # would make them arrays of their own, and the kernels would move those
        state = self.__dict__.copy()
        del state["_views"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._views = (self.kf.x, self.yaw.x, self.kf.x.reshape(-1), self.yaw.x.reshape(-1))

    def flat_states(self) -> tuple[np.ndarray, np.ndarray]:
        """Flat views (2n,), (2,) of ``kf.x`` and ``yaw.x`` for the in-place kernels
        (re-made if someone assigned a new array to either)."""
        kx, yx, fx, fy = self._views
        if kx is not self.kf.x or yx is not self.yaw.x:
            self.kf.x = np.ascontiguousarray(self.kf.x, dtype=float).reshape(-1, 1)
            self.yaw.x = np.ascontiguousarray(self.yaw.x, dtype=float).reshape(-1, 1)
            kx, yx = self.kf.x, self.yaw.x
            self._views = (kx, yx, kx.reshape(-1), yx.reshape(-1))
            fx, fy = self._views[2], self._views[3]
        return fx, fy

    # -- state
    @property
    def p(self) -> np.ndarray:
        return self.kf.x[: self.n, 0]

    @property
    def v(self) -> np.ndarray:
        return self.kf.x[self.n :, 0]

    @property
    def psi(self) -> float:
        return float(self.yaw.x[0, 0])

    @property
    def omega(self) -> float:
        return float(self.yaw.x[1, 0])

    def predict(self, t: float, cfg: CloudTrackerConfig) -> None:
        """Both filters forward to t (nothing if t is not later than their state)."""
        dt = t - self.t
        if dt <= 0.0:
            return
        fx, fy = self.flat_states()
        qy = float(cfg.q_yaw) if self.yaw_observable else 1e-12
        cloud_kalman.track_predict(fx, self.kf.P, fy, self.yaw.P, dt, float(cfg.q), qy)
        self.t = t

    def state_at(self, t: float, cfg: CloudTrackerConfig):
        """(p, v, ψ, ω, P) extrapolated to t without changing the track."""
        dt = max(t - self.t, 0.0)
        F, Q = _cv_FQ(self.n, dt, cfg.q)
        x = F @ self.kf.x[:, 0]
        P = F @ self.kf.P @ F.T + Q
        n = self.n
        return x[:n], x[n:], self.psi + dt * self.omega, self.omega, P

    def is_static(self, cfg: CloudTrackerConfig) -> bool:
        """Speed below ``static_speed`` and yaw rate below ``static_yaw_rate`` (after 3
        scans). Not "within noise of zero": a noisy track of a moving object must keep
        its velocity (calling it static drops the feed-forward, the unsafe side)."""
        slow = float(np.linalg.norm(self.v)) < cfg.static_speed
        still = abs(self.omega) < cfg.static_yaw_rate
        return slow and still and self.hits >= 3

    def world_points(self, p: np.ndarray, psi: float) -> np.ndarray:
        return p + self.rel @ _rot(psi, self.n).T


class CloudTracker:
    """Tracks of anonymous clusters; ``update(t, points)`` per scan, ``estimate(t)``."""

    def __init__(self, config: CloudTrackerConfig | None = None, **overrides) -> None:
        if config is None:
            config = CloudTrackerConfig(**overrides)
        elif overrides:
            from dataclasses import replace  # noqa: PLC0415

            config = replace(config, **overrides)
        warm_up()  # before any state: the warm-up runs throw-away trackers
        self._setup(config)

    def _setup(self, config: CloudTrackerConfig) -> None:
        self.cfg = config
        self.tracks: list[CloudTrack] = []
        self.t_last: float | None = None
        self._next_id = 0
        self.stats: dict[str, int] = {r: 0 for r in CLOUD_REASONS}
        self.stats.update(
            scans=0,
            accepted=0,
            created=0,
            dropped=0,
            matched=0,
            icp_fallback=0,
            icp_realigned=0,
            yaw_gated=0,
            fragments=0,
            peak_tracks=0,  # most tracks alive after a scan: ghosts, not re-acquisitions
        )
        self._gate = float(chi2.ppf(config.gate_probability, config.dimension))
        self._gate1 = float(chi2.ppf(config.gate_probability, 1))
        self.rng = np.random.default_rng(config.seed)
        # floats once: an int in the config (voxel = 1) must not compile another kernel
        self._voxel = float(config.voxel)
        self._cd = float(config.cluster_distance)
        self._horizon = float(max(config.keep_points, 0.0))
        self._max_speed = float(config.max_speed)
        c = config  # the measurement's settings, typed once (a bool, floats, ints)
        self._measure_cfg = (
            bool(c.yaw_rate), float(c.round_tolerance), float(c.sigma), float(c.sigma_yaw),
            float(c.gate_floor), self._voxel, int(c.icp_iterations), int(c.icp_max_points),
            self._gate1, float(c.realign_threshold) * self._voxel,
        )  # fmt: skip

    # ------------------------------------------------------------------ update
    def update(self, t: float, points: np.ndarray, sees=None) -> CloudUpdateReport:
        """One scan at time t: world-frame returns (K, n).

        ``sees(points (K, n)) -> bool (K,)``, if given, says which world points the
        sensor looked at this scan (field of view and range). A track the sensor did
        not look at is *out of view*, not missing: it is kept for ``max_unseen`` s
        instead of ``max_silence`` (its points extrapolated for at most
        ``max_silence``, then held), so turning the sensor away does not delete an
        obstacle from the field."""
        cfg = self.cfg
        n = cfg.dimension
        rep = CloudUpdateReport()
        P = np.asarray(points, dtype=float).reshape(-1, n)
        if not math.isfinite(t):
            self._refuse(rep, "non_finite_time", len(P))
            return rep
        if self.t_last is not None and t <= self.t_last:
            self._refuse(rep, "duplicate_timestamp" if t == self.t_last else "out_of_order", len(P))
            return rep
        P = np.ascontiguousarray(P)
        finite, inside = cloud_grid.valid_rows(P, float(cfg.max_abs_position))
        nf, ni = len(P) - int(np.count_nonzero(finite)), len(P) - int(np.count_nonzero(inside))
        if nf:
            self._refuse(rep, "non_finite", nf)
        if ni:
            self._refuse(rep, "out_of_range", ni)
        if nf or ni:
            P = np.ascontiguousarray(P[finite & inside])
        t = float(t)
        self.t_last = t
        self.stats["scans"] += 1
        for tr in self.tracks:
            # extrapolated at most max_silence past its last measurement, then held
            tr.predict(min(t, tr.last_seen + cfg.max_silence), cfg)
        clusters, cent, ext = self._segment(P, rep)
        rep.clusters = len(clusters)
        matched = self._associate(t, clusters, cent, ext, rep)
        for j, V in enumerate(clusters):
            if j not in matched:
                tr = CloudTrack(self._next_id, t, V, cfg)
                self._next_id += 1
                self.tracks.append(tr)
                rep.created.append(tr.id)
                self.stats["created"] += 1
        # drop silent tracks (old model points went in cloud_align.update_model)
        keep = []
        for tr in self.tracks:
            if tr.last_seen != t and sees is not None:
                p, _, psi, _, _ = tr.state_at(min(t, tr.last_seen + cfg.max_silence), cfg)
                tr.out_of_view = not bool(np.any(sees(tr.world_points(p, psi))))
            elif tr.last_seen == t:
                tr.out_of_view = False
            limit = cfg.max_unseen if tr.out_of_view else cfg.max_silence
            if t - tr.last_seen > limit:
                self.stats["dropped"] += 1
                continue
            keep.append(tr)
        self.tracks = keep
        self.stats["peak_tracks"] = max(self.stats["peak_tracks"], len(keep))
        rep.accepted = len(P)
        self.stats["accepted"] += len(P)
        return rep

    def _refuse(self, rep: CloudUpdateReport, reason: str, k: int) -> None:
        if k:
            self.stats[reason] += k
            rep.rejected[reason] = rep.rejected.get(reason, 0) + k

    def _segment(self, P: np.ndarray, rep: CloudUpdateReport):
        """Clusters of at least ``min_points`` returns (voxel means), their centroids
        and extents; smaller ones counted as clutter."""
        cfg = self.cfg
        n = cfg.dimension
        if len(P) == 0:
            return [], np.zeros((0, n)), np.zeros(0)
        V, lo, hi, cent, ext, clutter = cloud_grid.segment_kept(
            P, self._voxel, self._cd, _OFFSETS[n], int(cfg.min_points)
        )
        self._refuse(rep, "clutter", int(clutter))
        self._seg = (V, lo, hi)  # for the fragments' kernel
        clusters = [V[a:b] for a, b in zip(lo.tolist(), hi.tolist())]
        return clusters, cent, ext

    def _associate(self, t: float, clusters, cent, ext, rep: CloudUpdateReport) -> set[int]:
        cfg = self.cfg
        T, C = len(self.tracks), len(clusters)
        if T == 0 or C == 0:
            return set()
        # the tracks' states gathered in a few array calls: per-element numpy indexing
        # in a loop over the tracks cost more than the gating itself
        tracks = self.tracks
        X = np.array([tr.kf.x for tr in tracks], dtype=float)
        Pf = np.array([tr.kf.P for tr in tracks], dtype=float)
        psi = np.array([tr.yaw.x[0, 0] for tr in tracks], dtype=float)
        o = np.array([tr.centroid_offset for tr in tracks], dtype=float)
        ext_t = np.array([tr.extent for tr in tracks], dtype=float)
        cost, near = cloud_assign.track_gate_costs(
            X, Pf, psi, o, ext_t, cent, ext, float(cfg.gate_floor), float(cfg.sigma) ** 2,
            self._gate, self._cd,
        )  # fmt: skip
        big = 1e12
        fin = np.isfinite(cost)
        rows, cols = linear_sum_assignment(np.where(fin, cost, big))
        ok = fin[rows, cols].tolist()
        pairs = {i: [j] for i, j, k in zip(rows.tolist(), cols.tolist(), ok) if k}
        matched = {j for js in pairs.values() for j in js}
        # A fragment of a matched track's object (the cluster split by dropouts or an
        # occlusion) is measured with it rather than starting a ghost track.
        if pairs and len(matched) < C:
            self._fragments(len(clusters), pairs, matched, X, psi)
        # the generator's state into the kernels and back: the subsets ICP draws are
        # numpy's own (rng.integers), in the reference's order
        self._st = cloud_random.load_state(self.rng)
        for i, js in pairs.items():
            V = clusters[js[0]] if len(js) == 1 else np.concatenate([clusters[j] for j in js])
            c = cent[js[0]] if len(js) == 1 else V.mean(axis=0)
            if not self._measure(self.tracks[i], t, V, c):
                matched.difference_update(js)  # each a track of its own (below)
                self._refuse(rep, "speed_gated", 1)
                continue
            rep.matched += 1
            self.stats["matched"] += 1
        cloud_random.store_state(self.rng, self._st)
        for j in np.flatnonzero(near.any(axis=0)).tolist():
            if j not in matched:
                self._refuse(rep, "gated", 1)
        return matched

    def _fragments(self, C: int, pairs: dict[int, list[int]], matched: set[int], X, psi) -> None:
        """Each unmatched cluster (of the C) closer than 1.5 cluster_distance to a matched
        track's points joins the nearest such track (the first on ties, in track order);
        X, ψ: the tracks' states, stacked."""
        gap0 = 1.5 * self.cfg.cluster_distance
        todo = np.array([j for j in range(C) if j not in matched], dtype=np.int64)
        owners = list(pairs)
        rels = [self.tracks[i].rel for i in owners]
        lens = np.array([len(r) for r in rels], dtype=np.int64)
        hi = np.cumsum(lens)
        idx = np.array(owners)
        V, lo_c, hi_c = self._seg
        best = cloud_assign.fragment_owners(
            V, lo_c, hi_c, todo, np.concatenate(rels), hi - lens,
            hi, np.ascontiguousarray(X[idx, : self.cfg.dimension, 0]), psi[idx], gap0,
        )  # fmt: skip
        for j, b in zip(todo.tolist(), best.tolist()):
            if b >= 0:
                pairs[owners[b]].append(j)
                matched.add(j)
                self.stats["fragments"] += 1

    def _measure(self, tr: CloudTrack, t: float, V: np.ndarray, cV: np.ndarray) -> bool:
        """Steps 5 and 6 for one matched track and its cluster V (centroid cV): one
        compiled call (:func:`.cloud_measure.predict_measure`), drawing from ``self._st``.
        False (the track left at its prediction) when the measured motion would be
        faster than ``max_speed``."""
        cfg = self.cfg
        fx, fy = tr.flat_states()
        dt = t - tr.t  # a held (long unseen) track resumes from its hold
        qy = float(cfg.q_yaw) if tr.yaw_observable else 1e-12
        rel, rel_t, co, extent, flags = cloud_measure.predict_measure(
            fx, tr.kf.P, fy, tr.yaw.P,
            tr.rel, tr.rel_t, float(tr.last_seen), tr.centroid_offset, float(tr.extent),
            V, cV, self._st, *self._measure_cfg, t, self._horizon, dt, float(cfg.q), qy,
            self._max_speed,
        )  # fmt: skip
        if flags & cloud_measure.SPEED_GATED:
            return False  # the kernel left the filters as they were before the prediction
        if dt > 0.0:
            tr.t = t
        tr.yaw_observable = bool(flags & cloud_measure.YAW_OBSERVABLE)
        for bit, name in _FLAG_STATS:
            if flags & bit:
                self.stats[name] += 1
        tr.rel, tr.rel_t, tr.centroid_offset, tr.extent = rel, rel_t, co, float(extent)
        tr.last_seen = t
        tr.hits += 1
        return True

    # ---------------------------------------------------------------- estimate
    def estimate(self, t: float, with_cov: bool = False) -> ObstacleEstimate:
        """Every track's points at t with their velocities (ȯ = v + ω e_z × (o − p);
        0 for static tracks), ages and (optionally) the [o, ȯ] covariance of the track."""
        return estimate_tracks(self.tracks, self.cfg, t, with_cov)

    def track_ages(self, t: float) -> dict[int, float]:
        return {tr.id: max(t - tr.last_seen, 0.0) for tr in self.tracks}


def estimate_tracks(tracks, cfg: CloudTrackerConfig, t: float, with_cov: bool) -> ObstacleEstimate:
    """:meth:`CloudTracker.estimate` for any tracks with ``state_at``, ``world_points`` and
    ``is_static`` (the compiled tracker's and the reference's alike)."""
    n = cfg.dimension
    pts, vel, ages, ids, covs = [], [], [], [], []
    for tr in tracks:
        # extrapolate at most max_silence past the last measurement, then hold
        p, v, psi, w, P = tr.state_at(min(t, tr.last_seen + cfg.max_silence), cfg)
        o = tr.world_points(p, psi)
        if tr.is_static(cfg):
            ov = np.zeros_like(o)
        else:
            r = o - p
            ov = np.tile(v, (len(o), 1))
            if tr.yaw_observable:
                ov[:, 0] -= w * r[:, 1]
                ov[:, 1] += w * r[:, 0]
        pts.append(o)
        vel.append(ov)
        ages.append(np.full(len(o), max(t - tr.last_seen, 0.0)))
        ids += [tr.id] * len(o)
        if with_cov:
            covs.append(np.broadcast_to(P, (len(o), 2 * n, 2 * n)))
    if not pts:
        z = np.zeros((0, n))
        return ObstacleEstimate(z, z.copy(), np.zeros((0, 2 * n, 2 * n)) if with_cov else None,
                                np.zeros(0), [], t)  # fmt: skip
    return ObstacleEstimate(
        np.concatenate(pts),
        np.concatenate(vel),
        np.concatenate(covs) if with_cov else None,
        np.concatenate(ages),
        ids,
        t,
    )
