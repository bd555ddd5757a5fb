"""Obstacles plugin: MAVLink observations -> ``ObstacleTracker`` -> obstacle points for F.

Observations come from an obstacle component (system 200 by default,
docs/ARCHITECTURE.md §8), in the vehicle's MAV_FRAME_LOCAL_NED:

- ``OBSTACLE_DISTANCE_3D`` from component 196: one surface point per message,
  ``obstacle_id`` its stable id, ``time_boot_ms`` the measurement time;
- ``ODOMETRY`` from component 1 + b: the pose (and twist) of rigid body b, the
  b-th obstacle of the scenario, whose surface samples the tracker moves with
  the estimated pose (o = c + R r, ȯ = v + ω × R r).

Positions become world coordinates here (frames.ned_to_enu + the local
frame's world origin); a 2-D mission keeps x, y. Points of one timestamp are
handed to the tracker as one batch. The same observation arriving on several
vehicles' links is taken once.

Three sources share one interface, ``estimate(t) -> (points, velocities, age)``:
:class:`MavlinkObstacles`, :class:`StaticObstacles` (a known list, exact),
:class:`NoObstacles`.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from bridge.connection import Link, mavlink
from flightvf.frames import ned_to_enu, quat_ned_frd_to_enu_flu
from flightvf.geometry import Obstacle

POINT_COMPONENT = mavlink.MAV_COMP_ID_OBSTACLE_AVOIDANCE  # 196


class NoObstacles:
    """No obstacles: F = Φ."""

    expected = False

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
        # t -> (ids, local NED rows, origin index per row): converted in one batch at flush.
        self._pending: dict[float, tuple[list[int], list[tuple], list[int]]] = defaultdict(
            lambda: ([], [], [])
        )
        self._last_point_t: dict[int, float] = {}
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
            if hasattr(link, "on_obstacle_point"):
                link.on_obstacle_point(lambda p: self._point_tuple(p, k))
                link.point_gate = self._want_scan
        elif hasattr(link, "drop_points"):
            link.drop_points = True
        if self.use in ("poses", "both"):
            link.on("ODOMETRY", lambda msg: self._pose(msg, self._origins[k]))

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
        if t <= self._last_point_t.get(pid, -math.inf):
            return  # the same observation on a second vehicle's link
        self._last_point_t[pid] = t
        ids, ned, org = self._pending[t]
        ids.append(pid)
        ned.append((x, y, z))
        org.append(k)
        self.point_messages += 1

    def _pose(self, msg: object, origin: np.ndarray) -> None:
        if not self._from(msg):
            return
        index = msg.get_srcComponent() - 1
        if not 0 <= index < len(self.body_ids):
            if index not in self.unknown_bodies:
                self.unknown_bodies.add(index)
            self.ignored += 1
            return
        t = msg.time_usec * 1e-6
        if t < self._last_body_t.get(index, -math.inf) + self.min_interval - 1e-9:
            return  # duplicate from a second link, or above the rate limit
        self._last_body_t[index] = t
        c = ned_to_enu(np.array([msg.x, msg.y, msg.z], dtype=float)) + origin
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

    def flush(self) -> None:
        """Hand the pending point batches to the tracker, oldest first."""
        if not self._pending:
            return
        self._cache = None
        origins = np.array(self._origins).reshape(-1, 3)
        for t in sorted(self._pending):
            ids, ned, org = self._pending[t]
            world = ned_to_enu(np.array(ned, dtype=float).reshape(-1, 3)) + origins[org]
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
            return np.zeros((0, self.n)), np.zeros((0, self.n)), math.inf
        # Never extrapolate backwards past the newest data (the tracker's clock is the data's).
        te = max(t, self.last_data_t)
        c = self._cache
        if c is not None and self._linear and 0.0 <= te - c[0] <= self.refresh:
            # Constant-velocity prediction is linear: the tracker would return exactly this
            # for point tracks (bodies: to first order over ``refresh``).
            return c[1] + (te - c[0]) * c[2], c[2], self.age(t)
        est = self.tracker.estimate(te)
        self._cache = (te, est.points, est.velocities)
        return est.points, est.velocities, self.age(t)

    def stats(self) -> dict:
        s = dict(self.tracker.stats)
        s.update(
            point_messages=self.point_messages,
            pose_messages=self.pose_messages,
            ignored=self.ignored,
        )
        return s
