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
from flightvf.estimation import ObstacleTracker, TrackerConfig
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
    ) -> None:
        self.n = n
        self.system_id = system_id
        cfg = dict(tracker or {})
        cfg.setdefault("dimension", n)
        # The commander decides when old data means "hold"; the tracker must not
        # drop a track (and so hide an obstacle) before that.
        cfg["max_silence"] = max(float(cfg.get("max_silence", 0.0)), keep_tracks)
        cfg["bodies"] = {o.id: o.body_points for o in bodies}
        self.tracker = ObstacleTracker(TrackerConfig(**cfg))
        self.body_ids = [o.id for o in bodies]
        self._pending: dict[float, tuple[list[int], list[np.ndarray]]] = defaultdict(
            lambda: ([], [])
        )
        self._last_point_t: dict[int, float] = {}
        self._last_body_t: dict[int, float] = {}
        self.last_data_t: float | None = None
        self.point_messages = 0
        self.pose_messages = 0
        self.ignored = 0
        self.unknown_bodies: set[int] = set()

    def attach(self, link: Link, origin: np.ndarray) -> None:
        """Listen on ``link``; ``origin`` is the world position of that link's LOCAL_NED origin."""
        origin = np.asarray(origin, dtype=float)
        link.on("OBSTACLE_DISTANCE_3D", lambda msg: self._point(msg, origin))
        link.on("ODOMETRY", lambda msg: self._pose(msg, origin))

    def _from(self, msg: object) -> bool:
        return msg.get_srcSystem() == self.system_id

    def _point(self, msg: object, origin: np.ndarray) -> None:
        if not self._from(msg) or msg.get_srcComponent() != POINT_COMPONENT:
            return
        if msg.frame != mavlink.MAV_FRAME_LOCAL_NED:
            self.ignored += 1
            return
        t = msg.time_boot_ms * 1e-3
        pid = int(msg.obstacle_id)
        if t <= self._last_point_t.get(pid, -math.inf):
            return  # the same observation on a second vehicle's link
        self._last_point_t[pid] = t
        xyz = ned_to_enu(np.array([msg.x, msg.y, msg.z], dtype=float)) + origin
        ids, pos = self._pending[t]
        ids.append(pid)
        pos.append(xyz[: self.n])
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
        if t <= self._last_body_t.get(index, -math.inf):
            return
        self._last_body_t[index] = t
        c = ned_to_enu(np.array([msg.x, msg.y, msg.z], dtype=float)) + origin
        q_wxyz = quat_ned_frd_to_enu_flu(np.asarray(msg.q, dtype=float))
        q_xyzw = np.array([q_wxyz[1], q_wxyz[2], q_wxyz[3], q_wxyz[0]])
        self.flush()  # points before poses: keep the tracker's time order
        rep = self.tracker.update_pose(t, self.body_ids[index], c[: self.n], q_xyzw)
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
        for t in sorted(self._pending):
            ids, pos = self._pending[t]
            rep = self.tracker.update_points(t, ids, np.array(pos, dtype=float).reshape(-1, self.n))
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
        est = self.tracker.estimate(max(t, self.last_data_t))
        return est.points, est.velocities, self.age(t)

    def stats(self) -> dict:
        s = dict(self.tracker.stats)
        s.update(
            point_messages=self.point_messages,
            pose_messages=self.pose_messages,
            ignored=self.ignored,
        )
        return s
