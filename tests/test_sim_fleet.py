"""The compiled fleet step (sim.fleet) flies exactly like the Python reference (Vehicle._pre_step).

Same arithmetic in the same order, so the trajectories are compared bit for bit;
the tolerance below (1e-12) only leaves room for a libm that rounds a sin/cos/atan2
differently from the one numba links.
"""

import math

import numpy as np
import pybullet as p
import pytest

from sim import control, fleet
from sim.wind import Wind
from sim.world import World

pytestmark = pytest.mark.skipif(not fleet.AVAILABLE, reason="numba not installed")


def _fly(compiled: bool, airframe: str, **kw) -> np.ndarray:
    w = World("paper-2d-dynamic", n_vehicles=3, airframe=airframe, seed=2, compiled=compiled, **kw)
    try:
        for v in w.vehicles:
            v.takeoff(1.0)
        rec = []
        for k in range(240 * 7):
            if k == 240 * 3:
                w.vehicles[0].set_velocity_setpoint(
                    [0.8, 0.3, 0.1], yaw_rate=0.7, accel_ff=[0.2, 0, 0]
                )
                w.vehicles[1].land()
                w.vehicles[2].set_position_setpoint([0.5, 1.0, 1.5], yaw=2.5)
            if k == 240 * 5:
                w.vehicles[0].set_velocity_setpoint([-40.0, 0.0, 0.0], yaw=3.0)  # saturates
                w.vehicles[2].disarm()  # falls
            w.step()
            rows = []
            for v in w.vehicles:
                s = v.true_state
                rows.append(np.concatenate([s.pos, s.vel, s.quat_xyzw, v.rpm, [v.control.thrust]]))
            rec.append(np.concatenate(rows))
        modes = [(v.mode, v.landed, v.t_armed) for v in w.vehicles]  # t_armed: the kernel's
        return np.array(rec), modes, [v.control.i_vel for v in w.vehicles]
    finally:
        w.close()


@pytest.mark.parametrize(
    "airframe, kw",
    [
        ("cf2x", {}),
        ("generic_quad", {"ground_effect": True}),
        ("cf2x", {"drag": False}),
        ("cf2x", {"wind": Wind(mean=(1.5, 0.0, 0.0), gust_std=0.4, gust_tau=1.0)}),
    ],
)
def test_compiled_fleet_equals_python_reference(airframe, kw):
    a, modes_a, iv_a = _fly(True, airframe, **kw)
    b, modes_b, iv_b = _fly(False, airframe, **kw)
    assert modes_a == modes_b
    assert np.allclose(iv_a, iv_b, rtol=0, atol=1e-12)
    assert np.allclose(a, b, rtol=1e-12, atol=1e-12), np.abs(a - b).max()


def test_row_inputs_follow_the_vehicle():
    """Mode, landed and wind are set on the vehicle and read by the kernel from its row."""
    w = World(n_vehicles=2, seed=0)
    try:
        v = w.vehicles[1]
        row = w._fleet_state[1]
        tail = fleet.ROW_TAIL
        assert row[tail : tail + 2].tolist() == [fleet.MODE_DISARMED, 1.0]
        v.arm()
        assert row[tail] == fleet.MODE_IDLE
        v.takeoff(1.0)
        assert row[tail] == fleet.MODE_ACTIVE and v._clear_above == math.inf
        w.step(240)
        assert not v.landed and row[tail + 1] == 0.0
        assert v.t_armed == row[fleet.ROW_T_ARMED] > 0.9
        v.wind = (1.0, 2.0, 3.0)
        assert row[tail + 3 : tail + 6].tolist() == [1.0, 2.0, 3.0]
        v.disarm()
        assert row[tail] == fleet.MODE_DISARMED
    finally:
        w.close()


def test_state_slots_agree():
    assert control._SLOTS == fleet.SLOTS and control._NX == fleet.NX


def test_controller_attributes_are_views_of_the_world_rows():
    w = World(n_vehicles=2, airborne=True, seed=0)
    try:
        v = w.vehicles[1]
        v.set_velocity_setpoint([0.3, -0.2, 0.1], yaw_rate=0.4)
        lo, n = fleet.SLOTS["vel_sp"]
        assert w._ctl_state[1, lo : lo + n].tolist() == [0.3, -0.2, 0.1]
        w.step(24)
        assert v.control.thrust == w._ctl_state[1, fleet.SLOTS["thrust"][0]] > 0.0
        assert v.rpm == tuple(w._rpm[1].tolist())
        assert w.vehicles[0].control.vel_sp == [0.0, 0.0, 0.0]
    finally:
        w.close()


def _truth_flight(compiled: bool, defer: bool = True, read: bool = True) -> tuple:
    """Eight vehicles in two converging rows past a box: pairs come within the gate,
    some collide, and the minimum centre distance falls step by step. Every step, each
    pair within the gate is read from ``last`` as the SITL truth reads it."""
    sc = {
        "name": "pairs",
        "dimension": 3,
        "duration": 10.0,
        "start": [0.0, 0.0, 1.0],
        "curve": {"kind": "circle", "radius": 1.0, "center": [0.0, 0.0, 1.0]},
        "params": {"M": [[0, -1, 0], [1, 0, 0], [0, 0, 0]]},
        "obstacles": [
            {"id": "box", "shape": "box", "size": [0.3, 0.3, 0.3], "motion": {"offset": [0, 1, 1]}}
        ],
    }
    from flightvf.scenario import scenario_from_dict  # noqa: PLC0415

    pos = [(0.4 * i, 0.0, 1.0) for i in range(4)] + [(0.4 * i + 0.2, 1.2, 1.0) for i in range(4)]
    w = World(scenario_from_dict(sc), n_vehicles=8, airborne=True, positions=pos, compiled=compiled)
    try:
        s = w.safety
        s.defer_pairs = defer
        gate = 2.0 * w.airframe.collision_radius + s.pair_gate
        for i, v in enumerate(w.vehicles):
            v.set_velocity_setpoint([0.05 * i, 0.6 if i < 4 else -0.6, 0.0])
        reads, deferred = [], 0
        for _ in range(600):
            w.step()
            deferred += len(s.last.pending)
            if not read:
                continue
            vs = w.vehicles
            for a in range(8):
                for b in range(a + 1, 8):
                    if math.dist(vs[a]._pos, vs[b]._pos) < gate:
                        reads.append((w.n_steps, a, b, s.last.get((a, f"vehicle:{b}"))))
        # Read with get: a deferred obstacle pair is measured when read (sim.safety).
        obstacle_last = {k: s.last.get(k) for k in list(s.last) if not k[1].startswith("vehicle:")}
        return s.summary(), list(s.events), obstacle_last, reads, deferred
    finally:
        w.close()


def test_vehicle_pair_truth_of_the_compiled_fleet_equals_the_python_loop():
    """The compiled broad phase only skips pairs that cannot change a figure: the
    recorded minimum distances, contacts, obstacle distances and every in-gate pair
    figure read in its step are the same floats."""
    a = _truth_flight(True)
    b = _truth_flight(False)
    assert a[0]["collisions"] >= 1 and any(e.other.startswith("vehicle:") for e in a[1])
    assert math.isfinite(a[0]["min_vehicle_distance"]) and a[0]["min_vehicle_distance"] <= 0.0
    assert a == b


def test_deferred_vehicle_pairs_give_the_figures_of_measuring_every_step():
    """Skipping Bullet for pairs whose bound rules out a contact or a new minimum, and
    measuring them only when read, changes no figure: minimum, contacts, events, and the
    distance of every pair in the gate read in its step (what the SITL truth folds)."""
    lazy = _truth_flight(True, defer=True)
    eager = _truth_flight(True, defer=False)
    assert lazy[4] > 100 and eager[4] == 0  # pairs were skipped
    assert lazy[:4] == eager[:4]
    assert len(lazy[3]) > 1000
    unread = _truth_flight(True, defer=True, read=False)  # nothing measured on demand
    assert unread[4] > 100 and unread[:3] == eager[:3]


def test_the_sitl_truth_folds_the_same_pair_figures_with_deferred_pairs():
    from sim.sitl.truth import TruthRecorder  # noqa: PLC0415

    def fly(defer: bool) -> tuple:
        pos = [(0.3 * i, 0.0, 1.0) for i in range(5)]
        w = World(n_vehicles=5, airborne=True, positions=pos)
        try:
            w.safety.defer_pairs = defer
            truth = TruthRecorder(w)
            for i, v in enumerate(w.vehicles):
                v.set_velocity_setpoint([0.15 * (2 - i), 0.05 * i, 0.0])
            deferred = 0
            for _ in range(480):
                w.step()
                deferred += len(w.safety.last.pending)
                truth.update()
            return (
                dict(truth.min_pair_body),
                dict(truth.min_pair_center),
                w.safety.summary(),
                deferred > 0,
            )
        finally:
            w.close()

    lazy, eager = fly(True), fly(False)
    assert lazy[3] and not eager[3]
    assert lazy[:3] == eager[:3]
    assert min(lazy[0].values()) <= 0.0 < max(lazy[0].values())  # contacts and clear pairs


def _fast_pair_flight(defer: bool, speed: float, gap: float) -> tuple:
    """Vehicles 0 and 1 touch at the start (the minimum so far is a contact); then 2 and 3,
    ``gap`` m apart, fly at each other at ``speed`` m/s each (set on the bodies, motors off)."""
    pos = [(0.0, 0.0, 1.0), (0.1, 0.0, 1.0), (0.0, 3.0, 1.0), (gap, 3.0, 1.0)]
    w = World(n_vehicles=4, airborne=True, positions=pos, seed=0)
    try:
        w.safety.defer_pairs = defer
        for v in w.vehicles:
            v.disarm()
        w.step(1)
        for k, s in ((2, speed), (3, -speed)):
            p.resetBaseVelocity(w.vehicles[k].body, [s, 0, 0], [0, 0, 0], physicsClientId=w.client)
        deferred = 0
        for _ in range(60):
            w.step()
            deferred += len(w.safety.last.pending)
        return w.safety.summary(), list(w.safety.events), deferred
    finally:
        w.close()


@pytest.mark.parametrize("speed, gap", [(8.0, 1.05), (10.0, 1.025), (12.0, 1.075)])
def test_deferred_pairs_miss_no_contact_of_a_fast_closing_pair(speed, gap):
    """A pair is deferred on a bound of its distance after the step: the centres it is
    computed from must be the bodies' after the step too. From the centres read before
    the step, a pair closing at 16-24 m/s (more than the bound's 5.4 cm of slack for cf2x in
    one step) had its first contact step unrecorded and its event a step late."""
    lazy = _fast_pair_flight(True, speed, gap)
    eager = _fast_pair_flight(False, speed, gap)
    assert lazy[2] > 0 and eager[2] == 0
    assert any(e.vehicle == 2 for e in eager[1])
    assert lazy[:2] == eager[:2]


@pytest.mark.parametrize("compiled", [True, False])
def test_step_with_after_step_is_step_one_then_the_callback(compiled):
    """``World.step(n, after_step)`` (the SITL's lockstep tick) is ``n`` calls of
    ``step(1)`` each followed by ``after_step(t)``, bit for bit: a callback that steers the
    vehicle from what it reads, with both obstacle sensors on."""

    def run(one_at_a_time: bool) -> list:
        seen: list = []
        with World("paper-3d-dynamic", n_vehicles=1, compiled=compiled) as w:
            v = w.vehicles[0]
            v.arm()
            v.takeoff(1.0)

            def after(t: float) -> None:
                s = v.true_state
                seen.append((t, w.t, *s.pos.tolist(), *s.vel.tolist()))
                if len(seen) % 7 == 0:
                    v.set_velocity_setpoint(np.array([0.3, -0.2, 0.1]) * math.sin(t))
                obs = w.obstacle_observations(0)
                seen.append((len(obs.points), len(obs.poses)))

            for _ in range(40):
                if one_at_a_time:
                    for _ in range(10):
                        w.step(1)
                        after(w.t)
                else:
                    w.step(10, after)
            seen.append(tuple(v.estimated_state().pos.tolist()))
        return seen

    assert run(True) == run(False)
