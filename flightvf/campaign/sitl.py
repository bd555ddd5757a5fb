"""SITL mode: one campaign run flown by a simulated quadrotor, in-process, no network.

The simulator (``sim.world.World``: PyBullet rigid body, motors with lag and the
PX4-like cascaded inner loop) flies the run; the outer loop here is the
commander's job in miniature: at ``sitl.control_rate`` Hz read the vehicle's
*estimated* state, evaluate the safe field F(p, t) on the obstacle points (exact
or through the campaign's noisy sensor), and send F as a velocity setpoint. The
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

from flightvf.campaign.execute import build_scenario, metric_columns, psi_T_max
from flightvf.campaign.sampling import RunSample, run_seed_sequence
from flightvf.campaign.sensor import NoisySensor

ALTITUDE_GAIN = 1.5  # 1/s, vertical velocity per metre of altitude error (2-D runs)


def _streams(sample: RunSample) -> tuple[np.random.Generator, int]:
    # Children 0 and 1 are the scenario and sensor streams; 2 seeds the simulator.
    _, sensor, sim = run_seed_sequence(sample.seed, sample.index).spawn(3)
    return np.random.default_rng(sensor), int(sim.generate_state(1)[0])


def fly_sitl(sample: RunSample) -> dict:
    """Fly ``sample`` in ``sim.world.World``; the row's safety columns (see module doc)."""
    from flightvf.runner import compute_metrics
    from flightvf.safe_field import METHODS
    from sim.world import World

    scenario = build_scenario(sample)
    sitl = sample.sitl
    n = scenario.dimension
    params, curve, reverse = scenario.params, scenario.curve, scenario.reverse
    field_fn = METHODS[sample.method]
    sensor_rng, sim_seed = _streams(sample)
    if sample.noisy:
        source = NoisySensor(scenario.obstacles, n, sensor_rng, sample.sensor)
    else:

        def source(t, q):
            return scenario.sample_obstacles(t)

    start = np.asarray(scenario.start, dtype=float)
    alt = float(scenario.altitude)
    pos0 = (start[0], start[1], alt if n == 2 else start[2])
    v_max = sample.labels["speed_limit"]
    with World(
        scenario,
        n_vehicles=1,
        airframe=sitl["airframe"],
        seed=sim_seed,
        positions=[pos0],
        airborne=True,
        ground=(n == 2 or min(pos0[2], 0.0) >= 0.0),
    ) as world:
        vehicle = world.vehicles[0]
        per_tick = max(1, round(1.0 / (sitl["control_rate"] * world.dt)))
        ticks = int(round(scenario.duration / (per_tick * world.dt)))
        K = ticks + 1
        ts = np.empty(K)
        P = np.empty((K, n))
        Fs = np.empty((K, n))
        true_d = np.empty(K)
        keys = ("B", "Theta", "dD_h_dt", "D_O", "curve_distance")
        series = {k: np.full(K, np.nan) for k in keys}
        series["witness_obstacle"] = np.full((K, n), np.nan)
        s_prev = None
        for k in range(K):
            t = world.t
            est = vehicle.estimated_state().pos
            q = np.array(est[:n], dtype=float)
            pts, vel = source(t, q)
            ft = field_fn(q, t, curve, pts, vel, params, reverse=reverse, s_prev=s_prev, terms=True)
            s_prev = ft.s_star
            F = np.asarray(ft.F, dtype=float)
            if math.isfinite(v_max):
                norm = float(np.sqrt(F @ F))
                F = F * (v_max / norm) if norm > v_max else F
            truth = vehicle.true_state.pos
            ts[k], P[k], Fs[k] = t, truth[:n], F
            true_d[k] = scenario.true_distance(truth[:n] if n == 2 else truth, t)
            for name in keys:
                v = getattr(ft, name, None)
                if v is not None:
                    series[name][k] = v
            series["witness_obstacle"][k] = ft.witness_obstacle
            if k == K - 1:
                break
            cmd = (F[0], F[1], ALTITUDE_GAIN * (alt - est[2])) if n == 2 else tuple(F)
            vehicle.set_velocity_setpoint(cmd)
            world.step(per_tick)
        safety = world.safety.summary()
    m = compute_metrics(
        ts, P, Fs, true_d, series["B"], series["curve_distance"], params.lam, D_O=series["D_O"]
    )
    max_speed = (
        float(np.sqrt((np.diff(P, axis=0) ** 2).sum(axis=1)).max() / (ts[1] - ts[0]))
        if K > 1
        else 0.0
    )
    row = metric_columns(
        m, steps=K, max_speed=max_speed, psi_T=psi_T_max(P, series), v_r=params.v_r
    )
    row["body_min_distance"] = float(safety["min_distance"])
    row["body_contact"] = int(safety["collisions"]) > 0
    return row
