"""The joint outer loop of several vehicles (flightvf.joint_loop) with the vehicle margin
evaluated in configuration space."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightvf.curves import Circle
from flightvf.joint_loop import JointOuterLoop
from flightvf.multirobot import JointCurve
from flightvf.outer_loop import OuterLoopConfig
from flightvf.params import FieldParams
from flightvf.vehicle_model import MarginPolicy, VehicleResponse

RESP = VehicleResponse(lag=0.2, accel=3.5, speed_max=3.0, radius=0.05)


def _fly_lagging_pair(mode: str, v_r: float = 2.0, rho: float = 0.3, seconds: float = 6.0):
    """Two vehicles on one circle in opposite directions, each flying its setpoint through
    a first-order velocity loop (time constant τ) with saturated acceleration a_max: the
    lag (L1) bounds. Returns the smallest centre distance."""
    circle = Circle(radius=1.0)
    curve = JointCurve([circle, circle], phases=[0.0, math.pi], directions=[1.0, -1.0])
    params = FieldParams(v_r=v_r, lam=0.1, B_in=0.05, B_in0=0.1)
    config = OuterLoopConfig(
        dimension=2, max_speed=3.0, margin=MarginPolicy(RESP, mode=mode, period=0.02)
    )
    loop = JointOuterLoop(curve, rho, params, config)
    P = np.array([[1.0, 0.0, 1.0], [-1.0, 0.0, 1.0]])
    V = np.zeros((2, 3))
    tau, a_max, dt, sub = 0.15, 3.5, 0.02, 10
    none = np.zeros((0, 2))
    sep = math.inf
    for k in range(int(seconds / dt)):
        outs = loop.step(k * dt, P, none, none, V)
        assert all(o.error is None for o in outs), outs[0].error
        U = np.array([o.velocity for o in outs])
        for _ in range(sub):
            h = dt / sub
            a = (U - V) / tau
            norm = np.linalg.norm(a, axis=1, keepdims=True)
            a = np.where(norm > a_max, a * (a_max / np.maximum(norm, 1e-12)), a)
            V = V + h * a
            P = P + h * V
            sep = min(sep, float(np.linalg.norm(P[0, :2] - P[1, :2])))
    return sep, outs


def test_lagging_vehicles_lose_their_separation_without_the_margin_and_keep_it_with():
    rho = 0.3
    without, _ = _fly_lagging_pair("none", rho=rho)
    with_margin, outs = _fly_lagging_pair("approach", rho=rho)
    assert without < rho  # the lag alone breaks Theorem 1's promise for the pair
    assert with_margin >= rho
    assert all(math.isfinite(o.margin) for o in outs)


def test_joint_loop_refuses_a_curve_of_another_dimension():
    circle = Circle(radius=1.0)
    curve = JointCurve([circle, circle])
    with pytest.raises(ValueError, match="per vehicle"):
        JointOuterLoop(curve, 0.3, FieldParams(), OuterLoopConfig(dimension=3, max_speed=2.0))


def test_joint_margin_counts_each_lifted_points_distance_error():
    circle = Circle(radius=1.0)
    curve = JointCurve([circle, circle], phases=[0.0, math.pi])
    params = FieldParams(v_r=1.0, lam=0.1, B_in=0.05, B_in0=0.1)
    config = OuterLoopConfig(dimension=2, max_speed=3.0, margin=MarginPolicy(RESP))
    P = np.array([[1.0, 0.0, 1.0], [-1.0, 0.0, 1.0]])
    V = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    pts = np.array([[1.3, 0.0]])
    vel = np.array([[-0.5, 0.0]])
    sure = JointOuterLoop(curve, 0.3, params, config).step(0.0, P, pts, vel, V)
    cov = np.diag([0.2 / 3.0, 0.01]) ** 2  # 0.2 m of 3σ along x, the line of sight
    unsure = JointOuterLoop(curve, 0.3, params, config).step(
        0.0, P, pts, vel, V, position_cov=cov[None]
    )
    assert sure[0].error is None and unsure[0].error is None
    assert unsure[0].margin == pytest.approx(sure[0].margin + 0.2, rel=1e-9)
    assert unsure[0].uncertainty == pytest.approx(0.2, rel=1e-9)
