"""SITL mode: one campaign run flown by a simulated quadrotor, in-process, no network.

The simulator (``sim.world.World``: PyBullet rigid body, motors with lag and the
PX4-like cascaded inner loop) flies the run; the outer loop here is the
commander's job in miniature: at ``sitl.control_rate`` Hz read the vehicle's
*estimated* state, evaluate the safe field F(p, t) on the obstacle points (exact,
through the campaign's noisy sensor, or only what the vehicle's simulated lidar
returns, tracked anonymously: ``[sensor] model = "lidar"``), and send F as a
velocity setpoint. The
MAVLink path (bridge + SITL endpoint) stays in the flight tests; without it
thousands of runs are affordable.

2-D runs are flown at the scenario's altitude, the vertical setpoint holding it.
Safety is measured on the *true* vehicle centre against the true geometry
(margin to λ, as in kinematic mode), and the simulator's own ground-truth
monitor reports body contacts (``collision`` is either).
"""

from __future__ import annotations

import math

import numpy as np

from flightlab.campaign.rows import build_scenario, metric_columns, psi_T_max
from flightlab.campaign.sampling import RunSample, run_seed_sequence
from flightlab.campaign.sensor import LidarSensor, NoisySensor, TrackedSensor, lidar_config


def _streams(sample: RunSample) -> tuple[np.random.Generator, int]:
    # Children 0 and 1 are the scenario and sensor streams; 2 seeds the simulator.
    _, sensor, sim = run_seed_sequence(sample.seed, sample.index).spawn(3)
    return np.random.default_rng(sensor), int(sim.generate_state(1)[0])


def envelope_label(
    scenario, policy, max_speed: float | None = None, acquisition: float = 0.0
) -> str:
    """ "in" or "out:<reason>", decided from the draw before the flight (never from its
    outcome): the rules of ``flightvf.vehicle_model.check_envelope`` (v_r and every
    obstacle slower than the vehicle, Assumption 3, the clamp), and at the start, at rest,
    the vehicle must already have the room its lag needs against each obstacle's approach,
    clearance − λ >= δ(w0) (L3). Whatever is in the envelope and fails is a violation.

    ``acquisition`` (s): how long the sensor needs to know an obstacle it has not seen
    yet (a lidar: its first scan, and a second one for a velocity, 2 / rate); the
    obstacle closes in by w0 · acquisition before the vehicle can react to it, so the
    room at the start must cover that too (reason "no room to see and react")."""
    from flightvf.geometry import peak_surface_speed
    from flightvf.vehicle_model import check_envelope, safety_margin

    v_o = peak_surface_speed(scenario.obstacles, scenario.duration, samples=41)
    env = check_envelope(scenario.params, policy, v_o, max_speed)
    if not env.inside:
        return "out:" + env.reasons[0]
    n = scenario.dimension
    start = np.asarray(scenario.start, dtype=float)[:n]
    for ob in scenario.obstacles:
        vel = ob.sample(0.0)[1]
        speed = np.sqrt((vel * vel).sum(axis=1))
        room = float(ob.true_distance(start, 0.0)) - scenario.params.lam
        w0 = float(speed.max())
        if room < safety_margin(w0, policy):
            return "out:no room to react at the start"
        if room < safety_margin(w0, policy) + w0 * acquisition:
            return "out:no room to see and react at the start"
    return "in"


def margin_policy(airframe, dimension: int, rate: float, mode: str, sigma: float = 0.0):
    """The vehicle margin a quadrotor run flies: the airframe's identified response, the
    tick period, the estimator's sample period as the state's age, 3σ of the sensor's
    position noise (the commander's ``bridge.controller.loop_config`` builds the same)."""
    from flightvf.vehicle_model import MarginPolicy
    from sim.sensors import StateNoise

    return MarginPolicy(
        response=airframe.vehicle_response(dimension),
        mode=mode,
        period=1.0 / rate,
        state_age=1.0 / StateNoise().rate,
        position_sigma=3.0 * sigma,
    )


def fly_sitl(sample: RunSample) -> dict:
    """Fly ``sample`` in ``sim.world.World`` with the commander's outer loop; the row's
    safety columns (see module doc)."""
    from flightlab.fly import fly_world, scenario_loop_config
    from flightvf.outer_loop import OuterLoop
    from sim.airframes import load_airframe
    from sim.world import World

    scenario = build_scenario(sample)
    sitl = sample.sitl
    n = scenario.dimension
    sensor_rng, sim_seed = _streams(sample)
    source = None
    world_kw: dict = {}
    if sample.lidar:
        from sim.sensors import ObstacleSensing

        # Only the lidar: the id-carrying point and pose streams are not computed at all.
        world_kw = dict(
            lidar=lidar_config(sample.sensor),
            obstacle_sensing=ObstacleSensing(poses=False, points=False),
        )
    elif sample.tracked:
        from sim.sensors import ObstacleSensing

        sen = sample.sensor
        rate, noise, dropout = float(sen["rate"]), float(sen["noise"]), float(sen["dropout"])
        points = sample.tracked == "points"
        world_kw = dict(
            obstacle_sensing=ObstacleSensing(
                poses=not points,
                pose_rate=rate,
                pose_pos_std=noise,
                pose_dropout=dropout,
                points=points,
                point_rate=rate,
                point_std=noise,
                point_dropout=dropout,
            )  # fmt: skip
        )
    elif sample.noisy:
        source = NoisySensor(scenario.obstacles, n, sensor_rng, sample.sensor)
    start = np.asarray(scenario.start, dtype=float)
    alt = float(scenario.altitude)
    pos0 = (start[0], start[1], alt if n == 2 else start[2])
    v_max = sample.labels["speed_limit"]
    airframe = load_airframe(sitl["airframe"])
    # 3σ of the position error of the points the field gets: the sensor's noise (the
    # lidar's per range; the tracker's fit is what the measurements below show).
    # Tracked: none here, each point's own 3σ comes from the tracker's covariance, as
    # the commander's does.
    sigma = float(sample.sensor["noise"]) if (sample.noisy or sample.lidar) else 0.0
    policy = margin_policy(airframe, n, float(sitl["control_rate"]), sitl["margin"], sigma)
    config = scenario_loop_config(
        scenario, max_speed=v_max if math.isfinite(v_max) else None, margin=policy
    )
    loop = OuterLoop(
        scenario.curve, scenario.params, config, method=sample.method, reverse=scenario.reverse
    )
    with World(
        scenario,
        n_vehicles=1,
        airframe=sitl["airframe"],
        seed=sim_seed,
        positions=[pos0],
        airborne=True,
        ground=(n == 2 or min(pos0[2], 0.0) >= 0.0),
        **world_kw,
    ) as world:
        if sample.lidar:
            source = LidarSensor(world, sample.sensor)
        elif sample.tracked:
            speed_max = airframe.vehicle_response(n).speed_max
            source = TrackedSensor(world, sample.tracked, sample.sensor, speed_max)
        res = fly_world(world, loop, scenario.duration, rate=sitl["control_rate"], source=source)
        safety = world.safety.summary()
    P = res.p[:, :n]
    K = len(res.t)
    max_speed = (
        float(np.sqrt((np.diff(P, axis=0) ** 2).sum(axis=1)).max() / (res.t[1] - res.t[0]))
        if K > 1
        else 0.0
    )
    row = metric_columns(
        res.metrics, steps=K, max_speed=max_speed, psi_T=psi_T_max(P, res.series),
        v_r=scenario.params.v_r,
    )  # fmt: skip
    row["airframe"] = airframe.name
    row["margin_mode"] = policy.mode
    row["vehicle_margin_max"] = float(np.max(res.series["margin"])) if K else 0.0
    row["laps"] = float(loop.laps.count)
    # The lidar knows an obstacle after its first scan and its velocity after the second.
    # So does a tracker of ids or poses.
    acquisition = 2.0 / float(sample.sensor["rate"]) if sample.lidar or sample.tracked else 0.0
    row["envelope"] = envelope_label(scenario, policy, config.max_speed, acquisition)
    row["body_min_distance"] = float(safety["min_distance"])
    row["body_contact"] = int(safety["collisions"]) > 0
    if isinstance(source, (LidarSensor, TrackedSensor)):
        row.update(source.summary())
    return row
