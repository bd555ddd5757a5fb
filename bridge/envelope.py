"""A mission's vehicle envelope: where the airframe can keep the clearance, said in numbers.

``flightvf.vehicle_model.check_envelope`` judges it from the field parameters, the
vehicle's identified response, the scenario's obstacles (their peak surface speed
and the half-width of the thinnest) and the obstacle sensor's declared coverage;
``flightvf-commander check`` prints it, and the commander says it before it flies.
"""

from __future__ import annotations

import dataclasses

from bridge.controller import loop_config
from bridge.mission import DEFAULT_RESPONSE, Mission
from flightvf.coverage import FULL, covered_degrees, min_half_width
from flightvf.geometry import peak_surface_speed
from flightvf.vehicle_model import EnvelopeCheck, check_envelope

__all__ = ["mission_envelope", "envelope_lines"]


def mission_envelope(m: Mission) -> EnvelopeCheck:
    """The vehicle envelope of a mission: its v_r and clamp, the scenario's obstacles'
    peak surface speed and thinnest half-width, the vehicle's response, the sensor's
    coverage (undeclared for an anonymous source: a warning)."""
    horizon = m.duration if m.duration is not None else m.scenario.duration
    obstacles = m.scenario.obstacles
    v_o = peak_surface_speed(obstacles, horizon)
    rho = min_half_width([o.body_points for o in obstacles])
    env = check_envelope(
        m.params, loop_config(m).margin, v_o, m.max_speed, m.obstacle_coverage or FULL, rho
    )
    if m.obstacle_coverage is None and obstacles:
        env = dataclasses.replace(
            env,
            warnings=env.warnings
            + (
                f"the {m.obstacle_source} sensor's coverage is not declared ([obstacles] "
                "coverage): a sensor that does not see the whole horizon never reports an "
                "obstacle from its blind side, and no margin helps against that",
            ),
        )
    return env


def envelope_lines(m: Mission, env: EnvelopeCheck) -> list[str]:
    """What ``check`` prints and the commander says: the response, the worst margin, the
    coverage, warnings, and inside or every reason it is outside."""
    resp = m.response if m.response is not None else DEFAULT_RESPONSE
    src = "the mission's [response]" if m.response is not None else "the default response"
    lines = [
        f"vehicle: lag {resp.lag:g} s, accel {resp.accel:g} m/s^2, speed {resp.speed_max:g} m/s "
        f"({src}); margin {m.margin}",
        f"worst approach v_r + v_o = {env.worst_w:.3g} m/s -> margin {env.worst_margin:.3g} m "
        f"beyond lam {m.params.lam:g} m",
    ]
    if m.obstacle_coverage is not None and m.obstacle_coverage != FULL:
        lines.append(
            f"obstacle sensor coverage {covered_degrees(m.obstacle_coverage):.4g} deg of 360"
        )
    if len(m.vehicles) > 1:
        lines.append(
            f"{len(m.vehicles)} vehicles, one joint field: the margin is evaluated in "
            "configuration space (flightvf.joint_loop), a pair's centres keep "
            "separation + sqrt(2)*margin"
        )
    lines += [f"WARNING: {w}" for w in env.warnings]
    if env.inside:
        lines.append("inside the vehicle envelope")
    else:
        lines += [f"OUTSIDE the vehicle envelope: {r}" for r in env.reasons]
    return lines
