"""Configuration-space geometry of the multi-robot field (spec §6) against brute force."""

import math

import numpy as np
import pytest
from scipy.linalg import null_space
from scipy.optimize import minimize

from flightvf.curves import Circle, Ellipse, paper_2d_dynamic_curve
from flightvf.multirobot import (
    AgentAtPoint,
    AgentCoincidence,
    ConfigurationSpace,
    JointCurve,
    LiftedObstacle,
    MultiRobotError,
    MultiRobotSystem,
    WorkspaceWall,
    box_walls,
    coincidence_members,
    joint_skew,
    lambda_to_rho,
    multi_robot_field,
    pairwise_distances,
    rho_to_lambda,
    wall_distances,
)
from flightvf.params import FieldParams
from flightvf.smooth_distance import smooth_distance

RNG_SEEDS = range(4)


def _brute_nearest(A, b, p):
    """Nearest point of {x : A x = b} by numeric minimisation over a null-space chart."""
    x0 = np.linalg.lstsq(A, b, rcond=None)[0]
    N = null_space(A)
    res = minimize(
        lambda z: 0.5 * np.sum((x0 + N @ z - p) ** 2),
        np.zeros(N.shape[1]),
        jac=lambda z: N.T @ (x0 + N @ z - p),
        method="BFGS",
        options={"gtol": 1e-12},
    )
    return x0 + N @ res.x, x0, N


def _all_sets(space, rng):
    sets = []
    for size in range(2, space.k + 1):
        for row in coincidence_members(space.k, True):
            if row.sum() == size:
                sets.append(AgentCoincidence(tuple(np.flatnonzero(row))))
    normal = rng.normal(size=space.m)
    wall = WorkspaceWall(tuple(rng.normal(size=space.m)), tuple(normal))
    shifted = WorkspaceWall(tuple(rng.normal(size=space.m)), tuple(-normal), clearance=0.3)
    for i in range(space.k):
        sets.append(wall.for_agent(i, 0.1))
        sets.append(shifted.for_agent(i, 0.1))
        sets.append(AgentAtPoint(i, tuple(rng.normal(size=space.m))))
    return sets


@pytest.mark.parametrize("k,m", [(2, 2), (3, 2), (4, 3), (3, 3)])
def test_nearest_points_and_distances_match_brute_force(k, m):
    space = ConfigurationSpace(k, m)
    for seed in RNG_SEEDS:
        rng = np.random.default_rng(seed)
        p = rng.normal(size=space.n) * 2.0
        for s in _all_sets(space, rng):
            A, b = s.constraint(space)
            brute, x0, N = _brute_nearest(A, b, p)
            near = s.nearest(space, p)
            assert np.allclose(A @ near, b, atol=1e-12), s
            assert np.allclose(near, brute, atol=1e-6), s
            assert math.isclose(s.distance(space, p), np.linalg.norm(p - brute), abs_tol=1e-6)
            assert math.isclose(s.distance(space, p), np.linalg.norm(p - near), rel_tol=1e-12)
            # No point of the subspace is closer than the reported nearest point.
            samples = near + rng.normal(size=(500, N.shape[1])) @ N.T
            assert np.all(np.linalg.norm(samples - p, axis=1) >= s.distance(space, p) - 1e-12)


def test_pair_distance_is_separation_over_sqrt2():
    space = ConfigurationSpace(3, 2)
    P = np.array([[0.0, 0.0], [0.3, 0.4], [5.0, 1.0]])
    d = AgentCoincidence((0, 1)).distance(space, space.stack(P))
    assert math.isclose(d, 0.5 / math.sqrt(2.0))
    assert math.isclose(lambda_to_rho(rho_to_lambda(0.5)), 0.5)
    assert math.isclose(rho_to_lambda(0.5), d)
    assert np.allclose(pairwise_distances(P), [0.5, math.hypot(5, 1), math.hypot(4.7, 0.6)])


@pytest.mark.parametrize("k,m", [(2, 2), (3, 3), (4, 2)])
def test_sample_directions_are_orthonormal_and_inside_the_set(k, m):
    space = ConfigurationSpace(k, m)
    for s in _all_sets(space, np.random.default_rng(1)):
        U = s.directions(space)
        A, _ = s.constraint(space)
        assert np.allclose(A @ U.T, 0.0, atol=1e-12)
        assert np.allclose(U @ U.T, np.eye(U.shape[0]), atol=1e-12)


def _system(k=3, m=2, rings=2, higher=False, obstacles=()):
    curve = JointCurve.shared(Circle(1.0, center=(0.0,) * m) if m == 2 else _circle3(), k)
    M = None if (k * m) % 2 == 0 else [[0, -1, 0], [1, 0, 0], [0, 0, 0]]
    return MultiRobotSystem(
        curve,
        0.2,
        FieldParams(B_in=0.005, B_in0=0.02),
        walls=box_walls((-2.0,) * m, (2.0,) * m, clearance=0.25),
        obstacles=obstacles,
        rings=rings,
        include_higher_order=higher,
        M=M,
    )


def _circle3():
    return Circle(1.0, center=(0.0, 0.0, 1.0))


@pytest.mark.parametrize("k,m,higher", [(2, 2, False), (3, 2, True), (3, 3, False)])
def test_every_sample_lies_in_its_set_and_nearest_points_are_included(k, m, higher):
    obstacle = LiftedObstacle(np.full((2, m), 0.5) + np.eye(m)[:2] * 0.1)
    system = _system(k, m, rings=2, higher=higher, obstacles=[obstacle])
    space = system.space
    rng = np.random.default_rng(7)
    P = rng.uniform(-1.5, 1.5, size=(k, m))
    points, velocities = system.forbidden_points(P, 0.0)
    assert np.all(velocities == 0.0)  # static sets in configuration space
    sets = system.forbidden_sets(0.0)
    p = space.stack(P)
    # Points come set by set, each as its nearest point then the ± samples.
    i = 0
    for s in sets:
        d = s.directions(space).shape[0]
        count = 1 + 2 * d * system.rings if d else 1
        chunk = points[i : i + count]
        A, b = s.constraint(space)
        assert np.allclose(chunk @ A.T, b, atol=1e-12), s
        assert np.allclose(chunk[0], s.nearest(space, p)), s
        # ± pairs around the nearest point.
        off = chunk[1:] - chunk[0]
        for o in off:
            assert np.min(np.linalg.norm(off + o, axis=1)) < 1e-12
        i += count
    assert i == points.shape[0]
    n_sets = space.n_coincidence_sets if higher else space.n_pairs
    assert len(sets) == n_sets + 2 * m * k + 2 * k


def test_moving_lifted_obstacle_carries_its_velocity_in_the_agent_block():
    class Mover:
        def sample(self, t):
            return np.array([[t, 0.0]]), np.array([[1.0, 0.0]])

    system = _system(2, 2, obstacles=[LiftedObstacle(Mover(), agents=(1,))])
    P = np.array([[1.0, 1.0], [-1.0, 0.5]])
    points, velocities = system.forbidden_points(P, 0.25)
    assert np.allclose(points[-1], [1.0, 1.0, 0.25, 0.0])
    assert np.allclose(velocities[-1], [0.0, 0.0, 1.0, 0.0])
    assert np.all(velocities[:-1] == 0.0)


@pytest.mark.parametrize("k,m,rings", [(2, 2, 1), (3, 2, 2), (3, 3, 1)])
def test_fixed_sample_gradient_is_the_gradient_of_the_recentred_distance(k, m, rings):
    """Samples move with p, yet ∇D^h computed with them held fixed is exact (± symmetry)."""
    system = _system(k, m, rings=rings)
    h = system.params.h
    rng = np.random.default_rng(3)
    P = rng.uniform(-1.2, 1.2, size=(k, m))
    p = system.space.stack(P)

    def D(x):
        pts, _ = system.forbidden_points(x)
        return smooth_distance(x, pts, h).D_h

    pts, vel = system.forbidden_points(p)
    sd = smooth_distance(p, pts, h, vel)
    eps = 1e-6
    fd = np.array([(D(p + eps * e) - D(p - eps * e)) / (2 * eps) for e in np.eye(p.size)])
    assert np.allclose(sd.grad, fd, rtol=1e-5, atol=1e-9)
    assert sd.dD_dt == 0.0


def test_smooth_distance_never_exceeds_the_true_distance_to_the_union():
    system = _system(4, 2, rings=2, higher=True)
    space = system.space
    rng = np.random.default_rng(11)
    for _ in range(20):
        p = space.stack(rng.uniform(-1.8, 1.8, size=(4, 2)))
        pts, _ = system.forbidden_points(p)
        D_true = 0.5 * min(s.distance(space, p) for s in system.forbidden_sets()) ** 2
        assert smooth_distance(p, pts, system.params.h).D_h <= D_true * (1 + 1e-12)


def test_joint_curve_blocks_and_derivatives():
    base = paper_2d_dynamic_curve()
    jc = JointCurve.shared(base, 3, directions="opposite", phases=[0.0, 1.0, 2.0])
    assert jc.n == 6 and not jc.static
    s, t = 0.7, 1.3
    v = jc.value(s, t).reshape(3, 2)
    assert np.allclose(v[0], base.value(s, t))
    assert np.allclose(v[1], base.value(-s + 1.0, t))
    assert np.allclose(v[2], base.value(s + 2.0, t))
    eps = 1e-5
    fd_s = (jc.value(s + eps, t) - jc.value(s - eps, t)) / (2 * eps)
    fd_t = (jc.value(s, t + eps) - jc.value(s, t - eps)) / (2 * eps)
    fd_ss = (jc.c_s(s + eps, t) - jc.c_s(s - eps, t)) / (2 * eps)
    fd_st = (jc.c_s(s, t + eps) - jc.c_s(s, t - eps)) / (2 * eps)
    assert np.allclose(jc.c_s(s, t), fd_s, atol=1e-7)
    assert np.allclose(jc.c_t(s, t), fd_t, atol=1e-7)
    assert np.allclose(jc.c_ss(s, t), fd_ss, atol=1e-6)
    assert np.allclose(jc.c_st(s, t), fd_st, atol=1e-6)
    c, cs, css = jc.jet(np.array([0.1, 0.2]), t)
    assert c.shape == cs.shape == css.shape == (2, 6)
    assert np.allclose(cs, jc.c_s(np.array([0.1, 0.2]), t))
    mixed = JointCurve([Circle(1.0), Ellipse(2.0, 1.0)], directions=[1, -1])
    assert np.allclose(mixed.value(0.5)[2:], Ellipse(2.0, 1.0).value(-0.5))


def test_joint_skew_choices():
    even = joint_skew(ConfigurationSpace(2, 2))
    assert np.allclose(even, -even.T) and abs(np.linalg.det(even)) == pytest.approx(1.0)
    with pytest.raises(MultiRobotError, match="odd km"):
        joint_skew(ConfigurationSpace(3, 3))
    per_agent = [[0, -1, 0], [1, 0, 0], [0, 0, 0]]
    M = joint_skew(ConfigurationSpace(3, 3), per_agent)
    assert M.shape == (9, 9) and np.allclose(M[3:6, 3:6], per_agent) and not np.any(M[0:3, 3:])
    with pytest.raises(MultiRobotError, match="skew-symmetric"):
        joint_skew(ConfigurationSpace(2, 2), np.eye(4))
    with pytest.raises(MultiRobotError, match="shape"):
        joint_skew(ConfigurationSpace(2, 2), np.zeros((3, 3)))


@pytest.mark.parametrize("k", [0, -1, 1.5, True, "2", None])
def test_invalid_k_rejected(k):
    with pytest.raises(MultiRobotError, match="k"):
        ConfigurationSpace(k, 2)


@pytest.mark.parametrize("m", [1, 4, 2.0, 0, False])
def test_invalid_m_rejected(m):
    with pytest.raises(MultiRobotError, match="m"):
        ConfigurationSpace(2, m)


@pytest.mark.parametrize("rho", [0.0, -0.1, float("nan"), float("inf"), "x", True, None])
def test_invalid_rho_rejected(rho):
    with pytest.raises(MultiRobotError, match="rho"):
        rho_to_lambda(rho)
    with pytest.raises(MultiRobotError, match="rho"):
        MultiRobotSystem(JointCurve.shared(Circle(1.0), 2), rho)


def test_system_input_errors():
    with pytest.raises(MultiRobotError, match="JointCurve"):
        MultiRobotSystem(Circle(1.0), 0.2)
    with pytest.raises(MultiRobotError, match="no forbidden set"):
        MultiRobotSystem(JointCurve.shared(Circle(1.0), 1), 0.2)
    with pytest.raises(MultiRobotError, match="odd km"):
        MultiRobotSystem(JointCurve.shared(_circle3(), 3), 0.2)
    system = _system(2, 2)
    with pytest.raises(MultiRobotError, match="shape"):
        system.velocities(np.zeros((3, 2)), 0.0)
    with pytest.raises(MultiRobotError, match="finite"):
        system.velocities(np.array([[0.0, np.nan], [1.0, 1.0]]), 0.0)
    with pytest.raises(MultiRobotError, match="agents 0 and 1"):
        system.check_start(np.array([[0.0, 0.0], [0.1, 0.1]]))
    with pytest.raises(MultiRobotError, match="wall"):
        system.check_start(np.array([[1.9, 0.0], [0.0, 0.0]]))
    # Every pair > ρ, yet the smooth distance (≤ the true one) is below λ²/2.
    trio = _system(3, 2, rings=2)
    tight = np.array([[0.0, 0.0], [0.201, 0.0], [0.1005, 0.175]])
    assert pairwise_distances(tight).min() > trio.rho
    assert trio.barrier(tight) < 0.0
    with pytest.raises(MultiRobotError, match="barrier"):
        trio.check_start(tight)
    with pytest.raises(MultiRobotError, match="directions"):
        JointCurve.shared(Circle(1.0), 2, directions="sideways")
    with pytest.raises(MultiRobotError, match="dimension"):
        JointCurve([Circle(1.0), _circle3()])


def test_field_gives_per_agent_setpoints_within_speed():
    system = _system(3, 2)
    P = np.array([[1.2, 0.0], [-0.6, 0.9], [-0.6, -0.9]])
    V = multi_robot_field(P, 0.0, system)
    assert V.shape == (3, 2) and np.all(np.isfinite(V))
    assert np.linalg.norm(V) <= system.params.v_r * (1 + 1e-9)
    F = system.joint_field(system.space.stack(P), 0.0)
    assert np.allclose(system.space.unstack(F), V)
    assert system.params.lam == pytest.approx(0.2 / math.sqrt(2.0))
    # Two agents about to collide head-on: the field must not close their gap (Ḃ ≥ 0 at B ≈ 0).
    close = np.array([[0.0, 1.0], [0.2 * 1.001, 1.0], [-1.0, -1.0]])
    ft = system.joint_field(close, 0.0, terms=True)
    assert ft.B < system.params.B_in
    V = system.space.unstack(ft.F)
    assert np.dot(V[1] - V[0], close[1] - close[0]) >= -1e-9


def test_wall_distances_are_signed():
    walls = box_walls((-1.0, -2.0), (1.0, 2.0))
    d = wall_distances(np.array([[0.5, 0.0], [0.0, 2.5]]), walls)
    assert d.shape == (2, 4)
    assert np.allclose(d[0], [1.5, 0.5, 2.0, 2.0])
    assert d[1].min() == pytest.approx(-0.5)
