"""Ground truth of a simulator run, for flight tests and the demo: what really happened.

The commander logs what it *believes* (its state estimate, its obstacle tracks); this
recorder keeps what the world *did*, straight from the simulator. The flight is what
counts: minima are taken while the vehicle is armed (a 2-D scenario's obstacle prisms
reach the ground and may sweep over a landed vehicle); every collision is kept, split
into ``collisions`` (a vehicle involved was armed) and ``collisions_disarmed``.

- every physics step (cheap float work): the minimum true distance per vehicle and
  obstacle, as two figures -- ``body``: between the collision shapes (Bullet, from
  ``world.safety``; <= 0 is a contact) and ``center``: from the vehicle's centre to the
  obstacle's true geometry (``flightvf.geometry``; the figure to compare with the
  vehicle radius plus a margin, and with the kinematic runner's ``min_true_distance``);
  per vehicle pair the minimum centre distance and body distance; collision events;
- every ``period`` simulated seconds a row of ``truth.csv``: t, then per vehicle its
  true position, velocity, armed flag, flight mode, and per obstacle its centre and
  both distances to each vehicle.

:meth:`TruthRecorder.write` puts ``truth.csv`` and ``truth.json`` (the minima, when
they happened, collisions, the world's safety summary) into a directory. Wired into
the simulator CLI as ``--truth-dir DIR`` (written at exit, also on SIGTERM);
``flightlab.demo.read_truth`` reads the files back.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

__all__ = ["TruthRecorder"]


def _finite_or_str(x: float) -> float | str:
    return x if math.isfinite(x) else str(x)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, float):
        return _finite_or_str(x)
    return x


def _event(e) -> dict:
    return {"t": e.t, "vehicle": e.vehicle, "other": e.other, "distance": e.distance}


class TruthRecorder:
    """Records a ``sim.world.World``'s ground truth; call :meth:`update` after each step."""

    def __init__(self, world, period: float = 0.05) -> None:
        if not (math.isfinite(period) and period >= 0.0):
            raise ValueError(f"period: must be >= 0 s, got {period!r}")
        self.world = world
        self.period = float(period)
        self.radius = float(world.airframe.collision_radius)
        self.vehicles = list(world.vehicles)
        self.obstacles = [ob.obstacle for ob in world.obstacles]
        self.obstacle_bodies = list(world.obstacles)
        self.dim = int(world.obstacles.dimension) if len(self.obstacles) else 3
        k, m = len(self.vehicles), len(self.obstacles)
        self.min_center = [[math.inf] * m for _ in range(k)]
        self.min_center_t = [[math.nan] * m for _ in range(k)]
        self.min_body = [[math.inf] * m for _ in range(k)]
        self.pairs = [(a, b) for a in range(k) for b in range(a + 1, k)]
        self.min_pair_center = {pr: math.inf for pr in self.pairs}
        self.min_pair_center_t = {pr: math.nan for pr in self.pairs}
        self.min_pair_body = {pr: math.inf for pr in self.pairs}
        self.rows: list[list] = []
        self.flight_events: list = []  # collisions while the vehicle (either of a pair) was armed
        self.ground_events: list = []  # ... and with every vehicle involved disarmed
        self._seen_events = 0
        self.steps = 0
        self._next_row = -math.inf
        # The centre distance uses the obstacle's exact geometry; it is evaluated at
        # most every ``check_period`` s unless the vehicle is within ``near`` of it.
        self.near = 1.0
        self.check_period = 0.02
        self._next_check = [[-math.inf] * m for _ in range(k)]
        self._deferred: list[tuple] = []  # steps taken by defer(), not yet folded in
        self._keys = [[(i, ob.id) for ob in self.obstacles] for i in range(k)]

    # ------------------------------------------------------------------ record
    def update(self, t: float | None = None) -> None:
        """Fold in the world's state after a step (and add a row when one is due)."""
        self._apply(self._capture(self.world.t if t is None else t))

    def defer(self, t: float) -> None:
        """What :meth:`update` reads, taken now and folded in at :meth:`fold`: a lockstep
        tick sends its telemetry first and records the truth of its steps while the
        commander computes. With several vehicles it is :meth:`update` (a pair's Bullet
        figure is measured on demand, only until the next step)."""
        if self.pairs:
            self.update(t)
        else:
            self._deferred.append(self._capture(t))

    def fold(self) -> None:
        """Apply the steps :meth:`defer` took, in order."""
        recs, self._deferred = self._deferred, []
        for rec in recs:
            self._apply(rec)

    def _capture(self, t: float) -> tuple:
        """(t, per vehicle (armed, position, velocity, mode), per vehicle and obstacle
        Bullet's distance at this step or None, how many collision events so far)."""
        safety = self.world.safety
        last = safety.last
        # List comprehensions over keys built once: this runs after every physics step of
        # a lockstep tick (the generators and key tuples cost ~1.5 us a step). With no
        # pair deferred, PairDistances.get is the dict's own get plus its read mark.
        if last.pending:
            get = last.get
        else:
            last.touched = True
            get = last.dict_get
        vehicles = [(v.armed, v._pos, v._lin, v.mode) for v in self.vehicles]
        bodies = [[get(key) for key in keys] for keys in self._keys]
        return t, vehicles, bodies, len(safety.events)

    def _apply(self, rec: tuple) -> None:
        t, vehicles, bodies, n_events = rec
        w = self.world
        self.steps += 1
        dim = self.dim
        events = w.safety.events
        while self._seen_events < n_events:
            e = events[self._seen_events]
            self._seen_events += 1
            armed = vehicles[e.vehicle][0]
            if e.other.startswith("vehicle:"):
                armed = armed or vehicles[int(e.other.split(":")[1])][0]
            (self.flight_events if armed else self.ground_events).append(e)
        centre: dict[tuple[int, int], float] = {}  # this step's centre distances (the row's too)
        for i, (armed, pos, _, _) in enumerate(vehicles):
            if not armed:
                continue  # on the ground, motors off: not part of the flight
            for j, ob in enumerate(self.obstacles):
                d = bodies[i][j]
                if d is not None and d < self.min_body[i][j]:
                    self.min_body[i][j] = d
                if d is not None and d > self.near and t < self._next_check[i][j]:
                    continue
                dc = centre[(i, j)] = float(ob.true_distance(np.asarray(pos[:dim], dtype=float), t))
                self._next_check[i][j] = t + self.check_period
                if dc < self.min_center[i][j]:
                    self.min_center[i][j] = dc
                    self.min_center_t[i][j] = t
        if self.pairs:
            self._pairs_update(t)  # only ever applied at once (see defer)
        if t >= self._next_row - 1e-12:
            self._next_row = t + self.period
            self.rows.append(self._row(rec, centre))

    def _pairs_update(self, t: float) -> None:
        w = self.world
        last = w.safety.last
        dim = self.dim
        r2 = 2.0 * self.radius
        gate = r2 + w.safety.pair_gate
        for a, b in self.pairs:
            if not (self.vehicles[a].armed or self.vehicles[b].armed):
                continue
            pa, pb = self.vehicles[a]._pos, self.vehicles[b]._pos
            if dim == 2:
                dc = math.hypot(pa[0] - pb[0], pa[1] - pb[1])
            else:
                dc = math.dist(pa, pb)
            if dc < self.min_pair_center[(a, b)]:
                self.min_pair_center[(a, b)] = dc
                self.min_pair_center_t[(a, b)] = t
            d3 = math.dist(pa, pb)
            # Bullet's figure is this step's only while the centres are within the gate.
            db = last.get((a, f"vehicle:{b}"), d3 - r2) if d3 < gate else d3 - r2
            if db < self.min_pair_body[(a, b)]:
                self.min_pair_body[(a, b)] = db

    def _row(self, rec: tuple, centre: dict[tuple[int, int], float]) -> list:
        """A truth.csv row; ``centre`` holds the centre distances this step already took
        (the same function at the same point and time: the check and the row period are
        both 0.02 s in a flight, and each evaluation costs ~18 us)."""
        t, vehicles, bodies, _ = rec
        row: list = [round(t, 6)]
        for armed, pos, lin, mode in vehicles:
            row += [*pos, *lin, int(armed), mode]
        dim = self.dim
        for j, (ob, body) in enumerate(zip(self.obstacles, self.obstacle_bodies)):
            pos, _ = body.pose(t)
            row += list(pos)
            for i, (_, vpos, _, _) in enumerate(vehicles):
                dc = centre.get((i, j))
                if dc is None:
                    dc = float(ob.true_distance(np.asarray(vpos[:dim], dtype=float), t))
                d = bodies[i][j]
                row += [dc, math.inf if d is None else d]
        return row

    def header(self) -> list[str]:
        cols = ["t"]
        for i in range(len(self.vehicles)):
            cols += [f"v{i}_{c}" for c in ("x", "y", "z", "vx", "vy", "vz", "armed", "mode")]
        for ob in self.obstacles:
            cols += [f"{ob.id}_x", f"{ob.id}_y", f"{ob.id}_z"]
            for i in range(len(self.vehicles)):
                cols += [f"{ob.id}_v{i}_center", f"{ob.id}_v{i}_body"]
        return cols

    # ------------------------------------------------------------------ output
    def summary(self) -> dict:
        """The run's ground-truth figures (JSON-ready; inf/nan as strings)."""
        self.fold()
        safety = self.world.safety
        per_vehicle = []
        for i in range(len(self.vehicles)):
            per_ob = {
                ob.id: {
                    "min_center_distance": _finite_or_str(self.min_center[i][j]),
                    "min_center_distance_t": _finite_or_str(self.min_center_t[i][j]),
                    "min_body_distance": _finite_or_str(self.min_body[i][j]),
                }
                for j, ob in enumerate(self.obstacles)
            }
            dc = min(self.min_center[i], default=math.inf)
            db = min(self.min_body[i], default=math.inf)
            per_vehicle.append(
                {
                    "index": i,
                    "min_center_distance": _finite_or_str(dc),
                    "min_body_distance": _finite_or_str(db),
                    "obstacles": per_ob,
                }
            )
        pairs = [
            {
                "vehicles": [a, b],
                "min_center_distance": _finite_or_str(self.min_pair_center[(a, b)]),
                "min_center_distance_t": _finite_or_str(self.min_pair_center_t[(a, b)]),
                "min_body_distance": _finite_or_str(self.min_pair_body[(a, b)]),
            }
            for a, b in self.pairs
        ]
        allc = [d for row in self.min_center for d in row]
        allb = [d for row in self.min_body for d in row]
        return {
            "t": self.world.t,
            "steps": self.steps,
            "dimension": self.dim,
            "vehicle_radius": self.radius,
            "min_center_distance": _finite_or_str(min(allc, default=math.inf)),
            "min_body_distance": _finite_or_str(min(allb, default=math.inf)),
            "min_pair_center_distance": _finite_or_str(
                min(self.min_pair_center.values(), default=math.inf)
            ),
            "min_pair_body_distance": _finite_or_str(
                min(self.min_pair_body.values(), default=math.inf)
            ),
            "collisions": len(self.flight_events),
            "collision_events": [_event(e) for e in self.flight_events],
            "collisions_disarmed": len(self.ground_events),
            "collision_events_disarmed": [_event(e) for e in self.ground_events],
            "safety": {k: _jsonable(v) for k, v in safety.summary().items()},
            "vehicles": per_vehicle,
            "pairs": pairs,
            "obstacles": [ob.id for ob in self.obstacles],
            "rows": len(self.rows),
            "period": self.period,
        }

    def write(self, directory: str | Path) -> tuple[Path, Path]:
        """``truth.csv`` and ``truth.json`` into ``directory`` (created); returns both paths."""
        self.fold()
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        csv_path, json_path = d / "truth.csv", d / "truth.json"
        with open(csv_path, "w", newline="") as f:
            wr = csv.writer(f)
            wr.writerow(self.header())
            for row in self.rows:
                wr.writerow([f"{x:.6g}" if isinstance(x, float) else x for x in row])
        tmp = json_path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(self.summary(), indent=2) + "\n")
        tmp.replace(json_path)
        return csv_path, json_path
