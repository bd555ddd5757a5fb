"""The control loop: state in, F(p, t) from flightvf, a velocity setpoint out, on the vehicle clock.

Two layers:

- :class:`FieldController` / :class:`JointFieldController` -- the pure per-tick
  computation (what ``bench/bench_commander.py`` times): world position and
  obstacle points in, a finite velocity (+ optional acceleration
  feed-forward dF/dt along the flow) out, or an error naming the inputs.
- the landing field of the safe landing (:func:`landing_field`, :class:`Clearance`).

The process around it -- links, the PX4/ArduPilot flows, the tick paced by the
vehicle's clock, the holds, landing on the way out -- is :mod:`bridge.commander`
and its phases in ``bridge/phases/``.

Holds (zero velocity, said once when they start and when they end):

- vehicle state older than ``link.state_timeout`` vehicle seconds;
- obstacle data older than ``obstacles.hold_after`` (after ``coast_after``
  the tracks coast: they are extrapolated and the commander says so);
- a field evaluation that raised or returned a non-finite value (its inputs
  are saved to the run directory).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bridge.mission import DEFAULT_RESPONSE, Mission
from flightvf.curves import Curve
from flightvf.joint_loop import JointOuterLoop
from flightvf.multirobot import JointCurve
from flightvf.outer_loop import (
    LoopOutput,
    OuterLoop,
    OuterLoopConfig,
)
from flightvf.params import FieldParams
from flightvf.safe_field import safe_blend_one
from flightvf.smooth_distance import smooth_distance
from flightvf.vehicle_model import MarginPolicy

__all__ = [
    "Clearance",
    "FieldController",
    "JointFieldController",
    "TickOutput",
    "landing_field",
    "loop_config",
]


TickOutput = LoopOutput  # one vehicle's result of one tick (flightvf.outer_loop)


@dataclass
class Clearance:
    """One vehicle's landing field: the velocity (n,) and what the clear test saw."""

    velocity: np.ndarray
    B: float
    dD_dt: float
    Theta: float
    D_h: float = math.inf  # the smooth distance itself, whatever λ the field was flown for


def landing_field(
    p: np.ndarray,
    points: np.ndarray,
    velocities: np.ndarray,
    params: FieldParams,
    nominal: np.ndarray,
) -> Clearance:
    """The safe field (32) with a nominal field ``nominal`` instead of Φ (n-D, constant).

    F = Θ·nominal + (1 − Θ)·Ψ^h with Θ1 from B, Θ2 = sat(k_B·C^h(p, nominal, t)):
    Theorem 1's argument uses nothing of Φ but that Θ2 > 0 only where C^h(p, Φ, t) > 0,
    so the set B >= 0 stays forward invariant for ṗ = F with any nominal, e.g. "stay
    here" (0) or "go down". ``dD_dt`` is ∂D^h/∂t = C^h(p, 0, t).
    """
    p = np.asarray(p, dtype=float)
    nominal = np.asarray(nominal, dtype=float)
    if len(points) == 0:
        return Clearance(nominal.copy(), math.inf, 0.0, 1.0)
    sd = smooth_distance(p, points, params.h, velocities)
    D_h, grad, dD = float(sd.D_h), np.asarray(sd.grad, dtype=float), float(sd.dD_dt)
    F, B, _, _, _, theta, _ = safe_blend_one(nominal, D_h, grad, dD, params.skew(len(p)), params)
    return Clearance(np.asarray(F, dtype=float), B, dD, theta, D_h)


def loop_config(mission: Mission, rate: float = 50.0) -> OuterLoopConfig:
    """The mission's outer-loop settings (flightvf.outer_loop), the one translation.

    The vehicle margin (flightvf.vehicle_model) uses the mission's ``[response]`` (or
    the conservative DEFAULT_RESPONSE), the tick period 1/``rate`` and, for the age of
    the state, the period of the position stream the commander asks for.
    """
    policy = MarginPolicy(
        response=mission.response if mission.response is not None else DEFAULT_RESPONSE,
        mode=mission.margin,
        period=1.0 / rate,
        state_age=1.0 / max(rate, 50.0),
    )
    return OuterLoopConfig(
        dimension=mission.dimension,
        max_speed=float(mission.max_speed),
        altitude=float(mission.altitude),
        accel_feedforward=bool(mission.accel_feedforward),
        geofence=mission.geofence,
        margin=policy,
    )


class FieldController(OuterLoop):
    """The mission's outer loop for one vehicle: F(p, t) to a bounded, finite setpoint."""

    def __init__(
        self,
        mission: Mission,
        *,
        curve: Curve | None = None,
        reverse: bool | None = None,
        rate: float = 50.0,
    ) -> None:
        super().__init__(
            curve if curve is not None else mission.curve,
            mission.params,
            loop_config(mission, rate),
            method=mission.method,
            reverse=mission.reverse if reverse is None else reverse,
        )
        self.m = mission
        self.n = mission.dimension

    # One tick: (t, pos, points, velocities, vel), vel the measured velocity (the margin
    # needs it); the name the commander's phases use for OuterLoop.step.
    compute = OuterLoop.step


class JointFieldController(JointOuterLoop):
    """The mission's joint outer loop for k vehicles (flightvf.joint_loop): one
    configuration-space field, per-vehicle setpoints, the team's vehicle margin."""

    def __init__(self, mission: Mission, rate: float = 50.0) -> None:
        self.m = mission
        self.n = mission.dimension
        curves = [v.curve if v.curve is not None else mission.curve for v in mission.vehicles]
        dirs = [-1.0 if v.reverse else 1.0 for v in mission.vehicles]
        phases = [v.phase for v in mission.vehicles]
        super().__init__(
            JointCurve(curves, phases=phases, directions=dirs),
            float(mission.separation),
            mission.params,
            loop_config(mission, rate),
        )

    # One tick: (t, positions (k, 3), points, velocities, vels (k, 3), state age).
    compute = JointOuterLoop.step
