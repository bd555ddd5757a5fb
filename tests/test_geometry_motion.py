"""Sampling a moving obstacle at many times at once (Obstacle.sample_many and the
compiled flightvf.motion_kernel) against sampling it one time at a time, bit for bit,
and the kinematic runner's block source against per-stage sampling."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flightvf.geometry import (
    Box,
    Motion,
    Obstacle,
    Sphere,
    sample_obstacles,
    sample_obstacles_many,
)
from flightvf.runner import run_kinematic
from flightvf.scenario import builtin

finite = st.floats(-3.0, 3.0, allow_nan=False)


def _motion(n: int, draw) -> Motion:
    vec = st.lists(finite, min_size=n, max_size=n)
    return Motion(
        offset=draw(vec), velocity=draw(vec), amplitude=draw(vec), omega=draw(vec),
        phase=draw(vec), yaw0=draw(finite), yaw_rate=draw(st.sampled_from([0.0, 0.7, -2.0])),
        dim=n,
    )  # fmt: skip


@settings(max_examples=60, deadline=None)
@given(data=st.data(), n=st.sampled_from([2, 3]), static=st.booleans())
def test_sample_many_equals_sample_at_each_time(data, n, static):
    motion = Motion(offset=[0.5] * n, dim=n) if static else _motion(n, data.draw)
    shape = Box(size=[0.4] * n) if data.draw(st.booleans()) else Sphere(0.3, dim=n)
    ob = Obstacle("o", shape, motion, spacing=0.1)
    ts = np.array(data.draw(st.lists(st.floats(0.0, 20.0), min_size=1, max_size=12)))
    P, V = ob.sample_many(ts)
    P_ref, V_ref = ob.sample_many(ts, compiled=False)
    assert P.shape == V.shape == (len(ts), len(ob.body_points), n)
    assert np.array_equal(P, P_ref) and np.array_equal(V, V_ref)
    for k, t in enumerate(ts):
        p, v = ob.sample(float(t))
        assert np.array_equal(P[k], p) and np.array_equal(V[k], v)


def test_stacked_samples_keep_obstacle_order():
    a = Obstacle("a", Box(size=[0.3, 0.3]), Motion(velocity=[0.2, 0.0], yaw_rate=0.5))
    b = Obstacle("b", Sphere(0.2, dim=2), Motion(offset=[1.0, 1.0]))  # static
    c = Obstacle("c", Sphere(0.25, dim=2), Motion(amplitude=[0.3, 0.1], omega=[1.0, 2.0]))
    ts = np.linspace(0.0, 3.0, 7)
    P, V = sample_obstacles_many([a, b, c], ts)
    for k, t in enumerate(ts):
        p, v = sample_obstacles([a, b, c], float(t))
        assert np.array_equal(P[k], p) and np.array_equal(V[k], v)


def test_sample_many_refuses_a_wrong_out_shape():
    ob = Obstacle("a", Box(size=[0.3, 0.3]), Motion(velocity=[0.2, 0.0]))
    bad = (np.empty((2, 3, 2)), np.empty((2, 3, 2)))
    with pytest.raises(ValueError, match="out arrays"):
        ob.sample_many(np.array([0.0, 1.0]), out=bad)


@pytest.mark.parametrize("name", ["paper-2d-dynamic", "paper-3d-dynamic", "crossing-fast"])
def test_block_source_flies_the_same_trajectory(name):
    """The runner samples blocks of RK4 stage times at once; the trajectory must be the
    one of sampling each stage when it is asked for."""
    sc = builtin(name)
    block = run_kinematic(sc, "safe", 0.01, duration=4.0)
    each = run_kinematic(
        sc, "safe", 0.01, duration=4.0, obstacle_source=lambda t, p: sc.sample_obstacles(t)
    )
    assert np.array_equal(block.p, each.p)
    assert np.array_equal(block.series["true_distance"], each.series["true_distance"])
