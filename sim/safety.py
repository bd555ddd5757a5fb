"""Ground-truth safety: the distance from each vehicle's collision shape to every
obstacle (``getClosestPoints``) and to the other vehicles, every step: every contact
and every new minimum is recorded in its step, as if every pair were measured every
step. A vehicle-obstacle pair whose figure cannot be either (a motion bound since its
last measurement, `SafetyMonitor._obstacles_deferred`) is measured only if read.

A distance ≤ 0 (a contact) is a collision; a collision *event* is counted once
from first contact until the bodies separate. The minimum distance is kept per
run, per vehicle and per obstacle. Vehicle pairs are checked with Bullet only
when their centres come within ``2·collision_radius + pair_gate`` (a float test),
so many vehicles stay cheap; when the world runs the compiled fleet, a compiled
broad phase (`sim.fleet.pair_candidates`) first drops the pairs whose centres are too
far apart to change any figure, and the float test runs on the rest. Within the gate,
a pair whose centre distance after the step less both bounding radii (and 5 mm for
Bullet's error) is above zero and above the minimum so far cannot make a contact or a
new minimum: its Bullet figure is measured only if someone reads it in that step
(`PairDistances`). The centres the vehicles hold are from before the step; for such a
pair they are read again (a pair closing at 13 m/s or more moves the 5.4 cm the cf2x's
bound has to spare in one step).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from itertools import combinations

import numpy as np
import pybullet as p

from sim import fleet

__all__ = ["SafetyMonitor", "CollisionEvent", "PairDistances"]

# Slack on the bounding-sphere lower bound of a Bullet distance (Bullet's figures are
# within 1 mm of the analytic ones, tests/test_sim_obstacles.py).
_BOUND_SLACK = 0.005


@dataclass(frozen=True)
class CollisionEvent:
    t: float
    vehicle: int
    other: str  # obstacle id, or "vehicle:<j>"
    distance: float


class PairDistances(dict):
    """``SafetyMonitor.last``: (vehicle, other) -> the distance at the last step it was measured.

    A pair that the monitor skipped in this step (its figure could not be a contact or
    a new minimum) is measured when read with ``get`` or ``[]`` before the next step,
    when the bodies are where the step left them: a reader that asks for this step's
    figure (the SITL truth) gets the float an every-step measurement would give.
    Iteration and copies see the entries measured so far.
    """

    def __init__(self) -> None:
        super().__init__()
        self.pending: dict = {}  # key -> (measure, argument), skipped in this step
        self.touched = False  # read with get or [] since the monitor last looked

    dict_get = dict.get  # the stored figure, without measuring or marking a read

    def get(self, key, default=None):
        self.touched = True
        if self.pending and key in self.pending:
            fn, arg = self.pending[key]
            fn(arg)
        return dict.get(self, key, default)

    def __getitem__(self, key):
        self.touched = True
        if self.pending and key in self.pending:
            fn, arg = self.pending[key]
            fn(arg)
        return dict.__getitem__(self, key)


@dataclass
class SafetyMonitor:
    """Filled by the world every step.

    ``min_distance``: smallest vehicle-to-obstacle distance so far (m, < 0 means
    penetration; inf if no obstacle ever came within ``margin``), ``per_obstacle`` and
    ``per_vehicle`` the same split up; ``min_vehicle_distance`` between vehicles'
    collision shapes (Bullet when close, centre distance minus both radii otherwise);
    ``collisions`` counts contact events with obstacles and other vehicles, ``events``
    lists them.
    """

    world: object
    margin: float = 100.0
    pair_gate: float = 0.5
    min_distance: float = math.inf
    min_vehicle_distance: float = math.inf
    collisions: int = 0
    contact_steps: int = 0
    events: list = field(default_factory=list)
    per_obstacle: dict = field(default_factory=dict)  # obstacle id -> min distance
    per_vehicle: list = field(default_factory=list)  # vehicle index -> min distance
    min_time: float | None = None
    last: dict = field(default_factory=dict)  # (vehicle, other) -> last distance
    defer_pairs: bool = True  # False: every vehicle pair in the gate measured every step
    defer_obstacles: bool = True  # False: every vehicle-obstacle pair measured every step

    def __post_init__(self) -> None:
        w = self.world
        self.client = w.client
        self._pairs = [
            (v.index, v.body, ob.obstacle.id, ob.body) for v in w.vehicles for ob in w.obstacles
        ]
        self.per_obstacle = {ob.obstacle.id: math.inf for ob in w.obstacles}
        self.per_vehicle = [math.inf] * len(w.vehicles)
        self._in_contact: set = set()
        self._r = w.airframe.collision_radius
        n = len(w.vehicles)
        self._other_keys = [f"vehicle:{j}" for j in range(n)]  # built once, not per record
        self.last = PairDistances()
        # Bounding radius of each vehicle's collision shape about its origin: the farthest
        # corner of its AABB (any orientation keeps the shape within it).
        self._bound = []
        for v in w.vehicles:
            lo, hi = p.getAABB(v.body, -1, physicsClientId=self.client)
            o, _ = p.getBasePositionAndOrientation(v.body, physicsClientId=self.client)
            self._bound.append(
                max(
                    math.dist(o, (x, y, z))
                    for x in (lo[0], hi[0])
                    for y in (lo[1], hi[1])
                    for z in (lo[2], hi[2])
                )
            )
        self._candidates = (
            np.zeros(n * (n - 1) // 2, dtype=np.int64) if fleet.pair_candidates else None
        )
        # Vehicle-obstacle pairs: each obstacle body's bounding radius about its origin
        # (the farthest AABB corner of its links as placed at t = 0), and per pair the
        # reference of its last measurement (see update).
        bound_o = []
        for ob in w.obstacles:
            o, _ = p.getBasePositionAndOrientation(ob.body, physicsClientId=self.client)
            links = range(-1, p.getNumJoints(ob.body, physicsClientId=self.client))
            bound_o.append(
                max(
                    math.dist(o, (x, y, z))
                    for k in links
                    for lo, hi in [p.getAABB(ob.body, k, physicsClientId=self.client)]
                    for x in (lo[0], hi[0])
                    for y in (lo[1], hi[1])
                    for z in (lo[2], hi[2])
                )
            )
        # Per pair (in _pairs' order): the obstacle body and its bounding radius.
        self._pair_ob = [(ob, bound_o[j]) for _ in w.vehicles for j, ob in enumerate(w.obstacles)]
        self._ref: list = [None] * len(self._pairs)
        self._now: dict = {}  # vehicle -> (position, quaternion) after this step, as read
        self._read_steps = 0  # consecutive steps in which `last` was read
        self.active = bool(self._pairs) or len(w.vehicles) > 1

    def _record(self, t: float, i: int, other: str, d: float, obstacle: bool = True) -> None:
        self.last[(i, other)] = d
        if obstacle:
            if d < self.min_distance:
                self.min_distance = d
                self.min_time = t
            if d < self.per_vehicle[i]:
                self.per_vehicle[i] = d
        elif d < self.min_vehicle_distance:
            self.min_vehicle_distance = d
        key = (i, other)
        if d <= 0.0:
            self.contact_steps += 1
            if key not in self._in_contact:
                self._in_contact.add(key)
                self.collisions += 1
                self.events.append(CollisionEvent(t, i, other, d))
        elif key in self._in_contact:
            self._in_contact.discard(key)

    def update(self, t: float) -> None:
        last = self.last
        last.pending.clear()  # a pair skipped in the previous step cannot be measured
        self._t = t
        self._now = {}
        if self._pairs:
            if self.defer_obstacles:
                # A reader of every step (the SITL truth reads every pair) gains nothing
                # from deferral and would pay its pose reads: 8 such steps in a row end it.
                self._read_steps = self._read_steps + 1 if last.touched else 0
                last.touched = False
                if self._read_steps >= 8:
                    self.defer_obstacles = False
            if self.defer_obstacles:
                self._obstacles_deferred(t)
            else:
                c = self.client
                margin = self.margin
                closest = p.getClosestPoints
                for i, vb, oid, ob in self._pairs:
                    pts = closest(vb, ob, margin, physicsClientId=c)
                    if pts:
                        d = pts[0][8] if len(pts) == 1 else min(q[8] for q in pts)
                        if d < self.per_obstacle[oid]:
                            self.per_obstacle[oid] = d
                        self._record(t, i, oid, d)
        vs = self.world.vehicles
        if len(vs) > 1:
            self._pairs_update(t, vs)

    def _pose_now(self, i: int, body: int) -> tuple:
        got = self._now.get(i)
        if got is None:
            got = self._now[i] = p.getBasePositionAndOrientation(body, self.client)
        return got

    def _obstacles_deferred(self, t: float) -> None:
        """The vehicle-obstacle pairs, each measured only if its figure could be a contact
        or a new minimum.

        Bound: at the pair's last measurement (distance d) the vehicle's pose was (P, Q)
        and the obstacle body's (o, yaw). Since then no point of the vehicle's shape has
        moved more than |P' - P| + 2 R_v sin(θ/2) (θ the rotation between Q and Q', R_v its
        bounding radius), and no point of the obstacle more than |o' - o| + 2 R_o
        |sin(Δyaw/2)| (it turns about the vertical through o); the distance between two
        sets moves no more than their points do. Less 5 mm for Bullet's error on the two
        figures: lb. If lb > 0 and lb is at least the pair's vehicle and obstacle minima
        so far, Bullet's figure now can be neither a contact nor a new minimum; it is
        measured only if read in this step (PairDistances). Poses are the vehicles' now
        (one read a vehicle) and the obstacles' as placed for this step.
        """
        refs = self._ref
        pair_ob = self._pair_ob
        bound_v = self._bound
        per_obstacle, per_vehicle = self.per_obstacle, self.per_vehicle
        pending = self.last.pending
        dist, sqrt = math.dist, math.sqrt
        for k, (i, vb, oid, _) in enumerate(self._pairs):
            ref = refs[k]
            if ref is not None:
                ob, bound_o = pair_ob[k]
                (P, Q), (o, s, cy) = self._pose_now(i, vb), ob.placed
                d, P0, Q0, o0, s0, c0 = ref
                dot = Q[0] * Q0[0] + Q[1] * Q0[1] + Q[2] * Q0[2] + Q[3] * Q0[3]
                move = dist(P, P0) + 2.0 * bound_v[i] * sqrt(max(0.0, 1.0 - dot * dot))
                move += dist(o, o0) + 2.0 * bound_o * abs(s * c0 - cy * s0)
                lb = d - move - _BOUND_SLACK
                if lb > 0.0 and lb >= per_obstacle[oid] and lb >= per_vehicle[i]:
                    key = (i, oid)
                    pending[key] = (self._measure_obstacle_read, k)
                    self._in_contact.discard(key)  # as _record would: no contact now
                    continue
            self._measure_obstacle(k)

    def _measure_obstacle(self, k: int) -> float:
        """Bullet's figure for vehicle-obstacle pair k now, recorded as every step would
        (nothing within margin: the figure is at least margin, nothing recorded); in update,
        also the pair's new reference."""
        i, vb, oid, ob = self._pairs[k]
        pts = p.getClosestPoints(vb, ob, self.margin, physicsClientId=self.client)
        d = self.margin
        if pts:
            d = pts[0][8] if len(pts) == 1 else min(q[8] for q in pts)
            if d < self.per_obstacle[oid]:
                self.per_obstacle[oid] = d
            self._record(self._t, i, oid, d)
        P, Q = self._pose_now(i, vb)
        o, s, c = self._pair_ob[k][0].placed
        self._ref[k] = (d, P, Q, o, s, c)
        return d

    def _measure_obstacle_read(self, k: int) -> None:
        """A deferred pair read in its step: measured and recorded, the reference kept (the
        reader may have moved bodies since the step; the reference must be a pose at which
        a figure was taken)."""
        i, vb, oid, ob = self._pairs[k]
        del self.last.pending[(i, oid)]
        pts = p.getClosestPoints(vb, ob, self.margin, physicsClientId=self.client)
        if pts:
            d = pts[0][8] if len(pts) == 1 else min(q[8] for q in pts)
            if d < self.per_obstacle[oid]:
                self.per_obstacle[oid] = d
            self._record(self._t, i, oid, d)

    def _pairs_update(self, t: float, vs) -> None:
        c = self.client
        r2 = 2.0 * self._r
        gate = r2 + self.pair_gate
        dist = math.dist
        dmin = self.min_vehicle_distance + r2
        n = len(vs)
        keys = self._other_keys
        rows = getattr(self.world, "_fleet_inputs", None)
        if rows is None or self._candidates is None:
            pairs = combinations(range(n), 2)
        else:
            # Only a pair closer than the gate or than the minimum so far changes a
            # figure below. The kernel's squared distance and math.dist differ by ulps:
            # the 1e-9 widening keeps every such pair (a superset), so the figures are
            # the same floats as the full loop's.
            limit = max(gate, dmin) * (1.0 + 1e-9)
            k = fleet.pair_candidates(rows, limit * limit, self._candidates)
            pairs = [divmod(x, n) for x in self._candidates[:k].tolist()]
        pending = self.last.pending
        defer = self.defer_pairs
        bound = self._bound
        for a, b in pairs:
            dc = dist(vs[a]._pos, vs[b]._pos)
            if dc < dmin:
                dmin = dc
            if dc < gate:
                lb = dc - bound[a] - bound[b] - _BOUND_SLACK
                if defer and lb > 0.0 and lb >= self.min_vehicle_distance:
                    # vs[]._pos are the centres before the step, Bullet's figure is after it:
                    # the bound that lets the pair go unmeasured is taken from the bodies'
                    # centres now (measuring is always sound, so the first test only
                    # saves the reads).
                    pa = self._pose_now(a, vs[a].body)[0]
                    pb = self._pose_now(b, vs[b].body)[0]
                    lb = dist(pa, pb) - bound[a] - bound[b] - _BOUND_SLACK
                if defer and lb > 0.0 and lb >= self.min_vehicle_distance:
                    # Bullet's figure is >= lb: no contact (as _record would, end any
                    # contact episode) and no new minimum; measured only if read.
                    ka, kb = (a, keys[b]), (b, keys[a])
                    pending[ka] = pending[kb] = (self._measure_pair, (a, b))
                    self._in_contact.discard(ka)
                    self._in_contact.discard(kb)
                    continue
                pts = p.getClosestPoints(vs[a].body, vs[b].body, gate, physicsClientId=c)
                if pts:
                    d = pts[0][8] if len(pts) == 1 else min(q[8] for q in pts)
                    self._record(t, a, keys[b], d, obstacle=False)
                    self._record(t, b, keys[a], d, obstacle=False)
        if dmin - r2 < self.min_vehicle_distance:
            self.min_vehicle_distance = dmin - r2

    def _measure_pair(self, ab: tuple) -> None:
        """Bullet's figure for a pair skipped in this step, into ``last`` (read on demand)."""
        a, b = ab
        keys = self._other_keys
        ka, kb = (a, keys[b]), (b, keys[a])
        last = self.last
        del last.pending[ka], last.pending[kb]
        vs = self.world.vehicles
        gate = 2.0 * self._r + self.pair_gate
        pts = p.getClosestPoints(vs[a].body, vs[b].body, gate, physicsClientId=self.client)
        if pts:
            d = pts[0][8] if len(pts) == 1 else min(q[8] for q in pts)
            dict.__setitem__(last, ka, d)
            dict.__setitem__(last, kb, d)

    def summary(self) -> dict:
        return {
            "min_distance": self.min_distance,
            "min_distance_time": self.min_time,
            "min_vehicle_distance": self.min_vehicle_distance,
            "collisions": self.collisions,
            "contact_steps": self.contact_steps,
            "per_obstacle": dict(self.per_obstacle),
            "per_vehicle": list(self.per_vehicle),
        }
