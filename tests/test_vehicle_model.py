"""The vehicle's lag distance and the margin the outer loop flies (flightvf.vehicle_model),
and its identification from the simulator (sim.identify)."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flightvf.params import FieldParams
from flightvf.vehicle_model import (
    NO_MARGIN,
    Margin,
    MarginPolicy,
    VehicleResponse,
    displaced_points,
    inflated_params,
    lag_distance,
    radial_bound,
    required_margin,
    safety_margin,
)

RESP = VehicleResponse(lag=0.2, accel=3.5, speed_max=3.0, radius=0.06)


def test_lag_distance_is_the_linear_lag_plus_the_braking_distance():
    assert lag_distance(0.0, RESP) == 0.0
    assert math.isclose(lag_distance(2.0, RESP), 2.0 * 0.2 + 4.0 / 7.0)
    assert lag_distance(-1.0, RESP) == 0.0  # moving apart needs no room


@given(st.floats(0.0, 5.0), st.floats(0.0, 5.0))
def test_margin_grows_with_approach_speed(w1, w2):
    pol = MarginPolicy(RESP, period=0.02, state_age=0.02, position_sigma=0.01)
    lo, hi = sorted((w1, w2))
    assert safety_margin(lo, pol) <= safety_margin(hi, pol)
    assert safety_margin(0.0, pol) == pytest.approx(0.01)


@settings(deadline=None)
@given(st.floats(0.0, 2.0))
def test_inflated_params_move_every_level_set_out_by_delta(delta):
    p = FieldParams(lam=0.1, B_in=0.05, B_in0=0.1)
    q = inflated_params(p, delta)
    assert q.lam == pytest.approx(p.lam + delta)
    for B, Bq in ((p.B_in, q.B_in), (p.B_in0, q.B_in0)):
        r = math.sqrt(2 * B + p.lam**2)
        rq = math.sqrt(2 * Bq + q.lam**2)
        assert rq == pytest.approx(r + delta, rel=1e-12)
    assert q.B_in0 > q.B_in > 0


def _disc(centre, radius=0.2, k=64):
    a = np.linspace(0.0, 2.0 * np.pi, k, endpoint=False)
    return np.column_stack([np.cos(a), np.sin(a)]) * radius + centre


def test_a_fast_far_obstacle_is_not_hidden_behind_a_slow_near_one():
    params = FieldParams(lam=0.1, B_in=0.05, B_in0=0.1)
    pol = MarginPolicy(RESP)
    near = _disc([0.6, 0.0])
    far = _disc([-1.6, 0.0])
    pts = np.vstack([near, far])
    vel = np.vstack([np.zeros_like(near), np.tile([2.0, 0.0], (len(far), 1))])
    mg = required_margin(np.zeros(2), pts, vel, np.zeros(2), params, pol)
    delta, w = mg.delta, mg.approach_speed
    assert w == pytest.approx(2.0, rel=1e-6)  # the far disc's own approach speed
    assert delta == pytest.approx(safety_margin(2.0, pol), rel=1e-6)
    # moving away it may still turn back: its speed counts, the vehicle's own motion too
    mg = required_margin(np.zeros(2), pts, -vel, np.zeros(2), params, pol)
    delta, w = mg.delta, mg.approach_speed
    assert w == pytest.approx(2.0, rel=1e-6)
    fast = vel[len(near) :]
    closer = _disc([-1.0, 0.0])
    mg = required_margin(np.zeros(2), closer, fast, np.array([1.0, 0.0]), params, pol)
    delta, w = mg.delta, mg.approach_speed
    assert w == pytest.approx(1.0, abs=0.05)  # flying away from it at 1 m/s


def test_an_approaching_point_out_of_reach_asks_for_no_margin():
    params = FieldParams(lam=0.1, B_in=0.05, B_in0=0.1)
    pol = MarginPolicy(RESP)
    far = _disc([-6.0, 0.0])
    vel = np.tile([0.5, 0.0], (len(far), 1))
    assert required_margin(np.zeros(2), far, vel, np.zeros(2), params, pol) == NO_MARGIN


@pytest.mark.parametrize(
    "bad",
    [dict(lag=-0.1), dict(accel=0.0), dict(speed_max=math.nan), dict(radius=-1.0)],
)
def test_response_rejects_bad_values_by_name(bad):
    kw = dict(lag=0.2, accel=3.0, speed_max=3.0, radius=0.1) | bad
    with pytest.raises(ValueError, match=next(iter(bad))):
        VehicleResponse(**kw)


def test_policy_rejects_an_unknown_mode():
    with pytest.raises(ValueError, match="mode"):
        MarginPolicy(RESP, mode="tuned")


def test_identified_lag_distance_bounds_the_measured_steps():
    """The shipped [response] of every airframe bounds fresh step responses of the
    simulator (speed-up and braking, horizontal and vertical)."""
    from sim.airframes import builtin_airframes, load_airframe
    from sim.identify import step_response

    for name in builtin_airframes():
        af = load_airframe(name)
        r = af.response
        assert r is not None, f"{name} has no [response]"
        v_xy = af.limits.max_velocity_xy
        for w, axis, kind in (
            (v_xy, "x", "brake"),
            (0.5 * v_xy, "x", "speed-up"),
            (0.5, "z", "brake"),
        ):
            s = step_response(name, w, axis, kind)
            lag, acc = (r.lag_xy, r.accel_xy) if axis == "x" else (r.lag_z, r.accel_z)
            bound = w * lag + w * w / (2.0 * acc)
            assert 0.0 < s.deficit <= bound + 1e-9, (name, axis, kind, w, s.deficit, bound)
            # and it is not a loose bound: within 40 % for large steps
            if w >= 0.5 * v_xy:
                assert s.deficit > 0.6 * bound


def test_displaced_points_keep_each_point_at_its_own_margin():
    """(L4): ‖p − o_i'‖ = r_i + δ − δ_i, and D^h of the displaced points has the gradient
    and time derivative of D^h over the offset distances."""
    from flightvf.smooth_distance import smooth_distance

    rng = np.random.default_rng(7)
    h = 0.2
    for n in (2, 3):
        p = rng.normal(size=n)
        pts = p + rng.normal(size=(12, n))
        vel = rng.normal(size=(12, n))
        per_point = rng.uniform(0.0, 0.8, 12)
        mg = Margin(float(per_point.max()), 1.0, 0.2, per_point)
        moved = displaced_points(p, pts, mg)
        r = np.linalg.norm(p - pts, axis=1)
        c = mg.delta - per_point
        np.testing.assert_allclose(np.linalg.norm(p - moved, axis=1), r + c, rtol=1e-12)

        def offset_D(q, t, pts=pts, vel=vel, c=c):
            # D^h (10) of ½(‖q − o_i(t)‖ + c_i)², the offsets held fixed
            d = 0.5 * (np.linalg.norm(q - (pts + t * vel), axis=1) + c) ** 2
            return float(np.sum(d ** (-1.0 / h)) ** (-h))

        sd = smooth_distance(p, moved, h, vel)
        eps = 1e-6
        grad = [(offset_D(p + eps * e, 0.0) - offset_D(p - eps * e, 0.0)) / (2 * eps)
                for e in np.eye(n)]  # fmt: skip
        np.testing.assert_allclose(float(sd.D_h), offset_D(p, 0.0), rtol=1e-9)
        np.testing.assert_allclose(np.asarray(sd.grad), grad, rtol=1e-5, atol=1e-9)
        dt = (offset_D(p, eps) - offset_D(p, -eps)) / (2 * eps)
        np.testing.assert_allclose(float(sd.dD_dt), dt, rtol=1e-5, atol=1e-9)
    # No margin, or a point at the vehicle: nothing moves.
    assert displaced_points(p, pts, NO_MARGIN) is pts
    at = np.vstack([p, pts[:1]])
    moved = displaced_points(p, at, Margin(0.5, 1.0, 0.2, np.array([0.0, 0.5])))
    np.testing.assert_array_equal(moved, at)


def test_a_vehicle_between_two_closing_obstacles_keeps_lambda():
    """Run 1746 of vehicle-cf2x: the vehicle starts between two obstacles 0.56 m and 0.72 m
    away, both closing, the farther one faster. With one margin for every point (λ + max δ_i)
    it fled the slow, nearer obstacle into the fast one and came 3.5 cm inside λ (0.065 m);
    each point at its own margin (L4) keeps λ."""
    pytest.importorskip("pybullet")
    from flightlab.campaign.sampling import sample_run
    from flightlab.campaign.sitl import fly_sitl
    from flightlab.campaign.spec import load_campaign

    sample = sample_run(load_campaign("vehicle-cf2x"), 1746)
    row = fly_sitl(sample)
    assert row["envelope"] == "in"  # labelled before it flies, from the draw
    assert row["min_true_distance"] >= sample.scenario["params"]["lam"]
    assert not row["body_contact"]


def test_a_points_position_uncertainty_adds_to_its_own_margin():
    """σ of (L3) per point: a track's 3σ bound adds to that point's δ_i only."""
    params = FieldParams(lam=0.1, B_in=0.05, B_in0=0.1)
    pol = MarginPolicy(RESP)
    pts = np.array([[0.8, 0.0], [-0.8, 0.0]])
    vel = np.array([[-1.0, 0.0], [1.0, 0.0]])  # both approach at 1 m/s
    base = required_margin(np.zeros(2), pts, vel, np.zeros(2), params, pol)
    unsure = required_margin(
        np.zeros(2), pts, vel, np.zeros(2), params, pol, uncertainty=np.array([0.0, 0.05])
    )
    assert unsure.delta == pytest.approx(base.delta + 0.05, rel=1e-9)
    assert unsure.per_point[0] == pytest.approx(base.per_point[0], rel=1e-12)


def test_radial_bound_is_three_sigma_of_the_distance_error():
    """3σ of r_i's error: the covariance along the line of sight only, not across it."""
    p = np.zeros(2)
    pts = np.array([[1.0, 0.0], [0.0, 2.0], [0.0, 0.0]])
    P = np.zeros((3, 2, 2))
    P[:] = np.diag([0.01**2, 0.05**2])  # sure along x, unsure along y
    b = radial_bound(p, pts, P)
    # at the point itself, with no line of sight, the trace: >= any direction's variance
    np.testing.assert_allclose(b, [0.03, 0.15, 3.0 * math.hypot(0.01, 0.05)])
    # Monte Carlo: the distance's spread is what the bound says
    rng = np.random.default_rng(1)
    o = pts[0] + rng.multivariate_normal(np.zeros(2), P[0], 200_000)
    assert np.std(np.linalg.norm(o - p, axis=1)) == pytest.approx(0.01, rel=0.02)


@settings(max_examples=60, deadline=None)
@given(
    st.integers(2, 3),
    st.integers(1, 40),
    st.integers(0, 2**31 - 1),
    st.floats(0.0, 0.3),
    st.booleans(),
)
def test_compiled_margin_equals_the_numpy_reference(n, N, seed, sigma, with_cov):
    """flightvf.margin_kernel gives required_margin's, radial_bound's, displaced_points'
    and the peak obstacle speed's numbers."""
    rng = np.random.default_rng(seed)
    params = FieldParams(v_r=float(rng.uniform(0.5, 2.0)), lam=0.1, B_in=0.05, B_in0=0.1)
    pol = MarginPolicy(RESP, period=0.02, state_age=0.01, position_sigma=sigma)
    p = rng.normal(size=n)
    pts = p + rng.normal(scale=0.8, size=(N, n))
    pts[0] = p if N > 3 else pts[0]  # a point at the vehicle: r = 0
    vel = rng.normal(size=(N, n))
    v = rng.normal(size=n)
    unc = None
    if with_cov:
        A = rng.normal(scale=0.02, size=(N, n, n))
        cov = A @ np.swapaxes(A, 1, 2)
        fast, ref = radial_bound(p, pts, cov), radial_bound(p, pts, cov, compiled=False)
        np.testing.assert_allclose(fast, ref, rtol=1e-10, atol=1e-15)
        unc = ref
    a = required_margin(p, pts, vel, v, params, pol, unc)
    b = required_margin(p, pts, vel, v, params, pol, unc, compiled=False)
    assert (a.per_point is None) == (b.per_point is None)
    assert a.delta == pytest.approx(b.delta, rel=1e-12, abs=1e-15)
    assert a.approach_speed == pytest.approx(b.approach_speed, rel=1e-12, abs=1e-15)
    assert a.width == pytest.approx(b.width, rel=1e-12, abs=1e-15)
    if a.per_point is not None:
        np.testing.assert_allclose(a.per_point, b.per_point, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(
            displaced_points(p, pts, a),
            displaced_points(p, pts, a, compiled=False),
            rtol=1e-12,
            atol=1e-15,
        )
    from flightvf.outer_loop import _peak_speed

    assert _peak_speed(vel) == pytest.approx(_peak_speed(vel, compiled=False), rel=1e-14)
    assert _peak_speed(vel[:0]) == 0.0


def test_margin_kernels_are_compiled_at_import_not_in_the_first_tick():
    """The commander's first tick must not compile (or load from the cache) the margin
    kernels (nor the tracker's estimate kernel): that cost 20 ms with a warm cache and
    seconds without, inside the loop.
    A fresh process, so that no earlier test has called them."""
    import subprocess
    import sys

    code = (
        "import numpy as np\n"
        "from flightvf import margin_kernel as mk\n"
        "from flightvf.vehicle_model import radial_bound\n"
        "if mk.numba is None: raise SystemExit(0)\n"
        "from flightvf.estimation import batch\n"
        "ks = (mk._point_margins, mk._radial_variances, mk._radial_bounds,\n"
        "      mk._displaced_points, mk._peak_speed, batch._estimate_rows)\n"
        "before = [len(k.signatures) for k in ks]\n"
        "assert all(before), before\n"
        "cov = np.zeros((5, 6, 6))\n"
        "radial_bound(np.zeros(3), np.ones((5, 3)), cov[:, :3, :3])  # the tracker's view\n"
        "radial_bound(np.zeros(3), np.ones((5, 3)), np.zeros((5, 3, 3)))\n"
        "assert [len(k.signatures) for k in ks] == before, 'compiled on a call'\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]


def test_policy_with_delays_is_replace_and_refuses_what_replace_refuses():
    from dataclasses import replace

    pol = MarginPolicy(RESP, mode="approach", period=0.02, state_age=0.01, position_sigma=0.03)
    got = pol.with_delays(0.025, 0.04)
    assert got == replace(pol, period=0.025, state_age=0.04)
    assert got.response is pol.response
    for bad in (math.inf, math.nan, -1.0):
        with pytest.raises(ValueError, match="period"):
            pol.with_delays(bad, 0.0)
        with pytest.raises(ValueError, match="state_age"):
            pol.with_delays(0.02, bad)


def test_compiled_margin_passes_refuse_mismatched_shapes():
    """The compiled loops index the covariances and per-point shares by the points'
    rows without bounds checks: a mismatched array must be refused, as numpy's
    broadcasting refuses it in the reference, not read out of bounds."""
    p, pts = np.zeros(3), np.ones((5, 3))
    for cov in (np.zeros((4, 3, 3)), np.zeros((5, 2, 2)), np.zeros((5, 3))):
        with pytest.raises(ValueError):
            radial_bound(p, pts, cov)
    short = Margin(0.2, 1.0, 0.1, np.zeros(4))
    with pytest.raises(ValueError):
        displaced_points(p, pts, short)
    pol = MarginPolicy(RESP, period=0.02)
    params = FieldParams()
    for vel, v in ((np.zeros((4, 3)), np.zeros(3)), (np.zeros((5, 3)), np.zeros(2))):
        with pytest.raises(ValueError):
            required_margin(p, pts, vel, v, params, pol)


@settings(max_examples=200, deadline=None)
@given(
    st.floats(0.01, 1.0),
    st.floats(1e-3, 0.5),
    st.floats(1e-3, 0.5),
    st.one_of(st.floats(-1.0, 5.0), st.sampled_from([0.0, math.nan, math.inf, 1e300])),
    st.one_of(st.floats(0.0, 3.0), st.sampled_from([math.nan, math.inf])),
)
def test_inflated_params_vector_is_the_kernel_vector_of_inflated_params(lam, B_in, gap, d, w):
    """The compiled tick's parameter vector for clearance λ + δ: the numbers of
    params_vector(inflated_params(...)) to the bit, and the same error where that raises."""
    from flightvf.field_kernel import params_vector
    from flightvf.vehicle_model import inflated_params, inflated_params_vector

    params = FieldParams(lam=lam, B_in=B_in, B_in0=B_in + gap)
    try:
        want = params_vector(inflated_params(params, d, w))
    except ValueError as exc:
        with pytest.raises(type(exc), match=re.escape(str(exc))):
            inflated_params_vector(params, d, w)
        return
    np.testing.assert_array_equal(inflated_params_vector(params, d, w), want)
