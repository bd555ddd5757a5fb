"""A trajectory's true distances in one call (geometry.true_distance_along, used by the
kinematic runner) against true_distance at each step, bit for bit."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from flightvf.geometry import (
    Box,
    Cylinder,
    Motion,
    Obstacle,
    Sphere,
    true_distance,
    true_distance_along,
)

finite = st.floats(-3.0, 3.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(data=st.data(), n=st.sampled_from([2, 3]), count=st.integers(0, 3))
def test_along_a_trajectory_equals_each_step(data, n, count):
    vec = st.lists(finite, min_size=n, max_size=n)
    shapes = [Box(size=[0.4] * n), Sphere(0.3, dim=n), Cylinder(0.2, 0.5, dim=n)]
    obstacles = []
    for j in range(count):
        motion = Motion(
            offset=data.draw(vec), velocity=data.draw(vec), amplitude=data.draw(vec),
            omega=data.draw(vec), phase=data.draw(vec), yaw0=data.draw(finite),
            yaw_rate=data.draw(st.sampled_from([0.0, 0.7, -2.0])), dim=n,
        )  # fmt: skip
        shape = shapes[data.draw(st.integers(0, len(shapes) - 1))]
        obstacles.append(Obstacle(f"o{j}", shape, motion, spacing=0.2))
    K = data.draw(st.integers(1, 30))
    ts = 0.02 * np.arange(K)
    P = np.array(data.draw(st.lists(vec, min_size=K, max_size=K)), dtype=float)
    along = true_distance_along(obstacles, P, ts)
    each = [true_distance(obstacles, P[k], ts[k]) for k in range(K)]
    assert len(along) == K
    assert all(a == b or (math.isnan(a) and math.isnan(b)) for a, b in zip(along, each))
