"""Kinematic runner: RK4 accuracy, step bookkeeping, metrics on hand-checkable cases,
the obstacle_source hook, and safety of the safe field on a blocked path."""

import math

import numpy as np
import pytest

from flightvf.runner import compute_metrics, integrate, rk4_step, run_kinematic
from flightvf.scenario import loads_scenario

CIRCLE = """
name = "circle"
dimension = 2
duration = 6.283185307179586
start = [1.0, 0.0]
[curve]
kind = "circle"
radius = 1.0
{obstacles}
"""

CENTER_BOX = """
[[obstacles]]
id = "box"
shape = "box"
size = [0.4, 0.4]
spacing = 0.05
"""

BLOCKING_BOX = """
[[obstacles]]
id = "box"
shape = "box"
size = [0.3, 0.3]
spacing = 0.05
[obstacles.motion]
offset = [0.0, 1.0]
"""


def test_rk4_is_fourth_order():
    A = np.array([[0.0, -1.0], [1.0, 0.0]])  # rotation: p(t) = (cos t, sin t)
    errs = []
    for dt in (0.2, 0.1):
        t, P = integrate(lambda t, p: A @ p, [1.0, 0.0], 0.0, 4.0, dt)
        assert t[-1] == pytest.approx(4.0) and len(t) == round(4.0 / dt) + 1
        errs.append(np.linalg.norm(P[-1] - [math.cos(4.0), math.sin(4.0)]))
    assert errs[1] < 1e-5
    assert 14.0 < errs[0] / errs[1] < 18.0  # 2^4 = 16


def test_rk4_step_uses_given_k1_and_integrate_stops_on_callback():
    calls = []
    f = lambda t, p: (calls.append(t), np.ones_like(p))[1]
    p = rk4_step(f, 0.0, np.zeros(2), 0.1, k1=np.ones(2))
    assert np.allclose(p, [0.1, 0.1]) and calls == [0.05, 0.05, 0.1]
    t, P = integrate(
        lambda t, p: np.ones_like(p), [0.0], 0.0, 1.0, 0.1, callback=lambda t, p: p[0] > 0.35
    )
    assert len(t) == 5 and P[-1, 0] == pytest.approx(0.4)
    with pytest.raises(ValueError, match="dt"):
        integrate(f, [0.0], 0.0, 1.0, 0.0)


def test_free_circle_is_followed_exactly():
    sc = loads_scenario(CIRCLE.format(obstacles=""))
    r = run_kinematic(sc, "safe", dt=0.01, duration=3.0)
    assert r.p.shape == (301, 2) and r.evaluations == 4 * 300 + 1
    assert np.allclose(r.p[-1], [math.cos(3.0), math.sin(3.0)], atol=1e-6)
    assert np.allclose(np.linalg.norm(r.F, axis=1), sc.params.v_r)
    m = r.metrics
    assert m["path_error_last10s"] < 1e-6 and m["collisions"] == 0
    assert m["min_true_distance"] == math.inf and m["time_below_lambda"] == 0.0
    # On the unit circle at unit speed F turns at 1 rad/s: ‖dF/dt‖ = v_r²/r = 1.
    assert m["max_dFdt"] == pytest.approx(1.0, rel=1e-3)


def test_metrics_by_hand():
    t = np.array([0.0, 0.5, 1.0, 1.5, 2.0])
    d = np.array([0.3, 0.05, -0.1, 0.02, 0.5])
    F = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 1.0], [0.0, 1.0]])
    B = np.array([0.2, 0.01, -0.003, 0.0, 0.3])
    err = np.array([0.1, 0.2, 0.3, 0.4, 0.0])
    m = compute_metrics(t, np.zeros((5, 2)), F, d, B, err, lam=0.1, last=1.0)
    assert m["min_true_distance"] == -0.1 and m["min_true_distance_t"] == 1.0
    assert m["min_B"] == -0.003
    assert m["time_below_lambda"] == pytest.approx(1.5)  # steps at t = 0.5, 1.0, 1.5
    assert m["max_dFdt"] == pytest.approx(math.sqrt(2.0) / 0.5) and m["max_dFdt_t"] == 0.5
    assert m["path_error_last10s"] == pytest.approx((0.3 + 0.4 + 0.0) / 3)  # t >= 1.0
    assert m["path_error_last10s_max"] == 0.4
    assert m["collisions"] == 1
    m2 = compute_metrics(t, np.zeros((5, 2)), F, [-1, 1, -1, -1, 1], B, err, lam=0.1)
    assert m2["collisions"] == 2  # starting inside counts as one


def test_true_distance_to_a_box_inside_the_circle():
    # A 0.4 m square at the centre of the unit circle: far enough that Θ = 1, so the
    # robot stays on the circle, and the true distance is minimal at 45°:
    # (cos 45° − 0.2)·√2 = 1 − 0.2·√2.
    sc = loads_scenario(CIRCLE.format(obstacles=CENTER_BOX))
    r = run_kinematic(sc, "safe", dt=0.005)
    assert np.all(r.Theta == 1.0)
    assert r.metrics["min_true_distance"] == pytest.approx(1.0 - 0.2 * math.sqrt(2.0), abs=1e-4)
    assert r.metrics["min_true_distance_t"] == pytest.approx(math.pi / 4, abs=0.01)
    assert r.metrics["min_sample_distance"] >= r.metrics["min_true_distance"] - 1e-12


def test_obstacle_source_hook_and_true_geometry():
    sc = loads_scenario(CIRCLE.format(obstacles=BLOCKING_BOX))
    seen = []

    def blind(t, p):
        seen.append(t)
        return np.zeros((0, 2)), np.zeros((0, 2))

    r = run_kinematic(sc, "safe", dt=0.01, duration=3.0, obstacle_source=blind)
    assert len(seen) == r.evaluations
    # The field saw no obstacle, so the robot flies through the box: measured on the truth.
    assert r.metrics["collisions"] == 1 and r.metrics["min_true_distance"] < -0.1
    safe = run_kinematic(sc, "safe", dt=0.01, duration=3.0)
    assert safe.metrics["collisions"] == 0
    assert safe.metrics["min_true_distance"] >= sc.params.lam
    assert safe.metrics["min_B"] >= 0.0


def test_bad_arguments():
    sc = loads_scenario(CIRCLE.format(obstacles=""))
    with pytest.raises(ValueError, match="method"):
        run_kinematic(sc, "magic")
    with pytest.raises(ValueError, match="start"):
        run_kinematic(sc, start=[0.0, 0.0, 0.0])
