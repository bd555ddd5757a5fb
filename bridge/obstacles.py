"""Obstacles plugin: MAVLink observations -> ``ObstacleTracker`` -> obstacle points for F.

Observations come from an obstacle component (system 200 by default,
docs/ARCHITECTURE.md §8), in the vehicle's MAV_FRAME_LOCAL_NED:

- ``OBSTACLE_DISTANCE_3D`` from component 196: one surface point per message,
  ``obstacle_id`` its stable id, ``time_boot_ms`` the measurement time;
- ``ODOMETRY`` from component 25 + b (MAV_COMP_ID_USER1 + b): the pose (and twist)
  of rigid body b, the
  b-th obstacle of the scenario, whose surface samples the tracker moves with
  the estimated pose (o = c + R r, ȯ = v + ω × R r).

Positions become world coordinates here (frames.ned_to_enu + the local
frame's world origin); a 2-D mission keeps x, y. Points of one timestamp are
handed to the tracker as one batch. The same observation arriving on several
vehicles' links is taken once.

Anonymous range-sensor returns (``OBSTACLE_DISTANCE`` sectors, ``OBSTACLE_DISTANCE_3D``
with ``obstacle_id`` = UINT16_MAX in body FRD, single-beam ``DISTANCE_SENSOR``
rangefinders) go to :class:`CloudObstacles` (the anonymous-cloud tracker,
``flightvf.estimation.cloud``).

Four sources share one interface, ``estimate(t) -> (points, velocities, age)``:
:class:`MavlinkObstacles`, :class:`CloudObstacles`, :class:`StaticObstacles` (a known
list, exact), :class:`NoObstacles`.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable

import numpy as np

from bridge.connection import Link, mavlink
from flightvf.frames import ned_to_enu, quat_ned_frd_to_enu_flu, swap_enu_ned
from flightvf.geometry import Obstacle

POINT_COMPONENT = mavlink.MAV_COMP_ID_OBSTACLE_AVOIDANCE  # 196


class NoObstacles:
    """No obstacles: F = Φ."""

    expected = False
    # Each estimated point's position covariance (N, n, n) for the last estimate, or None
    # where the source knows none (the vehicle margin adds its 3σ along the line of sight).
    position_cov: np.ndarray | None = None

    def __init__(self, n: int) -> None:
        self.n = n

    def estimate(self, t: float) -> tuple[np.ndarray, np.ndarray, float]:
        return np.zeros((0, self.n)), np.zeros((0, self.n)), 0.0

    def flush(self) -> None:
        pass

    def stats(self) -> dict:
        return {}


class StaticObstacles:
    """A known obstacle list (geometry + scripted motion), sampled exactly at t."""

    expected = False
    position_cov: np.ndarray | None = None

    def __init__(self, obstacles: list[Obstacle], n: int) -> None:
        self.obstacles = obstacles
        self.n = n

    def estimate(self, t: float) -> tuple[np.ndarray, np.ndarray, float]:
        if not self.obstacles:
            return np.zeros((0, self.n)), np.zeros((0, self.n)), 0.0
        pts, vel = zip(*(o.sample(t) for o in self.obstacles))
        return np.concatenate(pts), np.concatenate(vel), 0.0

    def flush(self) -> None:
        pass

    def stats(self) -> dict:
        return {"obstacles": len(self.obstacles)}


class MavlinkObstacles:
    """Observations from the obstacle component, tracked; ``age`` is the newest data's age."""

    expected = True
    position_cov: np.ndarray | None = None

    def __init__(
        self,
        n: int,
        bodies: list[Obstacle],
        *,
        system_id: int = 200,
        tracker: dict | None = None,
        keep_tracks: float = 3.0,
        use: str = "poses",
        max_rate: float = 30.0,
    ) -> None:
        # Imported here: filterpy is slow to import, and only this source needs it.
        from flightvf.estimation import ObstacleTracker, TrackerConfig

        self.n = n
        self.use = use
        self.min_interval = 1.0 / max_rate  # vehicle s between accepted scans / poses
        self._scan_t: float | None = None  # time of the point scan being accepted
        self.system_id = system_id
        cfg = dict(tracker or {})
        cfg.setdefault("dimension", n)
        # The commander decides when old data means "hold"; the tracker must not
        # drop a track (and so hide an obstacle) before that.
        cfg["max_silence"] = max(float(cfg.get("max_silence", 0.0)), keep_tracks)
        cfg["bodies"] = {o.id: o.body_points for o in bodies}
        self.tracker = ObstacleTracker(TrackerConfig(**cfg))
        self.body_ids = [o.id for o in bodies]
        self._origins: list[np.ndarray] = []
        # t -> the scan's parts in arrival order, each (ids, local NED rows, link index):
        # arrays as a decoded batch gives them (turned into lists and back, a scan of 390
        # points cost ~70 us more), lists from the one-point handler. See :meth:`_scan`.
        self._pending: dict[float, list[tuple]] = defaultdict(list)
        # obstacle id (uint16) -> vehicle time of its newest point taken
        self._last_point_t = np.full(1 << 16, -np.inf)
        self._last_body_t: dict[int, float] = {}
        self.last_data_t: float | None = None
        self.point_messages = 0
        self.pose_messages = 0
        self.ignored = 0
        self.unknown_bodies: set[int] = set()
        self.refresh = 0.05  # s: re-ask the tracker at least this often while data is fresh
        self._cache: tuple[float, np.ndarray, np.ndarray] | None = None
        self._linear = str(cfg.get("model", "cv")) == "cv"

    def attach(self, link: Link, origin: np.ndarray) -> None:
        """Listen on ``link``; ``origin`` is the world position of that link's LOCAL_NED origin."""
        self._origins.append(np.asarray(origin, dtype=float))
        k = len(self._origins) - 1
        if self.use in ("points", "both"):
            link.on("OBSTACLE_DISTANCE_3D", lambda msg: self._point(msg, k))
            if hasattr(link, "on_obstacle_points"):
                link.on_obstacle_points(lambda b: self._point_batch(b, k))
                link.point_gate = self._want_scan
            elif hasattr(link, "on_obstacle_point"):
                link.on_obstacle_point(lambda p: self._point_tuple(p, k))
                link.point_gate = self._want_scan
        elif hasattr(link, "drop_points"):
            link.drop_points = True
        if self.use in ("poses", "both"):
            link.on("ODOMETRY", lambda msg: self._pose(msg, self._origins[k]))

    def request_streams(self, link: Link) -> None:
        """Tell the obstacle system on ``link`` which of its messages this source reads
        (SET_MESSAGE_INTERVAL, -1: stop, 0: its default): a simulator then does not build
        the point scans (or poses) that would be dropped here. Best effort, unacked."""
        for msg_id, wanted in (
            (mavlink.MAVLINK_MSG_ID_OBSTACLE_DISTANCE_3D, self.use in ("points", "both")),
            (mavlink.MAVLINK_MSG_ID_ODOMETRY, self.use in ("poses", "both")),
        ):
            link.mav.command_long_send(
                self.system_id, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                float(msg_id), 0.0 if wanted else -1.0, 0, 0, 0, 0, 0,
            )  # fmt: skip

    def _want_scan(self, time_boot_ms: int) -> bool:
        """Rate limit on point scans: keep one scan, skip the next ones for ``min_interval``."""
        t = time_boot_ms * 1e-3
        if self._scan_t is not None:
            if t == self._scan_t:
                return True
            if t < self._scan_t + self.min_interval - 1e-9:
                return False
        self._scan_t = t
        return True

    def _from(self, msg: object) -> bool:
        return msg.get_srcSystem() == self.system_id

    def _point(self, msg: object, k: int) -> None:
        self._point_tuple(
            (msg.get_srcSystem(), msg.get_srcComponent(), msg.time_boot_ms, msg.obstacle_id,
             msg.frame, msg.x, msg.y, msg.z),
            k,
        )  # fmt: skip

    def _point_tuple(self, p: tuple, k: int) -> None:
        src_sys, src_comp, time_boot_ms, pid, frame, x, y, z = p
        if src_sys != self.system_id or src_comp != POINT_COMPONENT:
            return
        if frame != mavlink.MAV_FRAME_LOCAL_NED:
            self.ignored += 1
            return
        t = time_boot_ms * 1e-3
        if not self._want_scan(time_boot_ms):
            return
        if t <= self._last_point_t[pid]:
            return  # the same observation on a second vehicle's link
        self._last_point_t[pid] = t
        parts = self._pending[t]
        if not parts or not isinstance(parts[-1][0], list) or parts[-1][2] != k:
            parts.append(([], [], k))
        ids, ned, _ = parts[-1]
        ids.append(pid)
        ned.append((x, y, z))
        self.point_messages += 1

    def _point_batch(self, b, k: int) -> None:
        """Points in arrays (:class:`bridge.framing.PointBatch`, a scan's datagrams at
        once): what :meth:`_point_tuple` does with each, in the same order."""
        mine = (b.src_system == self.system_id) & (b.src_component == POINT_COMPONENT)
        other_frame = mine & (b.frame != mavlink.MAV_FRAME_LOCAL_NED)
        self.ignored += int(np.count_nonzero(other_frame))
        rows = np.flatnonzero(mine & ~other_frame)
        if len(rows) == 0:
            return
        ms = b.time_boot_ms[rows]
        # One scan a batch as a rule: ask the rate limit once per run of equal times.
        if ms[0] == ms[-1] and bool((ms == ms[0]).all()):
            runs = [(0, len(rows))]  # np.r_ twice cost ~20 us of a 390-point scan
        else:
            starts = [0, *(np.flatnonzero(ms[1:] != ms[:-1]) + 1).tolist()]
            runs = list(zip(starts, [*starts[1:], len(rows)]))
        last = self._last_point_t
        for a, e in runs:
            ms_run = int(ms[a])
            if not self._want_scan(ms_run):
                continue
            t = ms_run * 1e-3
            run = rows[a:e]
            pids = b.obstacle_id[run].astype(np.int64)
            # The same observation on a second vehicle's link (or twice in one scan): the
            # first one counts.
            fresh = np.flatnonzero(t > last[pids])
            seen = pids[fresh]
            if len(seen) > 1 and not bool((seen[1:] > seen[:-1]).all()):
                # Increasing ids (a scan in its stable point order) are unique as they
                # are: np.unique's sort only where they are not.
                _, first = np.unique(seen, return_index=True)
                fresh = fresh[np.sort(first)]
            if len(fresh) == 0:
                continue
            last[pids[fresh]] = t
            self._pending[t].append((pids[fresh], b.xyz[run[fresh]], k))
            self.point_messages += len(fresh)

    def _pose(self, msg: object, origin: np.ndarray) -> None:
        if not self._from(msg):
            return
        index = msg.get_srcComponent() - BODY_COMPONENT_BASE
        if not 0 <= index < len(self.body_ids):
            if index not in self.unknown_bodies:
                self.unknown_bodies.add(index)
            self.ignored += 1
            return
        t = msg.time_usec * 1e-6
        if t < self._last_body_t.get(index, -math.inf) + self.min_interval - 1e-9:
            return  # duplicate from a second link, or above the rate limit
        self._last_body_t[index] = t
        c = np.array(swap_enu_ned(float(msg.x), float(msg.y), float(msg.z))) + origin
        q_wxyz = quat_ned_frd_to_enu_flu(np.asarray(msg.q, dtype=float))
        q_xyzw = np.array([q_wxyz[1], q_wxyz[2], q_wxyz[3], q_wxyz[0]])
        if self._pending:
            self.flush()  # points before poses: keep the tracker's time order
        rep = self.tracker.update_pose(t, self.body_ids[index], c[: self.n], q_xyzw)
        self._cache = None
        if rep.accepted:
            self._seen(t)
        self.pose_messages += 1

    def _seen(self, t: float) -> None:
        if self.last_data_t is None or t > self.last_data_t:
            self.last_data_t = t

    def _scan(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The points pending at ``t``: (ids (M,), local NED rows (M, 3), link index (M,))."""
        parts = self._pending[t]
        ids = [np.asarray(p[0], dtype=np.int64) for p in parts]
        ned = [np.asarray(p[1], dtype=float).reshape(-1, 3) for p in parts]
        org = [np.full(len(p[0]), p[2], dtype=np.intp) for p in parts]
        if len(parts) == 1:
            return ids[0], ned[0], org[0]
        return np.concatenate(ids), np.concatenate(ned), np.concatenate(org)

    def flush(self) -> None:
        """Hand the pending point batches to the tracker, oldest first."""
        if not self._pending:
            return
        self._cache = None
        origins = np.array(self._origins).reshape(-1, 3)
        for t in sorted(self._pending):
            ids, ned, org = self._scan(t)
            world = ned_to_enu(ned) + origins[org]
            rep = self.tracker.update_points(t, ids, world[:, : self.n])
            if rep.accepted:
                self._seen(t)
        self._pending.clear()

    def age(self, t: float) -> float:
        """Vehicle seconds since the newest accepted observation (inf before the first)."""
        return math.inf if self.last_data_t is None else max(t - self.last_data_t, 0.0)

    def estimate(self, t: float) -> tuple[np.ndarray, np.ndarray, float]:
        self.flush()
        if self.last_data_t is None:
            self.position_cov = None
            return np.zeros((0, self.n)), np.zeros((0, self.n)), math.inf
        # Never extrapolate backwards past the newest data (the tracker's clock is the data's).
        te = max(t, self.last_data_t)
        c = self._cache
        if c is not None and self._linear and 0.0 <= te - c[0] <= self.refresh:
            # Constant-velocity prediction is linear: the tracker would return exactly this
            # for point tracks (bodies: to first order over ``refresh``).
            return c[1] + (te - c[0]) * c[2], c[2], self.age(t)
        # The vehicle margin reads the position covariance only: a quarter of the joint
        # one, and C-contiguous, so the margin kernel reads it in place every tick.
        est = self.tracker.estimate(te, with_cov="position")
        self._cache = (te, est.points, est.velocities)
        self.position_cov = est.pos_cov
        return est.points, est.velocities, self.age(t)

    def stats(self) -> dict:
        s = dict(self.tracker.stats)
        s.update(
            point_messages=self.point_messages,
            pose_messages=self.pose_messages,
            ignored=self.ignored,
        )
        return s


BODY_COMPONENT_BASE = mavlink.MAV_COMP_ID_USER1  # 25: rigid body b sends ODOMETRY from 25 + b
_ORIENTATIONS = mavlink.enums["MAV_SENSOR_ORIENTATION"]
# CloudTracker defaults under [obstacles] source = "rangefinders": single returns are
# objects (not clutter) and a ring's beams 45° apart join within 0.35 m
RANGEFINDER_TRACKER = {"min_points": 1, "cluster_distance": 0.35, "yaw_rate": False}
_SIGNAL_INVALID = 1  # DISTANCE_SENSOR.signal_quality: 0 unknown, 1 invalid, 100 perfect
RANGEFINDER_REASONS = (
    "bad_limits",  # max_distance 0, or min_distance >= max_distance
    "below_min",  # current_distance < min_distance: not a measurement
    "unknown_orientation",  # not a MAV_SENSOR_ORIENTATION rotation
    "bad_quaternion",  # CUSTOM orientation with a quaternion that is not a unit one
    "non_finite",  # NaN/inf field of view or quaternion
    "bad_fov",  # field of view negative or wider than a half turn
    "invalid_signal",  # signal_quality = 1
)


def rangefinder_direction(orientation: int, quaternion=None) -> np.ndarray | None:
    """Beam direction in body FRD of a DISTANCE_SENSOR ``orientation`` (for CUSTOM, the
    message's ``quaternion`` w, x, y, z rotating body FRD to the sensor, beam along its
    x); None when it is not a rotation (unknown value, bad quaternion)."""
    from flightvf.frames import quat_rotate, sensor_direction_frd, sensor_rotation_angles

    if orientation == mavlink.MAV_SENSOR_ROTATION_CUSTOM:
        q = np.asarray(quaternion if quaternion is not None else (0, 0, 0, 0), dtype=float)
        if q.shape != (4,) or not np.all(np.isfinite(q)) or abs(np.linalg.norm(q) - 1.0) > 1e-3:
            return None
        return quat_rotate(q / np.linalg.norm(q), np.array([1.0, 0.0, 0.0]))
    entry = _ORIENTATIONS.get(int(orientation))
    angles = sensor_rotation_angles(entry.name) if entry is not None else None
    if angles is None:
        return None
    return sensor_direction_frd(angles[1], angles[2])


UNKNOWN_OBSTACLE_ID = 0xFFFF
MAX_BIRTHS = 200  # births kept for the summary: enough to show a ghost storm, bounded
_FRD = np.array([1.0, -1.0, -1.0])  # FRD <-> FLU


class PoseHistory:
    """The vehicle's recent poses from its telemetry (LOCAL_POSITION_NED,
    ATTITUDE_QUATERNION), world ENU, to put a scan taken at time t in the world frame.

    Position is interpolated linearly, the attitude by normalised linear
    interpolation of the quaternions (sign-aligned), both clamped to the newest
    sample (a scan is never newer than its vehicle's telemetry by more than a
    telemetry period). A time more than ``reach`` s before the oldest sample kept or
    after the newest has no pose (None): the commander hands the scans taken during
    the take-off over only when it starts following, and the oldest pose of a 2 s
    history, 0.37 m up, had put the ground of scans taken on the ground 0.35 m high,
    above the ground cut."""

    def __init__(self, origin: np.ndarray, horizon: float = 2.0, reach: float = 0.1) -> None:
        self.origin = np.asarray(origin, dtype=float)
        self.horizon = horizon
        self.reach = reach
        self.pos_t: list[float] = []
        self.pos: list[np.ndarray] = []
        self.att_t: list[float] = []
        self.att: list[np.ndarray] = []

    def _push(self, ts: list, xs: list, t: float, x: np.ndarray) -> None:
        if ts and t <= ts[-1]:
            return
        ts.append(t)
        xs.append(x)
        while ts and ts[0] < t - self.horizon:
            ts.pop(0)
            xs.pop(0)

    def add_position(self, t: float, ned: np.ndarray) -> None:
        if np.all(np.isfinite(ned)):
            self._push(self.pos_t, self.pos, t, ned_to_enu(ned) + self.origin)

    def add_attitude(self, t: float, q_wxyz_ned_frd: np.ndarray) -> None:
        if np.all(np.isfinite(q_wxyz_ned_frd)) and np.linalg.norm(q_wxyz_ned_frd) > 1e-6:
            q = quat_ned_frd_to_enu_flu(np.asarray(q_wxyz_ned_frd, dtype=float))
            self._push(self.att_t, self.att, t, np.array([q[1], q[2], q[3], q[0]]))

    @staticmethod
    def _interp(ts: list, xs: list, t: float) -> np.ndarray:
        i = int(np.searchsorted(ts, t))
        if i <= 0:
            return xs[0]
        if i >= len(ts):
            return xs[-1]
        a = (t - ts[i - 1]) / (ts[i] - ts[i - 1])
        x0, x1 = xs[i - 1], xs[i]
        if len(x0) == 4 and float(x0 @ x1) < 0.0:
            x1 = -x1
        x = (1.0 - a) * x0 + a * x1
        return x / np.linalg.norm(x) if len(x) == 4 else x

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """(position (3,), quat xyzw) at t, or None before the first of each."""
        if not self.pos or not self.att:
            return None
        lo = max(self.pos_t[0], self.att_t[0]) - self.reach
        hi = min(self.pos_t[-1], self.att_t[-1]) + self.reach
        if not lo <= t <= hi:
            return None
        return self._interp(self.pos_t, self.pos, t), self._interp(self.att_t, self.att, t)


class CloudObstacles:
    """Anonymous range-sensor returns -> ``CloudTracker`` -> points and velocities for F.

    Listens to the obstacle component (system 200, component 196) on each vehicle's
    link: ``OBSTACLE_DISTANCE`` (72 horizontal sectors, MAV_FRAME_BODY_FRD, cm) and
    ``OBSTACLE_DISTANCE_3D`` with ``obstacle_id`` = UINT16_MAX (anonymous returns in
    MAV_FRAME_BODY_FRD, m; one batch per scan, every return of a scan with the
    scan's ``time_boot_ms``). Each scan goes to the world frame with the vehicle's
    pose *at the scan time* (``PoseHistory`` of its telemetry: latency-compensated),
    loses the 3-D returns below ``ground_z`` + ``ground_clearance`` + r·tan(``ground_tilt_deg``)
    at range r (the ground is not an obstacle of the field; horizontal sectors are
    kept) and, in a 2-D mission, the cloud returns (not single-beam rangefinders, whose
    one beam may be all that sees a prism from a banked vehicle) more than ``slab`` m
    above or below the vehicle (below), and becomes one
    ``CloudTracker.update``. A 3-D scan is complete when a newer one starts or
    ``settle`` s of vehicle time have passed.
    Scans of several vehicles at the same time are one update.

    Why the cut grows with range, and the slab: the attitude a scan is put in the world
    with is interpolated from telemetry, and an error of ε rad moves a return at range r
    by r·ε vertically. Over MAVLink a rolling cf2x's ground returns came out up to 0.3 m
    high (the estimate is sampled up to 20 ms before it is stamped; 2° at 130°/s): past
    a fixed 15 cm cut. A 2-D mission projects every return to the plane, so that ground
    became obstacles in the flight plane, 5-8 m arcs that made ghost tracks, merged
    with the real obstacle's cluster and gave it 13-27 m/s. A 2-D world is prisms: what
    the vehicle flying at its height can hit is in a slab about that height, and the
    ground is far outside it.

    ``DISTANCE_SENSOR`` (single-beam rangefinders: a ring with yaw orientations, a
    downward PITCH_270, CUSTOM with its quaternion) from the obstacle system or from the
    vehicle's autopilot: ``current_distance`` cm along the beam of its ``orientation``,
    body FRD, at ``time_boot_ms`` -> one return; readings at or beyond ``max_distance``
    say "nothing within range" (they only widen the view, ``sees``). Bad readings
    (limits, below ``min_distance``, unknown orientation, NaN field of view or
    quaternion, invalid signal) are refused and counted by reason
    (``stats()["rangefinder_rejected"]``). The beam's cone (``horizontal_fov``, up to
    the return) is the view of that reading.
    """

    expected = True
    position_cov: np.ndarray | None = None

    def __init__(
        self,
        n: int,
        *,
        system_id: int = 200,
        tracker: dict | None = None,
        keep_tracks: float = 3.0,
        ground_z: float = 0.0,
        ground_clearance: float = 0.15,
        ground_tilt_deg: float = 2.0,
        slab: float = 0.3,
        settle: float = 0.05,
    ) -> None:
        from flightvf.estimation.cloud import CloudTracker, CloudTrackerConfig

        cfg = dict(tracker or {})
        cfg.setdefault("dimension", n)
        cfg.setdefault("max_silence", min(keep_tracks, 1.0))
        self.tracker = CloudTracker(CloudTrackerConfig(**cfg))
        self.n = n
        self.system_id = system_id
        self.ground = ground_z + ground_clearance
        self.ground_slope = math.tan(math.radians(ground_tilt_deg))
        self.slab = slab
        self.ground_returns = 0  # 3-D returns cut as ground
        self.off_slab_returns = 0  # 2-D: returns above or below the vehicle's slab
        self.settle = settle
        self.poses: list[PoseHistory] = []
        self._pending: dict[float, list[np.ndarray]] = defaultdict(list)
        self._newest_scan: float = -math.inf
        self._clock = -math.inf  # newest vehicle time seen on any link
        self.last_data_t: float | None = None
        # (t, where) each track began, for telling ghost tracks from re-acquisitions
        self.births: list[list[float]] = []
        self.sector_messages = 0
        self.point_messages = 0
        self.ignored = 0
        self.no_pose = 0
        self.scans = 0
        self.late_returns = 0
        self._flushed: float | None = None
        self._views: dict[float, object] = {}  # scan time -> sees(points) of that scan
        # scan time -> (link, sector points, message, increment) not yet in the world
        self._sector_scans: dict[float, list] = defaultdict(list)
        # scan time -> rangefinder beams (vehicle k, FLU direction, half fov, reach m)
        self._beams: dict[float, list[tuple[int, np.ndarray, float, float]]] = defaultdict(list)
        self._clouds: set[float] = set()  # scan times with 3-D returns (no view known)
        self.rangefinder_messages = 0
        self.rangefinder_returns = 0
        self.rangefinder_no_return = 0
        self.rangefinder_rejected: dict[str, int] = {r: 0 for r in RANGEFINDER_REASONS}

    # ------------------------------------------------------------- receiving
    def attach(self, link: Link, origin: np.ndarray) -> None:
        hist = PoseHistory(origin)
        self.poses.append(hist)
        k = len(self.poses) - 1
        link.on("LOCAL_POSITION_NED", lambda m: self._telemetry_pos(m, hist))
        link.on("ATTITUDE_QUATERNION", lambda m: self._telemetry_att(m, hist))
        link.on("OBSTACLE_DISTANCE", lambda m: self._sectors(m, k))
        link.on("DISTANCE_SENSOR", lambda m: self._rangefinder(m, k))
        link.on("OBSTACLE_DISTANCE_3D", lambda m: self._point(
            (m.get_srcSystem(), m.get_srcComponent(), m.time_boot_ms, m.obstacle_id,
             m.frame, m.x, m.y, m.z), k))  # fmt: skip
        if hasattr(link, "on_obstacle_point"):
            link.on_obstacle_point(lambda p: self._point(p, k))

    def _vehicle(self, m: object) -> bool:
        return (
            m.get_srcSystem() != self.system_id
            and m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
        )

    def _telemetry_pos(self, m: object, hist: PoseHistory) -> None:
        if self._vehicle(m):
            t = m.time_boot_ms * 1e-3
            hist.add_position(t, np.array([m.x, m.y, m.z], dtype=float))
            self._clock = max(self._clock, t)

    def _telemetry_att(self, m: object, hist: PoseHistory) -> None:
        if self._vehicle(m):
            t = m.time_boot_ms * 1e-3
            hist.add_attitude(t, np.array([m.q1, m.q2, m.q3, m.q4], dtype=float))
            self._clock = max(self._clock, t)

    def _to_world(
        self, k: int, t: float, pb_flu: np.ndarray, ground: bool = True, slab: bool = True
    ) -> np.ndarray | None:
        from flightvf.estimation.cloud import scan_to_world

        pose = self.poses[k].at(t)
        if pose is None:
            self.no_pose += 1
            return None
        W = scan_to_world(pb_flu, *pose)
        if not ground:
            return W
        r = np.linalg.norm(pb_flu, axis=1)
        keep = W[:, 2] > self.ground + self.ground_slope * r
        self.ground_returns += len(W) - int(np.count_nonzero(keep))
        if self.n == 2 and slab:
            in_slab = np.abs(W[:, 2] - pose[0][2]) <= self.slab
            self.off_slab_returns += int(np.count_nonzero(keep & ~in_slab))
            keep &= in_slab
        return W[keep]

    def _sectors(self, m: object, k: int) -> None:
        from flightvf.estimation.cloud import sectors_to_points

        if m.get_srcSystem() != self.system_id:
            return
        if m.frame != mavlink.MAV_FRAME_BODY_FRD:
            self.ignored += 1
            return
        inc = float(m.increment_f) if m.increment_f else float(m.increment)
        xy = sectors_to_points(
            np.asarray(m.distances), inc, float(m.angle_offset), m.min_distance, m.max_distance
        )
        self.sector_messages += 1
        t = m.time_usec * 1e-6
        # Put in the world at the flush, not now: the vehicle's telemetry is stamped with
        # its estimator's samples, and the one after the scan's time (which the pose at
        # that time is interpolated to) is often still to come.
        self._sector_scans[t].append((k, xy, m, inc))
        self._pending.setdefault(t, [])
        self._newest_scan = max(self._newest_scan, t)

    def _sectors_to_world(self, ts: float) -> list[np.ndarray]:
        """The sector scans of time ``ts`` in the world (their views into ``_views``)."""
        out = []
        for k, xy, m, inc in self._sector_scans.pop(ts, ()):
            # horizontal sectors: a return is an obstacle at the sensor's height, never
            # the ground
            W = self._to_world(k, ts, np.column_stack([xy, np.zeros(len(xy))]), ground=False)
            if W is not None:
                out.append(W)
                self._views[ts] = self._sector_view(k, ts, m, inc)
        return out

    def _sector_view(self, k: int, t: float, m: object, inc: float):
        """``sees(world points)``: inside a sector the sensor looked into (not
        UINT16_MAX) and within its range: a track there that got no return is
        missing; elsewhere it is out of view (kept, CloudTracker ``max_unseen``)."""
        pos, q = self.poses[k].at(t)
        x, y, z, w = q
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        d = np.asarray(m.distances, dtype=np.int64)
        looked = d != 0xFFFF
        rmax = m.max_distance * 0.01
        off = float(m.angle_offset)
        n = self.n

        def sees(P: np.ndarray) -> np.ndarray:
            rel = P[:, :2] - pos[:2]
            r = np.hypot(rel[:, 0], rel[:, 1])
            bearing_cw = np.degrees(yaw - np.arctan2(rel[:, 1], rel[:, 0]))
            i = np.round((bearing_cw - off) / inc).astype(int) % len(d)
            ok = looked[i] & (r <= rmax)
            return ok if n == 2 else ok & (np.abs(P[:, 2] - pos[2]) < 0.5)

        return sees

    def _point(self, p: tuple, k: int) -> None:
        src_sys, src_comp, time_boot_ms, pid, frame, x, y, z = p
        if src_sys != self.system_id or src_comp != POINT_COMPONENT:
            return
        if pid != UNKNOWN_OBSTACLE_ID or frame != mavlink.MAV_FRAME_BODY_FRD:
            self.ignored += 1
            return
        t = time_boot_ms * 1e-3
        self.point_messages += 1
        self._pending[t].append((k, x, -y, -z, 0))  # FRD -> FLU; 0: a 3-D cloud
        self._clouds.add(t)
        self._newest_scan = max(self._newest_scan, t)

    def _rangefinder(self, m: object, k: int) -> None:
        """One DISTANCE_SENSOR reading (class doc): a return, "nothing in range", or a
        refusal counted by reason."""
        if m.get_srcSystem() != self.system_id and not self._vehicle(m):
            return
        self.rangefinder_messages += 1
        reason = rangefinder_problem(m)
        if reason is not None:
            self.rangefinder_rejected[reason] += 1
            return
        d_frd = rangefinder_direction(m.orientation, getattr(m, "quaternion", None))
        if d_frd is None:
            self.rangefinder_rejected[
                "bad_quaternion"
                if m.orientation == mavlink.MAV_SENSOR_ROTATION_CUSTOM
                else "unknown_orientation"
            ] += 1
            return
        d_flu = d_frd * _FRD
        t = m.time_boot_ms * 1e-3
        fov = float(getattr(m, "horizontal_fov", 0.0) or 0.0)
        # An unknown field of view (0) is taken as a narrow beam (1°) for the view.
        half = 0.5 * (fov if fov > 0.0 else math.radians(1.0))
        if m.current_distance >= m.max_distance:
            self.rangefinder_no_return += 1
            reach = m.max_distance * 0.01
        else:
            r = m.current_distance * 0.01
            self.rangefinder_returns += 1
            # 1: a single beam, not held to the slab (a ring banked 10° meets a prism
            # 0.5 m off the vehicle's height at 3 m, and no other beam sees it)
            self._pending[t].append((k, *(r * d_flu), 1))
            reach = r
        self._beams[t].append((k, d_flu, half, reach))
        self._pending.setdefault(t, [])  # a reading with no return is a scan too: its view
        self._newest_scan = max(self._newest_scan, t)

    # ------------------------------------------------------------- tracking
    def flush(self, t_now: float | None = None) -> None:
        """Hand complete scans to the tracker, oldest first."""
        if not self._pending:
            return
        # the vehicle clock of the telemetry (the commander's own clock may run ahead)
        now = self._clock if math.isfinite(self._clock) else (t_now or -math.inf)
        for ts in sorted(self._pending):
            if self._flushed is not None and ts <= self._flushed:
                # the tail of a scan already handed over (it arrived after its settle
                # time): dropped and counted, the tracker has moved on
                self.late_returns += len(self._pending.pop(ts))
                self._sector_scans.pop(ts, None)
                self._views.pop(ts, None)
                self._beams.pop(ts, None)
                self._clouds.discard(ts)
                continue
            if ts >= self._newest_scan and now - ts < self.settle:
                break  # the newest scan may still be arriving
            parts = self._pending.pop(ts)
            clouds = [p for p in parts if isinstance(p, np.ndarray)]
            clouds += self._sectors_to_world(ts)
            rows = [p for p in parts if not isinstance(p, np.ndarray)]
            if rows:
                R = np.array(rows, dtype=float)
                for k in np.unique(R[:, 0]).astype(int):
                    for beam in (0, 1):
                        sel = (R[:, 0] == k) & (R[:, 4] == beam)
                        if not sel.any():
                            continue
                        W = self._to_world(k, ts, R[sel, 1:4], slab=not beam)
                        if W is not None:
                            clouds.append(W)
            sees = self._scan_view(ts)
            if not clouds and sees is None:
                continue
            P = np.concatenate(clouds)[:, : self.n] if clouds else np.zeros((0, self.n))
            self._flushed = ts
            rep = self.tracker.update(ts, P, sees=sees)
            self.scans += 1
            if rep.created and len(self.births) < MAX_BIRTHS:
                born = {tr.id: tr for tr in self.tracker.tracks if tr.id in rep.created}
                for tid in rep.created[: MAX_BIRTHS - len(self.births)]:
                    if tid in born:
                        self.births.append([ts, *(round(float(x), 3) for x in born[tid].p)])
            if rep.accepted or not rep.rejected:
                if self.last_data_t is None or ts > self.last_data_t:
                    self.last_data_t = ts

    def _scan_view(self, ts: float) -> Callable[[np.ndarray], np.ndarray] | None:
        """``sees`` of the scan at ts: the sectors' and the rangefinder beams' views
        (either); None (every track looked at) when 3-D returns came with no view."""
        sector = self._views.pop(ts, None)
        beams = self._beams.pop(ts, None)
        if ts in self._clouds:
            self._clouds.discard(ts)
            return None
        if not beams:
            return sector
        from flightvf.estimation.cloud import scan_to_world

        cones = []
        for k, d_flu, half, reach in beams:
            pose = self.poses[k].at(ts)
            if pose is None:
                continue
            pos = np.asarray(pose[0], dtype=float)
            d = scan_to_world(d_flu[None, :], np.zeros(3), pose[1])[0]
            cones.append((pos, d, math.cos(half), reach))
        if not cones:
            return sector
        n = self.n

        def sees(P: np.ndarray) -> np.ndarray:
            ok = np.zeros(len(P), dtype=bool) if sector is None else sector(P)
            for pos, d, cos_half, reach in cones:
                rel = P[:, :n] - pos[:n]
                dn = d[:n] / max(float(np.linalg.norm(d[:n])), 1e-9)
                r = np.linalg.norm(rel, axis=1)
                along = rel @ dn
                # within the cone and not beyond what the beam reached (+ a voxel or two)
                ok |= (along >= cos_half * r) & (r <= reach + 0.1)
            return ok

        return sees

    def age(self, t: float) -> float:
        return math.inf if self.last_data_t is None else max(t - self.last_data_t, 0.0)

    def estimate(self, t: float) -> tuple[np.ndarray, np.ndarray, float]:
        self.flush(t)
        if self.last_data_t is None:
            return np.zeros((0, self.n)), np.zeros((0, self.n)), math.inf
        est = self.tracker.estimate(max(t, self.last_data_t))
        return est.points, est.velocities, self.age(t)

    def stats(self) -> dict:
        s = {k: v for k, v in self.tracker.stats.items() if v}
        s.update(
            tracks=len(self.tracker.tracks),
            scans=self.scans,
            sector_messages=self.sector_messages,
            point_messages=self.point_messages,
            ignored=self.ignored,
            no_pose=self.no_pose,
            late_returns=self.late_returns,
            ground_returns=self.ground_returns,
            off_slab_returns=self.off_slab_returns,
            rangefinder_messages=self.rangefinder_messages,
            rangefinder_returns=self.rangefinder_returns,
            rangefinder_no_return=self.rangefinder_no_return,
            rangefinder_rejected={k: v for k, v in self.rangefinder_rejected.items() if v},
            births=self.births,
        )
        return s


def rangefinder_problem(m: object) -> str | None:
    """Why a DISTANCE_SENSOR reading is not usable (a ``RANGEFINDER_REASONS`` entry), or
    None. A reading at or beyond ``max_distance`` is usable: nothing within range."""
    if m.max_distance == 0 or m.min_distance >= m.max_distance:
        return "bad_limits"
    fov = [float(getattr(m, "horizontal_fov", 0.0)), float(getattr(m, "vertical_fov", 0.0))]
    if not all(math.isfinite(f) for f in fov):
        return "non_finite"
    if any(f < 0.0 or f >= math.pi for f in fov):
        return "bad_fov"
    if m.orientation == mavlink.MAV_SENSOR_ROTATION_CUSTOM:
        q = list(getattr(m, "quaternion", (0.0, 0.0, 0.0, 0.0)))
        if not all(math.isfinite(float(c)) for c in q):
            return "non_finite"
    elif int(m.orientation) not in _ORIENTATIONS or rangefinder_direction(m.orientation) is None:
        return "unknown_orientation"
    if getattr(m, "signal_quality", 0) == _SIGNAL_INVALID:
        return "invalid_signal"
    if m.current_distance < m.min_distance:
        return "below_min"
    return None
