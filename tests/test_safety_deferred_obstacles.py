"""Vehicle-obstacle pairs measured only when their figure could be a contact or a new
minimum (SafetyMonitor.defer_obstacles) give the figures of measuring every step."""

from __future__ import annotations

import math

import pybullet as p
import pytest

from flightvf.scenario import scenario_from_dict
from sim.world import World

WALLS_AND_BOXES = {
    "name": "walls-and-boxes",
    "dimension": 3,
    "duration": 10.0,
    "start": [0.0, 0.0, 1.0],
    "curve": {"kind": "circle", "radius": 1.0, "center": [0.0, 0.0, 1.0]},
    "params": {"M": [[0, -1, 0], [1, 0, 0], [0, 0, 0]]},
    "obstacles": [
        {
            "id": "spinner",
            "shape": "box",
            "size": [0.6, 0.2, 0.4],
            "motion": {"offset": [1.2, 0.3, 1.0], "yaw_rate": 2.0},
        },
        {
            "id": "slider",
            "shape": "sphere",
            "radius": 0.25,
            "motion": {"offset": [0.0, 1.5, 1.0], "amplitude": [0.8, 0, 0], "omega": [1.5, 0, 0]},
        },
        {"id": "wall", "shape": "wall", "point": [0, -1.2, 0], "normal": [0, 1, 0]},
        {
            "id": "turning-wall",
            "shape": "wall",
            "point": [-2.5, 0, 0],
            "normal": [1, 0, 0],
            "motion": {"yaw_rate": 0.05},
        },
    ],
}


def _fly(scenario, defer: bool, read: bool, n: int = 3, steps: int = 1500) -> tuple:
    w = World(scenario, n_vehicles=n, airborne=True, spacing=0.6, seed=4)
    try:
        s = w.safety
        s.defer_obstacles = defer
        ids = list(s.per_obstacle)
        reads, deferred = [], 0
        for k in range(steps):
            if k % 240 == 0:
                a = 0.9 * k / 240
                for i, v in enumerate(w.vehicles):
                    v.set_velocity_setpoint(
                        [1.2 * math.cos(a + i), 1.2 * math.sin(a + 2 * i), 0.1 * math.cos(a)],
                        yaw_rate=1.0,
                    )
            w.step()
            deferred += sum(1 for key in s.last.pending if not key[1].startswith("vehicle:"))
            if read and k % 9 == 0:  # a reader now and then, as a scripted check would
                reads += [(k, i, j, s.last.get((i, j))) for i in range(n) for j in ids]
        last = {key: s.last.get(key) for key in list(s.last) if not key[1].startswith("vehicle:")}
        return s.summary(), list(s.events), last, reads, deferred, s.defer_obstacles
    finally:
        w.close()


@pytest.mark.parametrize("scenario", ["paper-2d-dynamic", "crossing-fast", "walls"])
def test_deferred_obstacle_pairs_give_the_figures_of_measuring_every_step(scenario):
    sc = scenario_from_dict(WALLS_AND_BOXES) if scenario == "walls" else scenario
    lazy = _fly(sc, True, read=True)
    eager = _fly(sc, False, read=True)
    assert lazy[4] > 500 and eager[4] == 0  # pairs were deferred
    assert lazy[5]  # an occasional reader does not switch deferral off
    assert lazy[:4] == eager[:4]
    unread = _fly(sc, True, read=False)
    assert unread[:3] == eager[:3]


def test_walls_scenario_has_contacts_and_close_passes():
    s, events, *_ = _fly(scenario_from_dict(WALLS_AND_BOXES), True, read=False)
    assert s["collisions"] >= 1 and any(not e.other.startswith("vehicle:") for e in events)
    assert all(math.isfinite(d) for d in s["per_obstacle"].values())


def test_a_reader_of_every_step_ends_deferral():
    w = World("paper-2d-dynamic", n_vehicles=2, airborne=True, seed=0)
    try:
        for _ in range(30):
            w.step()
            for i in range(2):
                w.safety.last.get((i, "square"))
        assert not w.safety.defer_obstacles
    finally:
        w.close()


def _thrown(defer: bool, vx: float, vy: float) -> tuple:
    """Three vehicles, motors off, thrown at up to 12-15 m/s and spinning through the
    walls scenario: contacts, bounces and fast passes."""
    w = World(scenario_from_dict(WALLS_AND_BOXES), n_vehicles=3, airborne=True, spacing=0.6)
    try:
        w.safety.defer_obstacles = defer
        for v in w.vehicles:
            v.disarm()
        w.step(1)
        for k, v in enumerate(w.vehicles):
            p.resetBaseVelocity(
                v.body, [vx * (k + 1) / 3, vy, 3.0], [5.0, 0, 3.0 * k], physicsClientId=w.client
            )
        deferred = 0
        for _ in range(240):
            w.step()
            deferred += len(w.safety.last.pending)
        s = w.safety
        last = {key: s.last.get(key) for key in list(s.last) if not key[1].startswith("vehicle:")}
        return s.summary(), list(s.events), last, deferred
    finally:
        w.close()


@pytest.mark.parametrize("vx, vy", [(-12.0, 0.0), (0.0, -12.0), (15.0, -3.0)])
def test_deferred_obstacle_pairs_miss_nothing_of_fast_thrown_vehicles(vx, vy):
    lazy, eager = _thrown(True, vx, vy), _thrown(False, vx, vy)
    assert lazy[3] > 500 and lazy[0]["collisions"] >= 1
    assert lazy[:3] == eager[:3]
