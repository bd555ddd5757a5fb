"""Flying one campaign run and reducing it to one result row.

``execute_run(spec, index)`` is a pure function of the campaign and the index
(apart from ``wall_time``): the backends only decide *where* it runs. A run that
raises is not dropped: it comes back with ``status = "error"`` and the message,
and the report lists it.

Safety figures of a row (λ is the run's safety distance):

* ``min_true_distance`` — to the true obstacle geometry; ``margin`` = that − λ;
  ``lambda_violation`` = margin < 0; ``collision`` = true distance ≤ 0.
* ``min_point_distance`` — to the sampled obstacle points the field sees (with a
  perfect sensor, the set the theorem protects: S = {D_O ≥ λ²/2}).
* ``min_B`` and ``left_safe_set`` (min_B < 0): the barrier B = D^h − λ²/2 of
  what the field saw (S^h of Theorem 1).
* ``psi_T_max`` — the largest ‖Ψ_T^h‖ = |∂D^h/∂t| / ‖∇D^h‖ while the avoidance
  term was active (Θ < 1). ``assumption3_measured`` is ``broken`` when it
  exceeded v_r: Assumption 3 failed where it mattered.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import numpy as np

from flightlab.campaign.rows import build_scenario, kinematic_metrics
from flightlab.campaign.sampling import RunSample, SamplingError, run_streams, sample_run
from flightlab.campaign.spec import CampaignSpec

if TYPE_CHECKING:  # the runner (and its compiled kernels) is imported when a run flies
    from flightvf.runner import RunBuffers


def _base_record(spec: CampaignSpec, index: int) -> dict:
    return {
        "index": int(index),
        "status": "ok",
        "error": "",
        "mode": spec.mode,
        "method": spec.method,
        "lambda_violation": False,
        "collision": False,
        "left_safe_set": False,
        "assumption_broken": False,
        "body_contact": False,
        "body_min_distance": math.nan,  # SITL only: vehicle body to obstacle bodies
        "min_agent_distance": math.nan,  # multi-agent only: closest pair of agents
        # quadrotor mode only: the vehicle margin (flightvf.vehicle_model) and its envelope
        "airframe": "",
        "margin_mode": "",
        "vehicle_margin_max": math.nan,
        "laps": math.nan,
        "envelope": "",
        # lidar sensor model only (flightlab.campaign.sensor.LidarSensor)
        "lidar_scans": math.nan,
        "lidar_returns_median": math.nan,
        "cloud_tracks_max": math.nan,
        "cloud_created": math.nan,
        "cloud_gated": math.nan,
        # tracked sensor models only (flightlab.campaign.sensor.TrackedSensor)
        "tracked_updates": math.nan,
        "tracked_gated": math.nan,
        "tracked_speed_gated": math.nan,
        "tracked_restarted": math.nan,
        "point_velocity_rmse": math.nan,
    }


def _describe(sample: RunSample) -> dict:
    sc = sample.scenario
    p = sc["params"]
    return {
        "dimension": sc["dimension"],
        "agents": 1 if sample.team is None else sample.team["k"],
        "curve_kind": sc["curve"]["kind"],
        "n_obstacles": len(sc["obstacles"]),
        "duration": sc["duration"],
        "v_r": p["v_r"],
        "lam": p["lam"],
        "h": p["h"],
        "k_B": p["k_B"],
        "k_G": p["k_G"],
        "sensor_model": sample.sensor.get("model", "points"),
        "noise": sample.sensor["noise"],
        "velocity_noise": sample.sensor["velocity_noise"],
        "dropout": sample.sensor["dropout"],
        "max_obstacle_speed": sample.labels["max_obstacle_speed"],
        "speed_ratio": sample.labels["speed_ratio"],
        "assumption3_declared": sample.labels["assumption3_declared"],
        "speed_limit": sample.labels["speed_limit"],
    }


def execute_run(spec: CampaignSpec, index: int, *, buffers: RunBuffers | None = None) -> dict:
    """Draw and fly run ``index``; return its result row (see module docstring).

    ``buffers``: the calling worker's block arrays, lent to a kinematic run (the same
    row; fewer page faults for a process that flies run after run)."""
    t0 = time.perf_counter()
    rec = _base_record(spec, index)
    try:
        sample = sample_run(spec, index)
    except SamplingError as exc:
        rec.update(status="invalid", error=str(exc), wall_time=time.perf_counter() - t0)
        return rec
    except Exception as exc:  # a bug or a bad family: reported, never hidden
        rec.update(status="error", error=f"sampling: {type(exc).__name__}: {exc}")
        rec["wall_time"] = time.perf_counter() - t0
        return rec
    rec.update(_describe(sample))
    try:
        if spec.mode == "sitl":
            from flightlab.campaign.sitl import fly_sitl

            rec.update(fly_sitl(sample))
        else:
            rec.update(fly_kinematic(sample, buffers=buffers))
    except Exception as exc:
        rec.update(status="error", error=f"{type(exc).__name__}: {exc}")
    lam = rec.get("lam", math.nan)
    if rec["status"] == "ok":
        rec["margin"] = rec["min_true_distance"] - lam
        rec["lambda_violation"] = bool(rec["margin"] < 0.0)
        rec["collision"] = bool(rec["min_true_distance"] <= 0.0 or rec["body_contact"])
        rec["left_safe_set"] = bool(rec.get("min_B", math.inf) < 0.0)
        measured = rec.get("assumption3_measured", "n/a")
        rec["assumption_broken"] = bool(
            rec["assumption3_declared"] == "beyond" or measured == "broken"
        )
    rec["wall_time"] = time.perf_counter() - t0
    return rec


def fly_kinematic(
    sample: RunSample, *, return_result: bool = False, buffers: RunBuffers | None = None
):
    """The single-integrator run of ``flightvf.runner`` (ṗ = F(p, t)), with the sensor model."""
    from flightlab.campaign.sensor import NoisySensor
    from flightvf.runner import run_kinematic

    if sample.team is not None:
        return fly_team(sample, return_result=return_result)
    scenario = build_scenario(sample)
    source = None
    if sample.noisy:
        _, sensor_rng = run_streams(sample.seed, sample.index)
        source = NoisySensor(scenario.obstacles, scenario.dimension, sensor_rng, sample.sensor)
    v_max = sample.labels["speed_limit"]
    if math.isfinite(v_max):
        result = fly_speed_limited(scenario, sample.method, sample.dt, source, v_max)
    else:
        result = run_kinematic(
            scenario, sample.method, sample.dt, obstacle_source=source, buffers=buffers
        )
    row = kinematic_metrics(scenario, result)
    return (row, result) if return_result else row


def fly_speed_limited(scenario, method: str, dt: float, source, v_max: float):
    """ṗ = sat_{v_max}(F(p, t)): the single integrator with an actuator speed limit.

    Integrated with the runner's ``integrate`` (RK4); the field terms are then
    evaluated once more at every logged state for the runner's ``compute_metrics``.
    Within Assumptions 1-3 ‖F‖ ≤ v_r, so the limit only bites beyond them, where
    the field (η = 0, Ψ^h = Ψ_T^h) asks for more than v_r to escape a fast obstacle.
    """
    from flightvf.runner import integrate
    from flightvf.safe_field import METHODS
    from flightvf.trace import Trace

    field_fn = METHODS[method]
    curve, params, reverse = scenario.curve, scenario.params, scenario.reverse
    if source is None:

        def source(t, q):
            return scenario.sample_obstacles(t)

    def f(t: float, q: np.ndarray) -> np.ndarray:
        pts, vel = source(t, q)
        return _saturate(field_fn(q, t, curve, pts, vel, params, reverse=reverse), v_max)

    ts, P = integrate(f, scenario.start, 0.0, scenario.duration, dt)
    trace = Trace()
    s_prev = None
    for k in range(len(ts)):
        pts, vel = source(ts[k], P[k])
        ft = field_fn(
            P[k], ts[k], curve, pts, vel, params, reverse=reverse, s_prev=s_prev, terms=True
        )
        s_prev = ft.s_star
        F = _saturate(np.asarray(ft.F, dtype=float), v_max)
        trace.append(ts[k], P[k], F, scenario.true_distance(P[k], ts[k]), ft)
    return _result(trace, params.lam)


def _result(trace, lam: float):
    from types import SimpleNamespace

    t, P, F, series = trace.arrays()
    return SimpleNamespace(t=t, p=P, F=F, series=series, metrics=trace.metrics(lam))


class _SensedObstacles:
    """The noisy sensor as an obstacle with ``sample(t)``, for ``multirobot.LiftedObstacle``."""

    def __init__(self, sensor):
        self.sensor = sensor

    def sample(self, t: float):
        return self.sensor(t)


def fly_team(sample: RunSample, *, return_result: bool = False):
    """k agents, one centralised joint safe field in R^{kn} (paper §IV-A4, ``multirobot``).

    The row's distances are configuration-space distances, all against one
    λ = ρ/√2: to a lifted obstacle it is agent i's true workspace distance, to
    the coincidence set O_ij it is ‖p_i − p_j‖/√2. ``min_agent_distance`` is the
    closest pair in metres (kept ≥ ρ when the joint barrier holds).
    """
    from flightlab.campaign.sensor import NoisySensor
    from flightvf.multirobot import JointCurve, MultiRobotSystem, pairwise_distances
    from flightvf.runner import integrate
    from flightvf.trace import Trace

    scenario = build_scenario(sample)
    team = sample.team
    k, m = int(team["k"]), scenario.dimension
    obstacles = list(scenario.obstacles)
    if sample.noisy and obstacles:
        _, sensor_rng = run_streams(sample.seed, sample.index)
        obstacles = [_SensedObstacles(NoisySensor(obstacles, m, sensor_rng, sample.sensor))]
    curve = JointCurve.shared(
        scenario.curve, k, phases=team["phases"], directions=team["directions"]
    )
    system = MultiRobotSystem(curve, team["rho"], scenario.params, obstacles=obstacles)
    p0 = np.concatenate([np.asarray(s, dtype=float) for s in team["starts"]])
    ts, P = integrate(system.rhs, p0, 0.0, scenario.duration, sample.dt)
    trace = Trace()
    pair_min = math.inf
    s_prev = None
    for j in range(len(ts)):
        ft = system.joint_field(P[j], ts[j], s_prev=s_prev, terms=True)
        s_prev = ft.s_star
        pos = P[j].reshape(k, m)
        pairs = float(pairwise_distances(pos).min())
        pair_min = min(pair_min, pairs)
        obs = float(np.min(scenario.true_distance(pos, ts[j]))) if scenario.obstacles else math.inf
        trace.append(ts[j], P[j], ft.F, min(obs, pairs / math.sqrt(2.0)), ft)
    result = _result(trace, system.lam)
    K, Fs = len(result.t), result.F
    row = kinematic_metrics(scenario, result)
    row["min_agent_distance"] = pair_min
    agent_speeds = np.sqrt((Fs.reshape(K, k, m) ** 2).sum(axis=2))
    row["max_speed"] = float(agent_speeds.max())
    return (row, result) if return_result else row


def _saturate(F: np.ndarray, v_max: float) -> np.ndarray:
    norm = float(np.sqrt(F @ F))
    return F * (v_max / norm) if norm > v_max else F
