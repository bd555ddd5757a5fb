"""Obstacle geometry: true distances against closed forms, sample velocities against
finite differences of sample positions, stable sampling."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flightvf.geometry import (
    Box,
    Cylinder,
    Motion,
    Obstacle,
    Polygon,
    Sphere,
    Wall,
    sample_obstacles,
    true_distance,
)

coord = st.floats(-3.0, 3.0, allow_nan=False)


def _box_distance_reference(p, half):
    # Distance to an axis-aligned box by brute force over a dense surface sampling
    # is too coarse; use the closest point by clamping, and the face distance inside.
    q = np.clip(p, -half, half)
    if np.any(np.abs(p) > half):
        return np.linalg.norm(p - q)
    return -np.min(half - np.abs(p))


@given(st.tuples(coord, coord, coord))
def test_box_distance_matches_clamping(p):
    box = Box((0.4, 0.8, 1.2))
    p = np.array(p)
    assert box.distance(p) == pytest.approx(_box_distance_reference(p, box.half), abs=1e-12)


def test_box_distance_known_values():
    sq = Box((0.8, 0.8))
    d = sq.distance(np.array([[1.0, 0.0], [0.0, 0.0], [1.4, 1.4], [0.3, 0.1]]))
    assert np.allclose(d, [0.6, -0.4, math.hypot(1.0, 1.0), -0.1])


def test_box_surface_points_on_surface_unique_and_dense():
    box = Box((0.4, 0.4, 0.4))
    pts = box.surface_points(0.05)
    assert len(pts) == 9**3 - 7**3
    assert np.allclose(box.distance(pts), 0.0, atol=1e-12)
    assert len(np.unique(np.round(pts, 9), axis=0)) == len(pts)
    # Every surface point lies within spacing/sqrt(2) of a sample (square cells).
    rng = np.random.default_rng(0)
    probe = np.clip(rng.uniform(-0.2, 0.2, (500, 3)), -0.2, 0.2)
    face = rng.integers(0, 3, 500)
    probe[np.arange(500), face] = 0.2 * np.sign(rng.standard_normal(500))
    gap = np.min(np.linalg.norm(probe[:, None] - pts[None], axis=2), axis=1)
    assert gap.max() <= 0.05 / math.sqrt(2) + 1e-12
    assert np.array_equal(pts, box.surface_points(0.05))  # stable order


@given(st.tuples(coord, coord, coord), st.floats(0.05, 2.0))
def test_sphere_distance(p, r):
    p = np.array(p)
    assert Sphere(r).distance(p) == pytest.approx(np.linalg.norm(p) - r)


def test_sphere_surface_points():
    s = Sphere(0.2)
    pts = s.surface_points(0.05)
    assert np.allclose(np.linalg.norm(pts, axis=1), 0.2)
    nearest = np.sort(np.linalg.norm(pts[:, None] - pts[None], axis=2), axis=1)[:, 1]
    assert nearest.max() < 0.06
    circle = Sphere(0.5, dim=2).surface_points(0.05)
    assert circle.shape[1] == 2 and np.allclose(np.linalg.norm(circle, axis=1), 0.5)


L_SHAPE = [(0.0, 0.0), (2.0, 0.0), (2.0, 1.0), (1.0, 1.0), (1.0, 2.0), (0.0, 2.0)]


def test_polygon_distance_non_convex():
    L = Polygon(L_SHAPE)
    pts = np.array([[1.5, 1.5], [0.5, 0.5], [3.0, 0.0], [1.5, 0.5], [0.5, 1.9], [-1.0, -1.0]])
    expected = [0.5, -0.5, 1.0, -0.5, -0.1, math.sqrt(2.0)]
    assert np.allclose(L.distance(pts), expected)
    # The notch corner (1, 1) is reflex: points inside the notch see it at the distance
    # to the two edges, never inside.
    assert L.distance(np.array([1.2, 1.2])) == pytest.approx(0.2)


@given(st.tuples(coord, coord))
def test_polygon_of_a_rectangle_equals_box(p):
    rect = Polygon([(-0.4, -0.2), (0.4, -0.2), (0.4, 0.2), (-0.4, 0.2)])
    box = Box((0.8, 0.4))
    p = np.array(p)
    assert rect.distance(p) == pytest.approx(box.distance(p), abs=1e-12)


def test_polygon_surface_points_on_boundary():
    L = Polygon(L_SHAPE)
    pts = L.surface_points(0.1)
    assert np.allclose(L.distance(pts), 0.0, atol=1e-12)
    assert len(pts) == 80  # perimeter 8 m at 0.1 m
    with pytest.raises(ValueError, match="vertices"):
        Polygon([(0, 0), (1, 0)])


def test_cylinder_and_wall():
    c = Cylinder(0.2, 1.0)
    d = c.distance(np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.0, 0.8], [0.5, 0.0, 0.9]]))
    assert np.allclose(d, [-0.2, 0.3, 0.3, math.hypot(0.3, 0.4)])
    assert np.allclose(c.distance(c.surface_points(0.05)), 0.0, atol=1e-12)
    w = Wall((0.0, 0.0, 0.0), (0.0, 0.0, 2.0), extent=1.0)
    assert np.allclose(w.distance(np.array([[3.0, 1.0, 0.5], [0.0, 0.0, -1.0]])), [0.5, -1.0])
    assert np.allclose(w.surface_points(0.25)[:, 2], 0.0)


def test_motion_center_and_rotation():
    m = Motion(amplitude=(1.0, 1.0), omega=(-0.2, -0.2), phase=(math.pi / 2, 0.0), yaw_rate=1.0)
    t = 2.7
    assert m.n == 2
    assert np.allclose(m.center(t), [math.cos(-t / 5), math.sin(-t / 5)])
    R = m.rotation(t)
    assert np.allclose(R @ R.T, np.eye(2)) and math.isclose(np.linalg.det(R), 1.0)
    x, y, z, w = m.quat_xyzw(t)
    assert math.isclose(x * x + y * y + z * z + w * w, 1.0)
    assert math.isclose(2.0 * math.atan2(z, w), t)  # yaw = t, small enough not to wrap
    with pytest.raises(ValueError, match="different lengths"):
        Motion(offset=(1.0, 0.0), omega=(1.0, 0.0, 0.0))


@settings(max_examples=25, deadline=None)
@given(st.floats(0.0, 50.0), st.sampled_from([2, 3]))
def test_sample_velocities_match_finite_difference(t, n):
    shape = Box((0.8, 0.8)) if n == 2 else Box((0.4, 0.3, 0.2))
    motion = Motion(
        offset=[1.0, -0.5, 0.3][:n],
        velocity=[0.1, 0.2, -0.1][:n],
        amplitude=[0.5, 1.0, 0.5][:n],
        omega=[0.7, -0.2, 0.25][:n],
        phase=[0.3, 0.0, 1.0][:n],
        yaw0=0.4,
        yaw_rate=1.3,
    )
    ob = Obstacle("o", shape, motion, spacing=0.1)
    p, v = ob.sample(t)
    dt = 1e-5
    fd = (ob.sample(t + dt)[0] - ob.sample(t - dt)[0]) / (2 * dt)
    assert np.allclose(v, fd, atol=1e-7)


def test_obstacle_true_distance_moves_with_the_body():
    ob = Obstacle(
        "cube",
        Box((0.4, 0.4, 0.4)),
        Motion(offset=(1.0, 0.0, 1.0), amplitude=(0.0, 0.0, 0.5), omega=(0.0, 0.0, 0.25)),
    )
    t = 2 * math.pi  # sin(t/4) = 1: centre at z = 1.5
    assert ob.true_distance(np.array([1.0, 0.0, 2.0]), t) == pytest.approx(0.3)
    pts, _ = ob.sample(t)
    assert np.allclose(ob.true_distance(pts, t), 0.0, atol=1e-12)
    sq = Obstacle("sq", Box((0.8, 0.8)), Motion(yaw_rate=1.0))
    # Rotated by 45 degrees at t = pi/4: the corner points along x.
    assert sq.true_distance(np.array([1.0, 0.0]), math.pi / 4) == pytest.approx(
        1 - 0.4 * math.sqrt(2)
    )
    both = [ob, Obstacle("ball", Sphere(0.1), Motion(offset=(0.0, 0.0, 1.0)))]
    assert true_distance(both, np.array([0.0, 0.0, 1.5]), 0.0) == pytest.approx(0.4)
    pts, vel = sample_obstacles(both, 0.0)
    assert pts.shape == vel.shape and len(pts) == sum(len(o.body_points) for o in both)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(coord, coord), min_size=1, max_size=20))
def test_polygon_single_point_path_equals_vectorised(pts):
    L = Polygon(L_SHAPE)
    P = np.array(pts)
    assert np.allclose(L.distance(P), [L.distance(q) for q in P], atol=1e-12)


def test_static_obstacle_samples_are_cached_and_read_only():
    ob = Obstacle("b", Box((0.3, 0.3)), Motion(offset=(1.0, 0.0), yaw0=0.3))
    assert ob.is_static
    p0, v0 = ob.sample(0.0)
    p1, _ = ob.sample(5.0)
    assert p0 is p1 and not np.any(v0) and not p0.flags.writeable
    moving = Obstacle("m", Box((0.3, 0.3)), Motion(velocity=(0.1, 0.0)))
    assert not moving.is_static


@settings(max_examples=40, deadline=None)
@given(st.tuples(coord, coord, coord), st.floats(0.0, 30.0))
def test_single_point_true_distance_equals_vectorised(p, t):
    motion = Motion(
        offset=(1.0, 0.0, 1.0), amplitude=(0.3, 0.0, 0.5), omega=(1.0, 0, 0.25), yaw_rate=0.7
    )
    for shape in (Box((0.4, 0.3, 0.2)), Sphere(0.3), Cylinder(0.2, 0.5)):
        ob = Obstacle("o", shape, motion, spacing=0.1)
        q = np.array(p)
        assert ob.true_distance(q, t) == pytest.approx(ob.true_distance(q[None], t)[0], abs=1e-12)
    flat = Obstacle(
        "sq", Box((0.8, 0.8)), Motion(amplitude=(1.0, 1.0), omega=(-0.2, -0.2), yaw_rate=1.0)
    )
    poly = Obstacle("L", Polygon(L_SHAPE), Motion(offset=(0.5, 0.5), yaw0=1.0))
    for ob in (flat, poly):
        q = np.array(p[:2])
        assert ob.true_distance(q, t) == pytest.approx(ob.true_distance(q[None], t)[0], abs=1e-12)


def test_motion_equality_and_obstacle_identity():
    assert Motion(offset=(1.0, 0.0)) == Motion(offset=(1.0, 0.0))
    assert Motion(offset=(1.0, 0.0)) != Motion(offset=(1.0, 0.0), yaw_rate=0.1)
    assert Motion() != Motion(dim=2)
    ob = Obstacle("a", Polygon(L_SHAPE))
    assert ob == ob and ob != Obstacle("a", Polygon(L_SHAPE))  # identity: arrays inside
