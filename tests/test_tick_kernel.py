"""The outer loop's tick in two compiled passes (flightvf.tick_kernel) gives the numbers
of the Python steps it replaces (``OuterLoop.step(..., compiled=False)``): tick after
tick, with the margin held across ticks, feed-forward on and off, the covariances or
none, 2-D and 3-D, and the same error where the inputs are bad."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flightlab.fly import scenario_loop_config
from flightvf import tick_kernel
from flightvf.outer_loop import OuterLoop
from flightvf.scenario import builtin
from flightvf.vehicle_model import MarginPolicy, VehicleResponse

RESP = VehicleResponse(lag=0.2, accel=3.5, speed_max=3.0)
pytestmark = pytest.mark.skipif(not tick_kernel.AVAILABLE, reason="numba not available")


def _pair(name: str, mode: str | None, feedforward: bool) -> tuple[OuterLoop, OuterLoop]:
    sc = builtin(name)
    policy = None if mode is None else MarginPolicy(RESP, mode=mode, period=0.02, state_age=0.01)
    loops = []
    for _ in range(2):
        cfg = scenario_loop_config(sc, margin=policy)
        from dataclasses import replace

        cfg = replace(cfg, accel_feedforward=feedforward)
        loops.append(OuterLoop(sc.curve, sc.params, cfg, method="safe", reverse=sc.reverse))
    return loops[0], loops[1]


def _same(a, b) -> None:
    """Two LoopOutputs agree: to rounding (the same compiled loops run in both)."""
    assert a.error == b.error
    if a.error is not None:
        return
    tol = dict(rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(a.velocity, b.velocity, **tol)
    assert (a.accel is None) == (b.accel is None)
    if a.accel is not None:
        np.testing.assert_allclose(a.accel, b.accel, **tol)
    np.testing.assert_allclose(a.F, b.F, **tol)
    assert a.saturated == b.saturated and a.outside_envelope == b.outside_envelope
    for name in ("margin", "approach_speed", "obstacle_speed", "uncertainty"):
        assert getattr(a, name) == pytest.approx(getattr(b, name), rel=1e-13, abs=1e-15), name
    for name in ("F", "Phi", "Psi", "grad_D_h", "witness_obstacle", "witness_curve"):
        np.testing.assert_allclose(getattr(a.terms, name), getattr(b.terms, name), **tol)
    for name in ("Theta", "Theta1", "Theta2", "B", "D_h", "dD_h_dt", "s_star", "C_phi", "D_O"):
        x, y = getattr(a.terms, name), getattr(b.terms, name)
        assert x == pytest.approx(y, rel=1e-13, abs=1e-15), name


@settings(max_examples=40, deadline=None)
@given(
    st.sampled_from(["paper-3d-dynamic", "paper-2d-dynamic", "paper-2d-static"]),
    st.sampled_from(["approach", "none", None]),
    st.booleans(),
    st.booleans(),
    st.integers(1, 60),
    st.integers(0, 2**31 - 1),
)
def test_compiled_tick_equals_the_python_steps(name, mode, feedforward, with_cov, N, seed):
    compiled, reference = _pair(name, mode, feedforward)
    n = compiled.config.dimension
    rng = np.random.default_rng(seed)
    centre = rng.uniform(-1.5, 1.5, n)
    body = rng.normal(scale=0.2, size=(N, n))
    spin = rng.normal(scale=0.4, size=n)
    margins = 0
    for k in range(8):
        t = 0.02 * k + (0.03 if k == 5 else 0.0)  # one late tick
        pts = np.ascontiguousarray(centre + body + t * spin)
        vel = np.ascontiguousarray(np.broadcast_to(spin, pts.shape))
        pos = np.array([*(centre + rng.normal(scale=0.5, size=n)), 1.0][:3])
        v = rng.normal(scale=0.8, size=3)
        cov = None
        if with_cov:
            A = rng.normal(scale=0.03, size=(N, n, n))
            cov = A @ np.swapaxes(A, 1, 2)
        age = float(rng.uniform(0.0, 0.05))
        a = compiled.step(t, pos, pts, vel, v, age, cov)
        b = reference.step(t, pos, pts, vel, v, age, cov, compiled=False)
        _same(a, b)
        margins += a.margin > 0
        assert compiled.laps.s_prev == pytest.approx(reference.laps.s_prev, rel=1e-13)
        assert compiled.governor._hold == pytest.approx(reference.governor._hold, rel=1e-13)


def test_the_margin_and_the_feedforward_are_both_exercised():
    """What the property test relies on happens: ticks with δ > 0 and ticks with dF/dt."""
    compiled, reference = _pair("paper-3d-dynamic", "approach", True)
    sc = builtin("paper-3d-dynamic")
    kinds = set()
    for k in range(60):
        t = 0.02 * k
        pts, vel = sc.sample_obstacles(t)
        c = pts.mean(axis=0)
        pos = c + np.array([0.6 + 0.02 * k, 0.0, 0.0])  # flying away from the cube
        v = np.array([-1.0 + 0.04 * k, 0.0, 0.0])
        cov = np.broadcast_to(1e-4 * np.eye(3), (len(pts), 3, 3)).copy()
        a = compiled._step_compiled(t, pos, pts, vel, v, 0.01, cov)
        assert a is not None  # the commander's inputs are the kernel's case
        b = reference.step(t, pos, pts, vel, v, 0.01, cov, compiled=False)
        _same(a, b)
        kinds.add((a.margin > 0, a.accel is not None))
    assert (True, False) in kinds and (False, True) in kinds


@pytest.mark.parametrize(
    "bad",
    ["nan_point", "inf_velocity", "short_velocities", "cov_shape", "no_vel", "infinite_hold"],
)
def test_bad_inputs_give_the_reference_error(bad):
    compiled, reference = _pair("paper-3d-dynamic", "approach", True)
    sc = builtin("paper-3d-dynamic")
    pts, vel = sc.sample_obstacles(0.0)
    pts, vel = pts.copy(), vel.copy()
    pos, v = pts.mean(axis=0) + np.array([0.3, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0])
    cov = np.zeros((len(pts), 3, 3))
    if bad == "nan_point":
        pts[3, 1] = math.nan
    elif bad == "inf_velocity":
        vel[2, 0] = math.inf
    elif bad == "short_velocities":
        vel = vel[:-1]
    elif bad == "cov_shape":
        cov = cov[:-1]
    elif bad == "infinite_hold":  # a held δ the inflated parameters cannot take
        for loop in (compiled, reference):
            loop.governor._hold = (-0.02, math.inf, 0.0, 0.0)
    else:
        v = None
    a = compiled.step(0.0, pos, pts, vel, v, 0.0, cov)
    b = reference.step(0.0, pos, pts, vel, v, 0.0, cov, compiled=False)
    assert a.error is not None and a.error == b.error


def test_tick_kernels_are_compiled_at_import_not_in_the_first_tick():
    """As the margin and field kernels: the first tick must not compile (seconds) or load
    the cache (tens of ms) inside the control loop. A fresh process."""
    import subprocess
    import sys

    code = (
        "import numpy as np\n"
        "from flightvf import tick_kernel as tk\n"
        "if not tk.AVAILABLE: raise SystemExit(0)\n"
        "from flightvf.outer_loop import OuterLoop\n"
        "from flightlab.fly import scenario_loop_config\n"
        "from flightvf.scenario import builtin\n"
        "from flightvf.vehicle_model import MarginPolicy, VehicleResponse\n"
        "ks = (tk._margin_pass, tk._field_pass, tk._tick_pass)\n"
        "before = [len(k.signatures) for k in ks]\n"
        "assert all(before), before\n"
        "sc = builtin('paper-3d-dynamic')\n"
        "pol = MarginPolicy(VehicleResponse(0.2, 3.5, 3.0), period=0.02)\n"
        "loop = OuterLoop(sc.curve, sc.params, scenario_loop_config(sc, margin=pol))\n"
        "pts, vel = sc.sample_obstacles(0.0)\n"
        "pos = pts.mean(axis=0) + np.array([0.4, 0.0, 0.0])\n"
        "cov = np.zeros((len(pts), 3, 3))\n"
        "out = loop.step(0.0, pos, pts, vel, np.array([-1.0, 0, 0]), 0.0, cov)\n"
        "assert out.error is None and out.margin > 0, out\n"
        "assert [len(k.signatures) for k in ks] == before, 'compiled on a call'\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]


def test_a_field_replaced_on_the_loop_is_the_one_evaluated():
    """The commander injects faults by replacing ``field`` on its loop: the compiled tick
    must not bypass it (it did, and the fault-injection hold never came)."""
    loop, _ = _pair("paper-3d-dynamic", "approach", True)
    sc = builtin("paper-3d-dynamic")
    pts, vel = sc.sample_obstacles(0.0)

    def broken(*args, **kw):
        raise ArithmeticError("injected")

    loop.field = broken
    out = loop.step(0.0, pts.mean(axis=0) + [0.5, 0, 0], pts, vel, np.zeros(3))
    assert out.error == "ArithmeticError: injected"


def _five_loops(p, O, V, v, P, coefficients):
    """What the fused margin pass replaces: the margin kernel's loops one after the other."""
    from flightvf import margin_kernel as mk

    N = len(O)
    unc = np.empty(N) if P is not None else np.zeros(0)
    largest = 0.0
    if P is not None:
        mk._radial_bounds(p, O, P, 3.0, unc)
        largest = float(np.max(unc))
    peak = float(mk._peak_speed(V))
    rows = np.empty((N, 4))
    mk._point_margins(p, O, V, v, unc, *coefficients, rows)
    k = int(np.argmax(rows[:, 3]))
    return k, largest, peak, rows[k, 3], rows[k, 1], rows[k, 2], rows[:, 3]


@settings(max_examples=200, deadline=None)
@given(
    st.integers(2, 3),
    st.integers(1, 40),
    st.booleans(),
    st.sampled_from(["none", "nan_point", "nan_velocity", "nan_cov", "at_p"]),
    st.integers(0, 2**31 - 1),
)
def test_the_fused_margin_pass_is_the_five_loops_to_the_bit(n, N, with_cov, special, seed):
    """One loop over the points gives the bits of the margin kernel's five passes (radial
    bounds, their largest, peak speed, point margins, argmax), NaN where they give NaN."""
    rng = np.random.default_rng(seed)
    p = rng.normal(size=n)
    O = rng.normal(size=(N, n))
    V = rng.normal(scale=0.5, size=(N, n))
    v = rng.normal(size=n)
    A = rng.normal(scale=0.05, size=(N, n, n))
    P = A @ np.swapaxes(A, 1, 2) if with_cov else None
    j = int(rng.integers(N))
    if special == "nan_point":
        O[j, 0] = math.nan
    elif special == "nan_velocity":
        V[j, -1] = math.nan
    elif special == "nan_cov" and P is not None:
        P[j, 0, 0] = math.nan
    elif special == "at_p":
        O[j] = p
    c = tuple(float(x) for x in rng.uniform(0.0, 0.5, 7))
    ws = tick_kernel.TickWorkspace().fit(N, n)
    got = tick_kernel.margin_pass(ws, p, O, V, v, P, c)
    want = _five_loops(p, O, V, v, P, c)
    np.testing.assert_array_equal(got, want[:6])
    np.testing.assert_array_equal(ws.share, want[6])
    no_margin = tick_kernel.margin_pass(ws, p, O, V, v, P, None)
    np.testing.assert_array_equal(no_margin[:3], (-1, *want[1:3]))


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.floats(0.0, 0.1), min_size=1, max_size=6),
    st.lists(st.one_of(st.none(), st.floats(0.0, 0.2), st.just(math.inf)), min_size=6),
)
def test_measured_coefficients_are_those_of_the_measured_policy(gaps, ages):
    """The compiled tick's margin coefficients, tick after tick (late ticks, stale
    states): margin_coefficients of the policy measured_policy builds, to the bit, and
    both governors' clocks advance alike."""
    from flightvf.outer_loop import MarginGovernor
    from flightvf.params import FieldParams
    from flightvf.vehicle_model import margin_coefficients

    policy = MarginPolicy(RESP, period=0.02, state_age=0.01, position_sigma=0.003)
    fast, ref = MarginGovernor(FieldParams(), policy), MarginGovernor(FieldParams(), policy)
    t = 0.0
    for gap, age in zip(gaps, ages):
        t += gap
        want = margin_coefficients(ref.params, ref.measured_policy(t, age))
        assert fast.measured_coefficients(t, age) == want
        assert fast._t_last == ref._t_last
