"""Wind: gust statistics, and the vehicle holding its hover against it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.wind import Wind, WindField
from sim.world import World


def test_gusts_have_the_set_std_and_correlation_time():
    dt = 0.05
    wf = WindField(
        Wind(mean=(1.0, -2.0, 0.0), gust_std=0.8, gust_tau=1.0), dt, np.random.default_rng(1)
    )
    g = np.array([wf.step() for _ in range(40000)])
    assert np.allclose(g.mean(axis=0), [1.0, -2.0, 0.0], atol=0.05)
    assert np.allclose(g.std(axis=0), [0.8, 0.8, 0.4], rtol=0.06)
    x = g[:, 0] - g[:, 0].mean()
    lag = round(1.0 / dt)
    rho = np.dot(x[:-lag], x[lag:]) / np.dot(x, x)
    assert rho == pytest.approx(math.exp(-1.0), abs=0.05)
    with pytest.raises(ValueError, match="gust_tau"):
        Wind(gust_tau=0.0)


def test_hover_holds_against_wind_by_leaning_into_it():
    w = World(
        airborne=True,
        positions=[(0.0, 0.0, 1.0)],
        wind=Wind(mean=(2.0, 0.0, 0.0), gust_std=0.5, gust_std_z=0.1),
    )
    v = w.vehicles[0]
    w.run(10.0)  # the integrators take up the mean wind
    z, xy, lean = [], [], []
    for _ in range(10 * 240):
        w.step()
        q = v._quat
        z.append(abs(v._pos[2] - 1.0))
        xy.append(math.hypot(v._pos[0], v._pos[1]))
        lean.append(2.0 * (q[0] * q[2] + q[1] * q[3]))  # x component of the body z axis
    assert max(z) < 0.01
    assert max(xy) < 0.10  # gusts of 0.5 m/s push it a few cm
    assert np.mean(lean) < -0.01  # thrust tilted against the +x wind


def test_wind_is_deterministic_for_a_seed():
    def run(seed):
        w = World(airborne=True, seed=seed, wind=Wind(gust_std=1.0))
        w.run(2.0)
        return w.vehicles[0].true_state.pos

    assert np.array_equal(run(2), run(2))
    assert not np.array_equal(run(2), run(3))
