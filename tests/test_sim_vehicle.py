"""The simulated quadrotor: hover, velocity steps, heading, saturation, landing, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.world import World

DT = 1.0 / 240.0


def _hovering(airframe: str = "cf2x", **kw) -> World:
    w = World(airframe=airframe, airborne=True, positions=[(0.0, 0.0, 1.0)], **kw)
    w.run(2.0)
    return w


@pytest.mark.parametrize("airframe", ["cf2x", "generic_quad"])
def test_hover_holds_altitude_within_1cm_for_10s(airframe):
    w = _hovering(airframe)
    v = w.vehicles[0]
    z, xy = [], []
    for _ in range(round(10.0 / DT)):
        w.step()
        s = v._pos
        z.append(s[2])
        xy.append(math.hypot(s[0], s[1]))
    assert max(abs(zi - 1.0) for zi in z) < 0.01
    assert max(xy) < 0.01
    assert v.armed and not v.landed


def test_velocity_step_reaches_90_percent_within_1s_with_bounded_overshoot():
    w = _hovering()
    v = w.vehicles[0]
    assert v.set_velocity_setpoint([1.0, 0.0, 0.0])
    vx, vz = [], []
    for _ in range(round(4.0 / DT)):
        w.step()
        vx.append(v._lin[0])
        vz.append(v._lin[2])
    vx = np.array(vx)
    t90 = (np.argmax(vx >= 0.9) + 1) * DT
    assert vx.max() >= 0.9
    assert t90 <= 1.0, t90
    assert vx.max() <= 1.15  # overshoot at most 15 %
    assert abs(vx[-240:].mean() - 1.0) < 0.02  # integral action beats the rotor drag
    assert max(abs(x) for x in vz) < 0.1


def test_yaw_holds_while_translating():
    w = _hovering()
    v = w.vehicles[0]
    v.set_position_setpoint([0.0, 0.0, 1.0], yaw=0.7)
    w.run(3.0)
    assert abs(v.true_state.yaw - 0.7) < 0.01
    v.set_velocity_setpoint([0.8, -0.6, 0.2])  # no yaw given: hold the heading
    worst = 0.0
    for _ in range(round(4.0 / DT)):
        w.step()
        worst = max(worst, abs(v.true_state.yaw - 0.7))
    assert worst < 0.02
    assert np.allclose(v.true_state.vel, [0.8, -0.6, 0.2], atol=0.05)


def test_yaw_rate_setpoint_turns_at_that_rate():
    w = _hovering()
    v = w.vehicles[0]
    v.set_velocity_setpoint([0.0, 0.0, 0.0], yaw_rate=0.5)
    w.run(1.0)
    y0 = v.true_state.yaw
    w.run(2.0)
    turned = (v.true_state.yaw - y0) % (2 * math.pi)
    assert abs(turned - 1.0) < 0.03


def _worst_tilt_deg(w, v, seconds: float) -> float:
    worst = 0.0
    for _ in range(round(seconds / DT)):
        w.step()
        q = v._quat
        # tilt = angle between body z and world z: cos = 1 - 2(x² + y²)
        worst = max(worst, math.degrees(math.acos(1.0 - 2.0 * (q[0] ** 2 + q[1] ** 2))))
    return worst


@pytest.mark.parametrize("airframe", ["cf2x", "generic_quad"])
def test_saturation_does_not_flip_the_vehicle(airframe):
    w = _hovering(airframe)
    v = w.vehicles[0]
    lim = v.airframe.limits
    # Far beyond every limit, with a fast heading command.
    v.set_velocity_setpoint([40.0, -30.0, 20.0], yaw_rate=20.0)
    assert _worst_tilt_deg(w, v, 3.0) < lim.max_tilt_deg + 5.0
    s = v.true_state
    assert np.linalg.norm(s.vel[:2]) <= lim.max_velocity_xy * 1.05
    assert s.vel[2] <= lim.max_velocity_up * 1.05
    # A huge acceleration feed-forward and a 180 degree heading step at once.
    v.set_velocity_setpoint(
        [0.0, 0.0, 0.0], yaw=v.true_state.yaw + math.pi, accel_ff=[80, -80, -80]
    )
    assert _worst_tilt_deg(w, v, 1.0) < lim.max_tilt_deg + 5.0
    # and it recovers to a hover
    v.hold()
    w.run(8.0)
    s = v.true_state
    assert np.linalg.norm(s.vel) < 0.15
    assert abs(s.rpy[0]) < 0.05 and abs(s.rpy[1]) < 0.05
    assert s.pos[2] > 0.5


def test_takeoff_then_land_disarms_on_touchdown():
    w = World()
    v = w.vehicles[0]
    assert v.landed and not v.armed
    assert v.arm() and v.mode == "idle"
    w.run(1.0)
    assert v.landed  # idle rotors do not lift it
    v.takeoff(0.8)
    w.run(6.0)
    assert not v.landed and v.mode == "hold"
    assert abs(v.true_state.pos[2] - 0.8) < 0.03
    v.land()
    w.run(2.0)
    assert v.mode == "land" and v.armed
    w.run(4.0)
    assert v.landed and not v.armed
    assert v.true_state.pos[2] < v.rest_height + 0.01


def test_non_finite_setpoints_are_rejected_and_the_previous_one_kept():
    w = _hovering()
    v = w.vehicles[0]
    v.set_velocity_setpoint([0.3, 0.0, 0.0])
    assert not v.set_velocity_setpoint([math.nan, 0.0, 0.0])
    assert not v.set_velocity_setpoint([0.0, 0.0])
    assert not v.set_velocity_setpoint([0.0, 0.0, 0.0], yaw=math.inf)
    assert not v.set_position_setpoint(["a", 0.0, 0.0])
    w.run(2.0)
    assert abs(v.true_state.vel[0] - 0.3) < 0.03


def _script(seed: int) -> tuple[np.ndarray, np.ndarray]:
    w = World(n_vehicles=2, seed=seed)
    for v in w.vehicles:
        v.takeoff(1.0)
    w.run(2.0)
    w.vehicles[0].set_velocity_setpoint([0.5, 0.2, 0.0], yaw_rate=0.3)
    w.vehicles[1].set_position_setpoint([1.0, 1.0, 1.5], yaw=1.0)
    truth, est = [], []
    for _ in range(60):
        w.step(4)
        for v in w.vehicles:
            s, e = v.true_state, v.estimated_state()
            truth.append(np.concatenate([s.pos, s.vel, s.quat_xyzw, s.omega_body]))
            est.append(np.concatenate([e.pos, e.vel, e.quat_xyzw, e.omega_body]))
    w.close()
    return np.array(truth), np.array(est)


def test_same_seed_same_trajectory_bit_for_bit():
    t1, e1 = _script(3)
    t2, e2 = _script(3)
    assert np.array_equal(t1, t2)
    assert np.array_equal(e1, e2)
    _, e3 = _script(4)
    assert not np.array_equal(e1, e3)  # the estimate noise follows the seed


def test_estimated_state_is_noisy_truth_at_its_rate():
    w = _hovering()
    v = w.vehicles[0]
    errs = []
    for _ in range(200):
        w.step()
        e = v.estimated_state()
        errs.append(e.pos - v._pos)
        assert 0.0 < w.t - e.t <= v.estimate_period + 1e-9
    errs = np.array(errs)
    std = errs.std()
    assert 0.3 * w.state_noise.pos_std < std < 3.0 * w.state_noise.pos_std
