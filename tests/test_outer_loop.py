"""The one outer-loop law (flightvf.outer_loop): what the commander, the in-process
quadrotor runner and the campaign's quadrotor mode all send."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bridge.controller import FieldController
from bridge.mission import builtin_mission_path, load_mission
from flightlab.fly import scenario_loop_config
from flightvf.curves import Circle
from flightvf.outer_loop import OuterLoop, OuterLoopConfig, geofence, lift
from flightvf.params import FieldParams
from flightvf.scenario import builtin


@pytest.mark.parametrize("name", ["paper-2d-dynamic", "paper-3d-dynamic"])
def test_commander_and_campaign_send_the_same_setpoint(name):
    """The commander (mission file with the cf2x's [response]) and the campaign's
    quadrotor mode (the airframe file) fly one law: same state in, same setpoint out."""
    from dataclasses import replace

    from flightlab.campaign.sitl import margin_policy
    from sim.airframes import load_airframe

    mission = load_mission(builtin_mission_path(name))
    sc = builtin(name)
    af = load_airframe("cf2x")
    mission = replace(mission, response=af.vehicle_response(sc.dimension), margin="approach")
    commander = FieldController(mission, rate=50.0)
    policy = margin_policy(af, sc.dimension, 50.0, "approach")
    assert policy == commander.config.margin
    campaign = OuterLoop(
        sc.curve,
        sc.params,
        scenario_loop_config(
            sc, max_speed=mission.max_speed, geofence=mission.geofence, margin=policy
        ),
        method=sc.method,
        reverse=sc.reverse,
    )
    rng = np.random.default_rng(3)
    inflated = 0
    for k in range(40):
        t = 0.25 * k
        pos = np.array([*rng.uniform(-1.8, 1.8, 2), rng.uniform(0.6, 1.6)])
        v = rng.uniform(-1.0, 1.0, 3)
        pts, vel = sc.sample_obstacles(t)
        a = commander.compute(t, pos, pts, vel, v)
        b = campaign.step(t, pos, pts, vel, v)
        assert a.error is None and b.error is None
        np.testing.assert_array_equal(a.velocity, b.velocity)
        if a.accel is None:
            assert b.accel is None
        else:
            np.testing.assert_array_equal(a.accel, b.accel)
        assert a.saturated == b.saturated and a.margin == b.margin
        inflated += a.margin > 0
    assert inflated > 0  # the margin was exercised, not only the clear


def _loop(**kw):
    cfg = OuterLoopConfig(dimension=2, max_speed=kw.pop("max_speed", 2.0), **kw)
    return OuterLoop(Circle(1.0), FieldParams(v_r=1.0), cfg)


def test_two_d_field_is_lifted_with_altitude_hold_and_clamped():
    cfg = OuterLoopConfig(dimension=2, max_speed=1.0, altitude=1.0)
    v, sat = lift(np.array([0.9, 0.0]), np.array([0.0, 0.0, 0.0]), cfg)
    # v_z = 1.5 * 1 m, bounded by max_speed / 2, then the whole vector clamped
    assert math.isclose(np.linalg.norm(v), 1.0) and sat
    assert v[2] > 0 and math.isclose(v[2] / v[0], 0.5 / 0.9)
    v, sat = lift(np.array([0.6, 0.0]), np.array([0.0, 0.0, 1.0]), cfg)
    assert not sat and np.allclose(v, [0.6, 0.0, 0.0])


def test_field_larger_than_the_limit_is_clamped_and_flagged():
    loop = _loop(max_speed=0.5)
    out = loop.step(0.0, np.array([0.3, 0.0, 1.0]), np.zeros((0, 2)), np.zeros((0, 2)))
    assert out.error is None and out.saturated
    assert math.isclose(np.linalg.norm(out.velocity), 0.5)
    assert math.isclose(np.linalg.norm(out.F), 1.0)


def test_non_finite_obstacle_input_is_an_error_not_a_setpoint():
    loop = _loop()
    out = loop.step(0.0, np.array([0.3, 0.0, 1.0]), np.full((3, 2), np.nan), np.zeros((3, 2)))
    assert out.velocity is None and out.error


def test_geofence_zeroes_outward_velocity_and_acceleration():
    fence = (np.array([-1.0, -1.0, 0.0]), np.array([1.0, 1.0, 2.0]))
    a = np.array([1.0, 1.0, 1.0])
    v, a = geofence(np.array([1.0, 0.0, 2.0]), np.array([0.5, 0.5, 0.5]), fence, 3, a)
    assert np.allclose(v, [0.0, 0.5, 0.0]) and np.allclose(a, [0.0, 1.0, 0.0])


def test_config_rejects_bad_values_by_name():
    with pytest.raises(ValueError, match="max_speed"):
        OuterLoopConfig(dimension=3, max_speed=math.nan)
    with pytest.raises(ValueError, match="dimension"):
        OuterLoopConfig(dimension=4, max_speed=1.0)
    with pytest.raises(ValueError, match="geofence"):
        OuterLoopConfig(dimension=3, max_speed=1.0, geofence=([0, 0, 0], [0, 1, 1]))


def test_laps_count_the_unwrapped_witness_parameter():
    loop = _loop()
    for s in np.linspace(0.0, 4.0 * math.pi, 200):
        p = np.array([1.2 * math.cos(s), 1.2 * math.sin(s), 1.0])
        loop.step(0.0, p, np.zeros((0, 2)), np.zeros((0, 2)))
    assert abs(loop.laps.count - 2.0) < 0.02


def test_a_late_tick_and_a_stale_state_raise_the_margin():
    """(L3) charges w for the time the setpoint is held and for the age of the state: a
    commander that falls behind gets a larger δ, measured, not the configured period."""
    from flightvf.vehicle_model import MarginPolicy, VehicleResponse

    resp = VehicleResponse(lag=0.2, accel=3.5, speed_max=3.0)
    policy = MarginPolicy(resp, period=0.02, state_age=0.02)
    sc = builtin("paper-2d-dynamic")
    pts, vel = sc.sample_obstacles(0.0)
    centre = pts.mean(axis=0)
    pos = np.array([centre[0] + 0.9, centre[1], 1.0])
    v = np.array([-1.0, 0.0, 0.0])  # flying at the square

    def margins(dt: float, age: float | None) -> float:
        cfg = scenario_loop_config(sc, margin=policy)
        loop = OuterLoop(sc.curve, sc.params, cfg)
        loop.step(0.0, pos, pts, vel, v)
        return loop.step(dt, pos, pts, vel, v, state_age=age).margin

    on_time = margins(0.02, 0.02)
    assert on_time > 0.0
    assert margins(0.5, 0.02) > on_time + 0.3  # ~0.48 s more hold at w >= 1 m/s
    assert margins(0.02, 0.4) > on_time + 0.3  # a state 0.4 s old
    assert margins(0.02, None) == pytest.approx(on_time)


@given(
    st.lists(
        st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e300, 1e300)),
        min_size=0,
        max_size=20,
    )
)
def test_all_finite_is_numpy_isfinite_for_small_and_large_arrays(values):
    from flightvf.outer_loop import all_finite

    a = np.array(values, dtype=float)
    want = bool(np.all(np.isfinite(a)))
    assert all_finite(a) == want
    assert all_finite(a.reshape(-1, 1)) == want
    assert all_finite(None, a) == want
    with np.errstate(over="ignore"):  # large doubles become inf as float32
        a32 = a.astype(np.float32)
    assert all_finite(a32) == bool(np.all(np.isfinite(a32)))
