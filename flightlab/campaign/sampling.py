"""Drawing one run of a campaign: each run is fully determined by (campaign, seed, index).

The run's random stream is ``SeedSequence(seed, spawn_key=(index,))`` — exactly
the ``index``-th child of ``SeedSequence(seed).spawn(...)`` — so any run can be
drawn alone, in any order, on any machine, without drawing the runs before it.
Its two children drive the scenario draw and the sensor noise separately, so
turning the sensor model on does not change the scenarios.

A drawn run is plain data: a scenario table in the format of
``flightvf/scenarios/*.toml`` (written out by :func:`write_scenario` and
loadable by ``flightvf.scenario.load_scenario``), the sensor model, and labels
(the obstacles' peak surface speed against v_r: Assumption 3 of the paper).
"""

from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass, field

import numpy as np

from flightlab.campaign.spec import CampaignSpec
from flightlab.campaign.tomlio import dumps

# M of (21): rotation about z, the paper's choice for the 3-D flights.
M_3D = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
# The paper's curves fix the dimension (and their size); the others take it from the draw.
PAPER_CURVES = {"paper-2d-static": 2, "paper-2d-dynamic": 2, "paper-3d-dynamic": 3}
START_ATTEMPTS = 200
# Bumped whenever a change here or in execute.py changes what a (campaign, seed, index)
# draws or measures: stored results of another version are not resumed.
SAMPLING_VERSION = 1


class SamplingError(RuntimeError):
    """No admissible start was found for a run (reported as status ``invalid``)."""


@dataclass(frozen=True)
class RunSample:
    """Everything one run needs, as plain data (picklable, TOML-writable)."""

    index: int
    seed: int
    campaign: str
    fingerprint: str
    mode: str
    method: str
    dt: float
    scenario: dict
    sensor: dict
    labels: dict = field(default_factory=dict)
    sitl: dict = field(default_factory=dict)
    team: dict | None = None

    @property
    def lidar(self) -> bool:
        """The field sees the obstacles only through the simulated lidar."""
        return self.sensor.get("model", "points") == "lidar"

    @property
    def tracked(self) -> str | None:
        """ "points" or "poses" when the field sees the obstacles through the commander's
        ``ObstacleTracker`` on the world's id-carrying stream (``TrackedSensor``)."""
        model = self.sensor.get("model", "points")
        return model.removeprefix("tracked-") if model.startswith("tracked-") else None

    @property
    def noisy(self) -> bool:
        """Surface points with ids, but noisy or lossy (``NoisySensor``)."""
        s = self.sensor
        if self.lidar or self.tracked:
            return False
        return s["noise"] > 0.0 or s["velocity_noise"] > 0.0 or s["dropout"] > 0.0


def run_seed_sequence(seed: int, index: int) -> np.random.SeedSequence:
    """The run's own stream: the ``index``-th spawned child of ``SeedSequence(seed)``."""
    return np.random.SeedSequence(seed, spawn_key=(int(index),))


def run_streams(seed: int, index: int) -> tuple[np.random.Generator, np.random.Generator]:
    """(scenario stream, sensor stream) of one run."""
    scen, sensor = run_seed_sequence(seed, index).spawn(2)
    return np.random.default_rng(scen), np.random.default_rng(sensor)


def _unit(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=n)
    return v / max(np.linalg.norm(v), 1e-12)


def _orthonormal_pair(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    a = _unit(rng, n)
    b = rng.normal(size=n)
    b -= (b @ a) * a
    b /= max(np.linalg.norm(b), 1e-12)
    return a, b


def _round(x) -> list[float] | float:
    """Round for readable scenario files; the file, not the float, defines the run."""
    if np.ndim(x) == 0:
        return float(round(float(x), 12))
    return [float(round(float(v), 12)) for v in np.asarray(x).ravel()]


def curve_table(kind: str, n: int, a: float, b: float, height: float, tilt: float) -> dict:
    """The scenario's ``[curve]`` table for a campaign curve family."""
    center = [0.0, 0.0] if n == 2 else [0.0, 0.0, height]
    table: dict = {"kind": kind}
    if kind == "circle":
        table.update(radius=_round(a), center=center)
    elif kind in ("ellipse", "figure-eight"):
        table.update(a=_round(a), b=_round(b), center=center)
    elif kind in PAPER_CURVES:
        return table
    else:
        raise ValueError(f"unknown campaign curve kind {kind!r}")
    if n == 3 and tilt != 0.0:
        table["basis"] = [[1.0, 0.0, 0.0], _round([0.0, math.cos(tilt), math.sin(tilt)])]
    return table


def _shape_table(shape: str, n: int, size: float) -> tuple[dict, float]:
    """Scenario keys of an obstacle shape of characteristic ``size`` and its xy radius."""
    if shape == "box":
        return {"shape": "box", "size": _round([size] * n)}, size * math.sqrt(2.0) / 2.0
    if shape == "sphere":
        return {"shape": "sphere", "radius": _round(size / 2.0)}, size / 2.0
    return {"shape": "cylinder", "radius": _round(size / 2.0), "height": _round(size)}, size / 2.0


def _orbit_motion(
    q: np.ndarray, A: float, omega: float, a: np.ndarray, b: np.ndarray, phi: float
) -> dict:
    """Motion keys of a circular orbit q + A·(a·sin(ωt+φ) + b·cos(ωt+φ)).

    Per axis that is R_j·sin(ωt + φ + ψ_j) with R_j = A·hypot(a_j, b_j),
    ψ_j = atan2(b_j, a_j): the geometry module's offset/amplitude/omega/phase.
    """
    amp = A * np.hypot(a, b)
    phase = phi + np.arctan2(b, a)
    om = np.where(amp > 0.0, omega, 0.0)
    return {
        "offset": _round(q),
        "amplitude": _round(amp),
        "omega": _round(om),
        "phase": _round(np.mod(phase, 2 * math.pi)),
    }


def sample_run(spec: CampaignSpec, index: int) -> RunSample:
    """Draw run ``index`` of ``spec`` (pure function of the campaign, its seed and index)."""
    from flightvf.scenario import scenario_from_dict  # beside the math, like campaign

    if not 0 <= index:
        raise ValueError(f"run index must be >= 0, got {index}")
    rng, _ = run_streams(spec.seed, index)
    d = spec.dists
    n = int(spec.dimension.sample(rng))
    kind = d["curve"]["kind"].sample(rng)
    n = PAPER_CURVES.get(kind, n)
    duration = float(spec.duration.sample(rng))
    params = {k: d["params"][k].sample(rng) for k in ("v_r", "k_G", "lam", "B_in", "B_in0", "k_B")}
    params["h"] = d["params"]["h"].sample(rng)
    if n == 3:
        params["M"] = M_3D
    params = {k: (_round(v) if k != "M" else v) for k, v in params.items()}
    v_r = params["v_r"]

    a = d["curve"]["size"].sample(rng)
    b = a * d["curve"]["aspect"].sample(rng)
    height = d["curve"]["height"].sample(rng)
    tilt = d["curve"]["tilt"].sample(rng)
    curve = curve_table(kind, n, a, b, height, tilt)

    base = {
        "name": f"{spec.name}-{index}",
        "dimension": n,
        "duration": _round(duration),
        "start": [0.0] * n,
        "method": spec.method,
        "reverse": False,
        "curve": curve,
        "params": params,
    }
    if n == 2:
        base["altitude"] = _round(d["sitl"]["altitude"].sample(rng))
    else:
        d["sitl"]["altitude"].sample(rng)  # keep the stream aligned across dimensions
    curve_obj = scenario_from_dict(base).curve

    o = d["obstacles"]
    count = int(o["count"].sample(rng))
    beyond = bool(rng.random() < o["beyond_fraction"].sample(rng))
    obstacles = []
    for j in range(count):
        shape = o["shape"].sample(rng)
        size = o["size"].sample(rng)
        within_ratio = o["speed"].sample(rng)
        beyond_ratio = o["beyond_speed"].sample(rng)
        ratio = beyond_ratio if beyond else within_ratio
        spin = o["spin"].sample(rng)
        A = o["orbit"].sample(rng)
        offset = o["offset"].sample(rng)
        s_k = float(rng.uniform(0.0, 2.0 * math.pi))
        phi = float(rng.uniform(0.0, 2.0 * math.pi))
        spin_sign = 1.0 if rng.random() < 0.5 else -1.0
        if n == 2:
            a_dir = np.array([1.0, 0.0])
            b_dir = np.array([0.0, 1.0]) * (1.0 if rng.random() < 0.5 else -1.0)
        else:
            a_dir, b_dir = _orthonormal_pair(rng, n)
        normal = _unit(rng, n)
        table, r_xy = _shape_table(shape, n, size)
        u = ratio * v_r
        u_spin, u_lin = spin * u, (1.0 - spin) * u
        q = curve_obj.value(s_k, 0.0) + offset * normal
        motion = _orbit_motion(q, A, u_lin / A, a_dir, b_dir, phi)
        motion["yaw0"] = _round(rng.uniform(0.0, 2.0 * math.pi))
        motion["yaw_rate"] = _round(spin_sign * u_spin / r_xy)
        table.update(id=f"obstacle-{j}", spacing=_round(o["spacing"].sample(rng)), motion=motion)
        obstacles.append({"id": table.pop("id"), **table})
    scenario = dict(base, obstacles=obstacles)

    probe = scenario_from_dict(scenario)
    start = _draw_start(spec, rng, probe, n)
    scenario["start"] = _round(start)

    sensor = {k: float(d["sensor"][k].sample(rng)) for k in ("noise", "velocity_noise", "dropout")}
    sensor["rate"] = float(d["sensor"]["rate"].sample(rng))
    max_speed = float(d["robot"]["max_speed"].sample(rng)) * v_r
    speed = peak_obstacle_speed(probe.obstacles, duration)
    labels = {
        "declared_beyond": beyond,
        "max_obstacle_speed": speed,
        "speed_ratio": speed / v_r,
        "assumption3_declared": "beyond" if speed > v_r * (1.0 + 1e-9) else "within",
        "speed_limit": max_speed if max_speed > 0.0 else math.inf,
    }
    # Drawn last, so that single-agent runs draw exactly what they drew before teams existed.
    agents = int(spec.agents.sample(rng))
    team = _draw_team(spec, rng, probe, agents) if agents > 1 else None
    # The sensor model and the lidar's pattern come after that, for the same reason: a
    # family differing only in its sensor draws the same scenarios, starts and rates.
    ds = d["sensor"]
    sensor["model"] = ds["model"].sample(rng)
    sensor["beams"] = int(ds["beams"].sample(rng))
    sensor["fov"] = float(ds["fov"].sample(rng))
    sensor["range"] = float(ds["range"].sample(rng))
    if team is not None:
        scenario["start"] = team["starts"][0]
        scenario["params"]["lam"] = _round(team["rho"] / math.sqrt(2.0))
    return RunSample(
        team=team,
        index=int(index),
        seed=spec.seed,
        campaign=spec.name,
        fingerprint=spec.fingerprint(),
        mode=spec.mode,
        method=spec.method,
        dt=spec.dt,
        scenario=scenario,
        sensor=sensor,
        labels=labels,
        sitl={
            "airframe": d["sitl"]["airframe"],
            "control_rate": float(d["sitl"]["control_rate"].sample(rng)),
            "margin": d["sitl"]["margin"],
        },
    )


def _draw_start(spec: CampaignSpec, rng: np.random.Generator, probe, n: int) -> np.ndarray:
    """A start near the curve, clear of every obstacle and outside its blending zone.

    The theorem needs p(0) ∈ S^h (B ≥ 0); the campaign asks more, B ≥ B_in0 and a
    true clearance, so a run starts in free flight and not already avoiding.
    """
    from flightvf.geometry import sample_obstacles, true_distance
    from flightvf.safe_field import safe_field

    dist = spec.dists["start"]["distance"]
    clearance = spec.dists["start"]["clearance"].sample(rng)
    obstacles = probe.obstacles
    points, velocities = sample_obstacles(obstacles, 0.0)
    points, velocities = points[:, :n], velocities[:, :n]
    for _ in range(START_ATTEMPTS):
        s0 = float(rng.uniform(0.0, 2.0 * math.pi))
        p0 = probe.curve.value(s0, 0.0) + dist.sample(rng) * _unit(rng, n)
        if not obstacles:
            return p0
        if true_distance(obstacles, p0, 0.0) < probe.params.lam + clearance:
            continue
        terms = safe_field(p0, 0.0, probe.curve, points, velocities, probe.params, terms=True)
        if float(terms.B) >= probe.params.B_in0:
            return p0
    raise SamplingError(f"no start clear of the obstacles after {START_ATTEMPTS} draws")


def _draw_team(spec: CampaignSpec, rng: np.random.Generator, probe, k: int) -> dict:
    """k agents on the run's curve: phases 2πi/k + jitter, directions, starts near their places.

    The joint safe field works in R^{kn} with λ = ρ/√2 (``multirobot.rho_to_lambda``),
    which then also applies to the obstacles (lifted for every agent).
    """
    from flightvf.geometry import true_distance
    from flightvf.multirobot import JointCurve, MultiRobotError, MultiRobotSystem

    t = spec.dists["team"]
    rho = float(t["rho"].sample(rng))
    directions = t["directions"].sample(rng)
    jitter = t["phase_jitter"].sample(rng)
    dirs = np.ones(k) if directions == "same" else np.where(np.arange(k) % 2 == 0, 1.0, -1.0)
    dist = spec.dists["start"]["distance"]
    clearance = spec.dists["start"]["clearance"].sample(rng)
    n = probe.dimension
    for _ in range(START_ATTEMPTS):
        phases = 2.0 * math.pi * np.arange(k) / k + rng.uniform(-jitter, jitter, size=k)
        phases[0] = 0.0
        curve = JointCurve.shared(probe.curve, k, phases=phases, directions=dirs)
        system = MultiRobotSystem(curve, rho, probe.params, obstacles=probe.obstacles)
        starts = np.array(
            [probe.curve.value(float(ph), 0.0) + dist.sample(rng) * _unit(rng, n) for ph in phases]
        )
        if probe.obstacles and np.min(true_distance(probe.obstacles, starts, 0.0)) < (
            system.lam + clearance
        ):
            continue
        try:
            # Pairs beyond rho and B >= 0: p(0) in S^h, what Theorem 1 needs.
            system.check_start(starts)
        except MultiRobotError:
            continue
        return {
            "k": k,
            "rho": _round(rho),
            "phases": _round(phases),
            "directions": _round(dirs),
            "starts": [_round(s) for s in starts],
        }
    raise SamplingError(f"no safe start for {k} agents after {START_ATTEMPTS} draws")


def peak_obstacle_speed(obstacles, duration: float, samples: int = 64) -> float:
    """Largest surface-point speed ‖ȯ_i(t)‖ over the run (the Assumption 3 label)."""
    best = 0.0
    ts = np.linspace(0.0, max(duration, 0.0), samples)
    for ob in obstacles:
        _, v = ob.sample_many(ts)
        if v.size:
            best = max(best, float(np.sqrt(_squared_norms(v).max())))
    return best


def _squared_norms(v: np.ndarray) -> np.ndarray:
    """(v * v).sum(axis=-1), summed left to right as that reduction does, in whole-array
    passes: numpy's reduction over an axis of 2 or 3 costs ~20 ns per point, and this
    was most of a run's sampling (max √ = √ max: the square root is monotone)."""
    sq = v[..., 0] * v[..., 0]
    for j in range(1, v.shape[-1]):
        sq += v[..., j] * v[..., j]
    return sq


def scenario_text(sample: RunSample, replay: str | None = None) -> str:
    """The run as a scenario TOML file, with its provenance in comments."""
    head = [
        f"# Run {sample.index} of campaign {sample.campaign!r} (seed {sample.seed}, "
        f"fingerprint {sample.fingerprint}).",
        f"# Mode {sample.mode}, dt {sample.dt}; sensor {sample.sensor.get('model', 'points')}, "
        f"noise {sample.sensor['noise']} m, "
        f"velocity noise {sample.sensor['velocity_noise']} m/s, dropout "
        f"{sample.sensor['dropout']}, rate {sample.sensor['rate']} Hz; speed limit "
        f"{sample.labels['speed_limit']} m/s.",
        f"# Peak obstacle speed {sample.labels['max_obstacle_speed']:.4f} m/s "
        f"(Assumption 3 {sample.labels['assumption3_declared']}).",
    ]
    if replay:
        head.append(f"# Replay: {replay}")
    data = sample.scenario
    if sample.team is not None:
        team = sample.team
        head.append(
            f"# {team['k']} agents, one joint field (rho {team['rho']} m, λ = rho/√2): "
            "[[vehicles]] lists each agent's start, phase and direction on the curve."
        )
        data = dict(data)
        data["vehicles"] = [
            {"start": st, "phase": ph, "direction": d, "rho": team["rho"]}
            for st, ph, d in zip(team["starts"], team["phases"], team["directions"])
        ]
    return "\n".join(head) + "\n\n" + dumps(data)


def write_scenario(sample: RunSample, path: str | pathlib.Path, replay: str | None = None) -> None:
    """Write the run's scenario file (loadable by ``flightvf.scenario.load_scenario``)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(scenario_text(sample, replay))
