"""Campaign files: the random families a Monte Carlo safety campaign draws from.

A campaign file is TOML. Every randomised quantity is a *distribution* written
in one of four ways::

    v_r = 1.0                          # fixed
    h = [0.1, 0.3]                     # uniform on [lo, hi] (integers: inclusive)
    k_B = { log = [5.0, 50.0] }        # log-uniform on [lo, hi]
    kind = { choices = ["circle", "ellipse"] }   # uniform choice
    shape = "box"                      # a fixed choice

Obstacle speeds are given as multiples of the robot speed v_r, so that a family
is *within* Assumption 3 of the paper (‖Ψ_T^h‖ ≤ v_r, whose sufficient condition
here is that no obstacle surface point moves faster than v_r) or deliberately
*beyond* it; every run is labelled by the speed it actually got. A malformed
file raises :class:`CampaignError` naming the field (dotted path) and the rule.
"""

from __future__ import annotations

import hashlib
import json
import math
import pathlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from flightvf.params import MARGIN_MODES
from flightvf.tomlfile import TomlError, read_toml

MODES = ("kinematic", "sitl")
METHODS = ("safe", "baseline")
CURVE_KINDS = (
    "circle",
    "ellipse",
    "figure-eight",
    "paper-2d-static",
    "paper-2d-dynamic",
    "paper-3d-dynamic",
)
SHAPES = ("box", "sphere", "cylinder")
# What the field is given of the obstacles: "points" = the surface samples with their
# ids (exact, or noisy and lossy through [sensor] noise/dropout: NoisySensor); "lidar" =
# only what a simulated lidar on the vehicle returns (anonymous, body frame), tracked by
# flightvf.estimation.cloud.CloudTracker (flightlab.campaign.sensor.LidarSensor);
# "tracked-points" / "tracked-poses" = the commander's ids path: the world's id-carrying
# points (or bodies' poses) at [sensor] rate, noise and dropout, through the commander's
# ObstacleTracker, its covariance in the margin (flightlab.campaign.sensor.TrackedSensor).
SENSOR_MODELS = ("points", "lidar", "tracked-points", "tracked-poses")
TRACKED_MODELS = ("tracked-points", "tracked-poses")
MAX_LIDAR_BEAMS = 16383  # one rayTestBatch call (sim.sensors.MAX_RAYS_PER_BATCH)
MAX_AGENTS = 6
# Every size a campaign file sets is bounded, so that a typo (count = 1000000) is an
# error at once rather than a MemoryError after minutes of drawing.
MAX_RUNS = 1_000_000
MAX_OBSTACLES = 32
MAX_STEPS = 1_000_000  # duration / dt of one run
MAX_DURATION = 3600.0  # s of one run
MAX_SENSOR_RATE = 1000.0  # Hz
MAX_CONTROL_RATE = 1000.0  # Hz


class CampaignError(TomlError):
    """A campaign file is malformed: ``field`` (dotted), ``rule``, and once read from a
    file its ``file`` and ``line``; ``str()`` is ``file:line: field: rule``."""

    def __init__(
        self, field_name: str, rule: str, file: str | None = None, line: int | None = None
    ) -> None:
        super().__init__(file, field_name, rule, line)


@dataclass(frozen=True)
class Dist:
    """One randomised quantity: ``fixed``, ``uniform``, ``loguniform``, ``choice``."""

    kind: str
    values: tuple
    integer: bool = False

    def sample(self, rng: np.random.Generator) -> Any:
        """Draw one value; always consumes exactly one draw from ``rng`` (stable streams)."""
        u = float(rng.random())
        if self.kind == "fixed":
            return self.values[0]
        if self.kind == "choice":
            return self.values[min(int(u * len(self.values)), len(self.values) - 1)]
        lo, hi = self.values
        if self.integer:
            return int(lo + min(int(u * (hi - lo + 1)), hi - lo))
        if self.kind == "loguniform":
            return float(math.exp(math.log(lo) + u * (math.log(hi) - math.log(lo))))
        return float(lo + u * (hi - lo))

    @property
    def low(self) -> float:
        return min(self.values) if self.kind != "choice" else min(self.values)

    @property
    def high(self) -> float:
        return max(self.values)


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def parse_dist(
    value: Any,
    name: str,
    *,
    integer: bool = False,
    minimum: float | None = None,
    strict_minimum: bool = False,
    maximum: float | None = None,
    allowed: tuple | None = None,
) -> Dist:
    """Parse one distribution; ``allowed`` makes it categorical (strings)."""

    def check(x: Any, where: str) -> Any:
        if allowed is not None:
            if x not in allowed:
                raise CampaignError(where, f"must be one of {list(allowed)}, got {x!r}")
            return x
        if not _is_number(x):
            raise CampaignError(where, f"must be a number, got {x!r}")
        if not math.isfinite(x):
            raise CampaignError(where, "must be finite")
        if integer and int(x) != x:
            raise CampaignError(where, f"must be an integer, got {x!r}")
        if minimum is not None and (x <= minimum if strict_minimum else x < minimum):
            rel = ">" if strict_minimum else ">="
            raise CampaignError(where, f"must be {rel} {minimum}, got {x!r}")
        if maximum is not None and x > maximum:
            raise CampaignError(where, f"must be <= {maximum}, got {x!r}")
        return int(x) if integer else (float(x) if allowed is None else x)

    if isinstance(value, dict):
        keys = set(value)
        if keys == {"choices"}:
            choices = value["choices"]
            if not isinstance(choices, list) or not choices:
                raise CampaignError(f"{name}.choices", "must be a non-empty list")
            vals = tuple(check(c, f"{name}.choices[{i}]") for i, c in enumerate(choices))
            return Dist("choice", vals, integer)
        if keys == {"log"} and allowed is None:
            lo, hi = _pair(value["log"], f"{name}.log")
            lo, hi = check(lo, f"{name}.log[0]"), check(hi, f"{name}.log[1]")
            if lo <= 0:
                raise CampaignError(f"{name}.log", "log-uniform bounds must be > 0")
            if lo > hi:
                raise CampaignError(f"{name}.log", f"needs lo <= hi, got [{lo}, {hi}]")
            return Dist("loguniform", (lo, hi), integer)
        raise CampaignError(name, "a table must be { choices = [...] } or { log = [lo, hi] }")
    if isinstance(value, list):
        if allowed is not None:
            raise CampaignError(name, "categorical: use a string or { choices = [...] }")
        lo, hi = _pair(value, name)
        lo, hi = check(lo, f"{name}[0]"), check(hi, f"{name}[1]")
        if lo > hi:
            raise CampaignError(name, f"range needs lo <= hi, got [{lo}, {hi}]")
        return Dist("uniform", (lo, hi), integer)
    return Dist("fixed", (check(value, name),), integer)


def _pair(value: Any, name: str) -> tuple:
    if not isinstance(value, list) or len(value) != 2:
        raise CampaignError(name, f"a range is a list [lo, hi], got {value!r}")
    return value[0], value[1]


# Every key a campaign file may hold: (section, key) -> (default, parser kwargs).
_TOP = {
    "name": "campaign",
    "seed": 0,
    "runs": 100,
    "mode": "kinematic",
    "method": "safe",
    "duration": 15.0,
    "dt": 0.01,
    "dimension": 2,
    "agents": 1,
    "description": "",
}

_SECTIONS: dict[str, dict[str, tuple[Any, dict]]] = {
    "curve": {
        "kind": ("circle", {"allowed": CURVE_KINDS}),
        "size": (1.0, {"minimum": 0.0, "strict_minimum": True}),
        "aspect": (0.6, {"minimum": 0.0, "strict_minimum": True, "maximum": 1.0}),
        "height": (1.0, {}),
        "tilt": (0.0, {"minimum": 0.0}),
    },
    "obstacles": {
        "count": (1, {"integer": True, "minimum": 0, "maximum": MAX_OBSTACLES}),
        "shape": ("box", {"allowed": SHAPES}),
        "size": (0.4, {"minimum": 0.0, "strict_minimum": True}),
        "speed": (0.5, {"minimum": 0.0}),
        "spin": (0.0, {"minimum": 0.0, "maximum": 1.0}),
        "orbit": (0.5, {"minimum": 0.0, "strict_minimum": True}),
        "offset": (0.0, {"minimum": 0.0}),
        "beyond_fraction": (0.0, {"minimum": 0.0, "maximum": 1.0}),
        "beyond_speed": ([1.5, 2.5], {"minimum": 1.0, "strict_minimum": True}),
        "spacing": (0.05, {"minimum": 0.0, "strict_minimum": True}),
    },
    "sensor": {
        "model": ("points", {"allowed": SENSOR_MODELS}),
        # points: σ of each point (m); lidar: σ of each range (m)
        "noise": (0.0, {"minimum": 0.0}),
        "velocity_noise": (0.0, {"minimum": 0.0}),
        "dropout": (0.0, {"minimum": 0.0, "maximum": 1.0}),
        "rate": (50.0, {"minimum": 0.0, "strict_minimum": True, "maximum": MAX_SENSOR_RATE}),
        # lidar only: one horizontal row of `beams` rays over `fov` degrees centred on the
        # nose (360 = all round), `range` m; `dropout` is per return, `rate` the scan rate
        "beams": (720, {"integer": True, "minimum": 1, "maximum": MAX_LIDAR_BEAMS}),
        "fov": (360.0, {"minimum": 0.0, "strict_minimum": True, "maximum": 360.0}),
        "range": (8.0, {"minimum": 0.0, "strict_minimum": True}),
    },
    "params": {
        "v_r": (1.0, {"minimum": 0.0, "strict_minimum": True}),
        "k_G": (2.0, {"minimum": 0.0, "strict_minimum": True}),
        "lam": (0.1, {"minimum": 0.0, "strict_minimum": True}),
        "B_in": (0.05, {"minimum": 0.0, "strict_minimum": True}),
        "B_in0": (0.1, {"minimum": 0.0, "strict_minimum": True}),
        "k_B": (10.0, {"minimum": 0.0, "strict_minimum": True}),
        "h": (0.2, {"minimum": 0.0, "strict_minimum": True}),
    },
    "robot": {
        # Actuator limit ‖ṗ‖ ≤ max_speed·v_r; 0 = the unlimited single integrator (1).
        # Within Assumptions 1-3 ‖F‖ ≤ v_r, so a limit ≥ 1 only binds beyond them.
        "max_speed": (0.0, {"minimum": 0.0}),
    },
    "start": {
        "distance": ([0.0, 0.5], {"minimum": 0.0}),
        "clearance": (0.3, {"minimum": 0.0}),
    },
    "team": {
        # Several agents on one curve, one centralised joint field (paper §IV-A4).
        "rho": (0.25, {"minimum": 0.0, "strict_minimum": True}),
        "directions": ("opposite", {"allowed": ("same", "opposite")}),
        "phase_jitter": (0.3, {"minimum": 0.0}),
    },
    "sitl": {
        "airframe": ("cf2x", {"allowed": None}),
        "altitude": (1.0, {"minimum": 0.0, "strict_minimum": True}),
        "control_rate": (
            50.0,
            {"minimum": 0.0, "strict_minimum": True, "maximum": MAX_CONTROL_RATE},
        ),
        # The outer loop's vehicle margin (flightvf.vehicle_model): approach | worst | none
        "margin": ("approach", {"allowed": None}),
    },
}


@dataclass(frozen=True)
class CampaignSpec:
    """A validated campaign. ``dists[section][key]`` are :class:`Dist` objects."""

    name: str
    seed: int
    runs: int
    mode: str
    method: str
    duration: Dist
    dt: float
    dimension: Dist
    agents: Dist
    dists: dict[str, dict[str, Any]]
    raw: dict = field(repr=False, default_factory=dict)
    description: str = ""
    source: str = "<campaign>"  # the file it was read from (named in errors)

    def fingerprint(self) -> str:
        """Hash of everything that determines a run's result (not ``runs`` nor ``name``)."""
        data = {k: v for k, v in self.raw.items() if k not in ("runs", "name", "description")}
        text = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def with_overrides(self, *, runs: int | None = None, seed: int | None = None) -> CampaignSpec:
        raw = dict(self.raw)
        if runs is not None:
            raw["runs"] = runs
        if seed is not None:
            raw["seed"] = seed
        return parse_campaign(raw, source=self.source)

    def to_toml(self) -> str:
        from flightlab.campaign.tomlio import dumps

        return dumps(self.raw)


def parse_campaign(data: dict, source: str = "<campaign>") -> CampaignSpec:
    """Validate a campaign dictionary (the parsed TOML)."""
    if not isinstance(data, dict):
        raise CampaignError("<root>", "a campaign is a TOML table")
    for key in data:
        if key not in _TOP and key not in _SECTIONS:
            known = sorted(list(_TOP) + list(_SECTIONS))
            raise CampaignError(key, f"unknown key (known: {', '.join(known)})")
    raw = {k: data[k] for k in data}

    name = data.get("name", _TOP["name"])
    if not isinstance(name, str) or not name:
        raise CampaignError("name", "must be a non-empty string")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise CampaignError("description", "must be a string")
    seed = data.get("seed", _TOP["seed"])
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise CampaignError("seed", f"must be an integer >= 0, got {seed!r}")
    runs = data.get("runs", _TOP["runs"])
    if not isinstance(runs, int) or isinstance(runs, bool) or not 1 <= runs <= MAX_RUNS:
        raise CampaignError("runs", f"must be an integer in [1, {MAX_RUNS}], got {runs!r}")
    mode = data.get("mode", _TOP["mode"])
    if mode not in MODES:
        raise CampaignError("mode", f"must be one of {list(MODES)}, got {mode!r}")
    method = data.get("method", _TOP["method"])
    if method not in METHODS:
        raise CampaignError("method", f"must be one of {list(METHODS)}, got {method!r}")
    duration = parse_dist(
        data.get("duration", _TOP["duration"]),
        "duration",
        minimum=0.0,
        strict_minimum=True,
        maximum=MAX_DURATION,
    )
    dt = data.get("dt", _TOP["dt"])
    if not _is_number(dt) or not (0.0 < dt <= 0.1):
        raise CampaignError("dt", f"must be a number in (0, 0.1], got {dt!r}")
    if duration.high / dt > MAX_STEPS:
        raise CampaignError(
            "dt",
            f"duration / dt must be <= {MAX_STEPS} steps per run, got "
            f"{duration.high:g} / {dt:g} = {duration.high / dt:.3g}",
        )
    dimension = parse_dist(
        data.get("dimension", _TOP["dimension"]), "dimension", integer=True, minimum=2, maximum=3
    )
    agents = parse_dist(
        data.get("agents", _TOP["agents"]), "agents", integer=True, minimum=1, maximum=MAX_AGENTS
    )
    if agents.high > 1 and mode == "sitl":
        raise CampaignError("agents", "multi-agent runs are kinematic only (mode = 'kinematic')")

    dists: dict[str, dict[str, Any]] = {}
    for section, keys in _SECTIONS.items():
        table = data.get(section, {})
        if not isinstance(table, dict):
            raise CampaignError(section, "must be a table")
        for key in table:
            if key not in keys:
                raise CampaignError(
                    f"{section}.{key}", f"unknown key (known: {', '.join(sorted(keys))})"
                )
        parsed: dict[str, Any] = {}
        for key, (default, kwargs) in keys.items():
            value = table.get(key, default)
            where = f"{section}.{key}"
            if kwargs.get("allowed", ()) is None:  # free string
                if not isinstance(value, str) or not value:
                    raise CampaignError(where, "must be a non-empty string")
                parsed[key] = value
            else:
                parsed[key] = parse_dist(value, where, **kwargs)
        dists[section] = parsed

    if dists["sitl"]["margin"] not in MARGIN_MODES:
        raise CampaignError("sitl.margin", f"one of {list(MARGIN_MODES)}")
    if agents.high > 1 and dists["robot"]["max_speed"].high > 0.0:
        raise CampaignError("robot.max_speed", "a speed limit is for single-agent runs only")
    p = dists["params"]
    if p["B_in0"].low <= p["B_in"].high:
        raise CampaignError("params.B_in0", "must exceed params.B_in for every draw (B_in0 > B_in)")
    if mode == "sitl" and dimension.low < 2:
        raise CampaignError("dimension", "must be 2 or 3")
    _check_obstacle_sampling(dists["obstacles"])
    _check_sensor_model(dists["sensor"], mode, dimension)
    return CampaignSpec(
        name=name,
        seed=seed,
        runs=runs,
        mode=mode,
        method=method,
        duration=duration,
        dt=float(dt),
        dimension=dimension,
        agents=agents,
        dists=dists,
        raw=raw,
        description=description,
        source=source,
    )


def _check_sensor_model(sensor: dict, mode: str, dimension: Dist) -> None:
    """The lidar model needs the simulator's PyBullet world (quadrotor mode: kinematic
    runs have none) and, with one horizontal beam row, a 2-D family; the tracked models
    the world's sensors (quadrotor mode). Neither measures velocities."""
    models = set(sensor["model"].values)
    if models & set(TRACKED_MODELS):
        if mode != "sitl":
            raise CampaignError(
                "sensor.model", "the tracked models observe the quadrotor world: mode = 'sitl'"
            )
        if sensor["velocity_noise"].high > 0.0:
            raise CampaignError(
                "sensor.velocity_noise", "the tracked models measure no velocities: 0"
            )
    if "lidar" not in models:
        return
    if mode != "sitl":
        raise CampaignError(
            "sensor.model", "the lidar model is cast in the quadrotor world: needs mode = 'sitl'"
        )
    if dimension.high != 2:
        raise CampaignError(
            "dimension", "the lidar model is one horizontal beam row: 2-D families only"
        )
    if sensor["velocity_noise"].high > 0.0:
        raise CampaignError(
            "sensor.velocity_noise", "the lidar measures no velocities (the tracker does): 0"
        )


def _check_obstacle_sampling(obstacles: dict) -> None:
    """The largest obstacle at the finest spacing must be a valid scenario obstacle
    (flightvf.scenario bounds its surface points): checked once here, not per run."""
    from flightvf.scenario import ScenarioError, scenario_from_dict

    if obstacles["count"].high == 0:
        return
    size = float(obstacles["size"].high)
    spacing = float(obstacles["spacing"].low)
    shapes = obstacles["shape"].values
    for n in (2, 3):  # the paper's curves fix the dimension whatever the draw
        for shape in shapes:
            if shape == "box":
                table: dict = {"shape": "box", "size": [size] * n}
            elif shape == "sphere":
                table = {"shape": "sphere", "radius": size / 2.0}
            else:
                table = {"shape": "cylinder", "radius": size / 2.0, "height": size}
            doc = {
                "name": "probe",
                "dimension": n,
                "duration": 1.0,
                "start": [0.0] * n,
                "curve": {"kind": "circle"},
                "params": {"M": [[0, -1, 0], [1, 0, 0], [0, 0, 0]]} if n == 3 else {},
                "obstacles": [dict(table, id="probe", spacing=spacing)],
            }
            try:
                scenario_from_dict(doc)
            except ScenarioError as exc:
                raise CampaignError(
                    "obstacles.spacing",
                    f"{exc.rule} (a {shape} of size {size:g} m at spacing {spacing:g} m)",
                ) from None


def load_campaign(path: str | pathlib.Path) -> CampaignSpec:
    """Read and validate a campaign TOML file (or a shipped example by bare name)."""
    path = pathlib.Path(path)
    if not path.exists() and path.suffix == "" and (EXAMPLES / f"{path}.toml").exists():
        path = EXAMPLES / f"{path}.toml"
    try:
        doc = read_toml(path)
    except TomlError as exc:
        raise CampaignError(exc.field, exc.rule, exc.file, exc.line) from None
    try:
        return parse_campaign(doc.data, source=str(path))
    except CampaignError as exc:
        raise CampaignError(exc.field, exc.rule, doc.file, doc.line(exc.field)) from None


EXAMPLES = pathlib.Path(__file__).resolve().parent / "examples"


def example(name: str) -> pathlib.Path:
    """Path of a shipped example campaign (``paper-family``, ``tiny``, ...)."""
    path = EXAMPLES / f"{name}.toml"
    if not path.exists():
        names = sorted(p.stem for p in EXAMPLES.glob("*.toml"))
        raise CampaignError("example", f"no example {name!r} (have: {', '.join(names)})")
    return path
