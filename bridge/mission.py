"""Mission files: what the commander flies, validated with errors that name the field and the line.

A mission refers to a scenario (``flightvf/scenarios/*.toml`` by name, or a
path relative to the mission file) for the curve, the field parameters and the
obstacle geometry, and adds what flying needs. Any scenario section can be
overridden here. Format (every key but ``scenario`` is optional)::

    name = "paper-3d-dynamic"
    scenario = "paper-3d-dynamic"   # builtin scenario name or a path
    takeoff_altitude = 1.0          # m above where the vehicle stands
    duration = 40.0                 # vehicle seconds of field following ...
    laps = 2                        # ... or laps of the curve (whichever comes first)
    method = "safe"                 # "safe" | "baseline"  (default: the scenario's)
    reverse = false
    accel_feedforward = true        # dF/dt along the flow as acceleration feed-forward
    time_origin = "vehicle"         # t of c(s, t): the vehicle clock, or "mission" (0 at start)
    max_speed = 2.0                 # m/s, a clamp on every setpoint (default 2 v_r; <= 20)
    yaw = "fixed"                   # "fixed" (keep the takeoff heading) | "velocity"
    altitude = 1.0                  # flight height of a 2-D scenario (default: the scenario's)
    origin = [0, 0, 0]              # world position of the vehicle's LOCAL_NED origin
    margin = "approach"             # vehicle margin: "approach" | "worst" | "none" (paper's field)

    [response]   # the vehicle's identified lag distance (flightvf.vehicle_model; python -m
    lag = 0.204  # sim.identify prints it for our airframes); a conservative default if absent
    accel = 3.55         # m/s^2
    speed_max = 3.0      # m/s
    radius = 0.06        # m, body radius (the check warns when lam does not cover it)

    [curve]      # replaces the scenario's curve: kind + keys (kind = "spline", waypoints = [...])
    [params]     # merged key by key into the scenario's FieldParams

    [obstacles]
    source = "mavlink"   # "mavlink" (observations from system_id) | "static" | "none"
                         # | "lidar" | "depth": anonymous returns (obstacles.CloudObstacles;
                         #   tracker = keys of estimation.cloud.CloudTrackerConfig)
                         # | "rangefinders": the same, tuned for a few DISTANCE_SENSOR
                         #   beams (one return per object: min_points = 1)
    system_id = 200
    coast_after = 0.3    # s without obstacle data: the tracks coast (predict only)
    hold_after = 1.0     # s without obstacle data: hold rather than fly blind
    use = "poses"        # "poses" (ODOMETRY of the scenario's bodies) | "points" | "both"
    max_rate = 30.0      # Hz of vehicle time: scans and poses beyond this are skipped
    feedforward = true   # false: the field gets ȯ = 0 (no ∂D^h/∂t feed-forward) -- the
                         #   paper's ablation, for experiments only: it is not safe
    coverage = "all"     # what the obstacle sensor sees of the horizon: "all", or arcs
                         #   [[from, to], ...] in degrees clockwise from the nose (body
                         #   frame), e.g. [[-43.5, 43.5]] for one forward depth camera;
                         #   checked against the envelope (flightvf.coverage). Default
                         #   "all" for "mavlink"/"static"; undeclared (a warning) for
                         #   the anonymous sources, whose sensors the commander cannot see
    tracker = {}         # passed to flightvf.estimation's tracker configuration
    [[obstacles.list]]   # static list, scenario [[obstacles]] format (default: the scenario's)

    [link]
    state_timeout = 0.3      # vehicle state older than this (s) -> hold
    heartbeat_timeout = 15.0 # wall s to wait for the first heartbeat
    ready_timeout = 20.0     # wall s to wait for a position and pre-arm checks
    lost_after = 10.0        # wall s without a heartbeat: the link is lost, give up

    [landing]                # how the mission ends (see "Landing" below)
    method = "safe"          # "safe": clear, then descend with the avoidance on | "direct"
    clear_timeout = 20.0     # vehicle s of field following after the end, waiting to be clear
    descent_speed = 0.5      # m/s of the offboard descent
    handover_height = 0.25   # m above the takeoff point: NAV_LAND / LAND from here
    horizon = 2.0            # s added to the descent time in the clearance prediction

    [geofence]               # world box; setpoints that leave it are cut to the boundary
    min = [-4, -4, 0.2]
    max = [4, 4, 3.0]

    [[vehicles]]             # several vehicles: one joint field (flightvf.multirobot)
    system_id = 1
    connect = "udpin:0.0.0.0:14540"
    curve = { kind = "circle", radius = 1.0 }   # its own curve (default: the mission's)
    reverse = false          # run its curve backwards (the paper's Fig. 4)
    phase = 0.0              # its place on the curve: c(s + phase)
    origin = [0, 0, 0]
    [multirobot]
    separation = 0.3         # rho, the physical separation (m)

Landing. PX4's AUTO.LAND and ArduPilot's LAND descend where the vehicle is and avoid
nothing, and a 2-D scenario's obstacles are prisms down to the ground: a vehicle
handed to them beside a moving obstacle is hit during the descent or while it sits
armed on the ground. With ``landing.method = "safe"`` (the default) the commander,
when the mission ends (duration, laps, Ctrl-C/SIGTERM),

1. keeps flying the safe field F (offboard/guided) until every vehicle is *clear*:
   B >= B_in0 (Θ1 = 1) and the obstacle is not coming: B + T·min(∂D^h/∂t, 0) >= B_in0,
   with T = (height above the takeoff point) / descent_speed + horizon, the time until
   it is on the ground (∂D^h/∂t = C^h(p, 0, t), from the tracked obstacle velocities);
   after ``clear_timeout`` it says so and goes on anyway;
2. descends in offboard at ``descent_speed`` with the field's avoidance still on: the
   horizontal velocity is the safe field with the nominal field "stay here"
   (F = (1 − Θ)·Ψ^h, Θ from B and C^h(p, 0, t); in 3-D the nominal is the descent
   itself, so Theorem 1 still holds for it); while not clear it stops descending and
   only avoids (unless the clear wait already timed out);
3. at ``handover_height`` hands over to NAV_LAND (PX4) / mode LAND (ArduPilot), which
   finish the last few centimetres and disarm.

A second Ctrl-C, a vehicle leaving OFFBOARD/GUIDED, or a lost link skip straight to
step 3. ``method = "direct"`` is the plain NAV_LAND / LAND where the vehicle is.
Several vehicles: the clear wait follows the joint field; each vehicle descends on
its own obstacle field (they stay where they are, apart).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from flightvf.curves import Curve
from flightvf.geometry import Obstacle
from flightvf.params import FieldParams
from flightvf.scenario import Scenario, ScenarioError, scenario_from_dict
from flightvf.tomlfile import TomlDocument, TomlError, dataclass_defaults, parse_toml, read_toml
from flightvf.tomlfile import line_index as line_index
from flightvf.tomlfile import lookup_line as _lookup
from flightvf.vehicle_model import MARGIN_MODES, VehicleResponse

# A mission's max_speed is the clamp on every setpoint; above the airframe's own limit it
# clamps nothing (max_speed = 1e9 turned it off). The commander cannot read the vehicle's
# airframe (sim/airframes/*.toml: max_velocity_xy cf2x 3 m/s, generic_quad 5 m/s; a real
# PX4 vehicle's MPC_XY_VEL_MAX defaults to 12 m/s), so the bound is written here, above
# every airframe we fly and below what a small multirotor can do.
MAX_SPEED_LIMIT = 20.0  # m/s


class MissionError(TomlError):
    """A mission file breaks a rule: ``file``, ``line`` (1-based or None), ``field``, ``rule``;
    ``str()`` is ``file:line: field: rule``."""

    def __init__(self, file: str, field_path: str, rule: str, line: int | None = None) -> None:
        super().__init__(file, field_path, rule, line)


# ---------------------------------------------------------------------------
# Connection strings (``--connect`` and ``[[vehicles]] connect``)
# ---------------------------------------------------------------------------

_NET_SCHEMES = ("udpin", "udpout", "udp", "udpbcast", "tcp", "tcpin")
_BIND_SCHEMES = ("udpin", "udp", "tcpin")  # port 0: the kernel picks one
CONNECT_FORMS = (
    "udpin:HOST:PORT, udpout:HOST:PORT, udp:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT "
    "or a serial device (/dev/ttyACM0[,BAUD], COM3[,BAUD])"
)


def connection_error(text: str) -> str | None:
    """Why ``text`` is not a pymavlink connection string we can open, or None if it is."""
    if not isinstance(text, str) or not text.strip():
        return f"expected {CONNECT_FORMS}; got {text!r}"
    if text.startswith("/dev/") or text.upper().startswith("COM"):
        device, _, baud = text.partition(",")
        if baud and not (baud.isdigit() and int(baud) > 0):
            return f"baud rate must be a positive integer, got {baud!r} in {text!r}"
        return None
    scheme, _, rest = text.partition(":")
    host, sep, port = rest.rpartition(":")
    if scheme not in _NET_SCHEMES or not sep or not host:
        return f"expected {CONNECT_FORMS}; got {text!r}"
    lo = 0 if scheme in _BIND_SCHEMES else 1
    if not port.isdigit() or not lo <= int(port) <= 65535:
        return f"port must be an integer in [{lo}, 65535], got {port!r} in {text!r}"
    return None


# ---------------------------------------------------------------------------
# The mission
# ---------------------------------------------------------------------------


@dataclass
class VehicleSpec:
    """One vehicle of the mission."""

    system_id: int = 1
    connect: str | None = None  # None: the command line's --connect
    curve: Curve | None = None
    reverse: bool = False
    phase: float = 0.0  # joint curve: this vehicle sits at c(s + phase)
    any_system: bool = False  # no [[vehicles]] given: fly whichever autopilot answers
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass
class Mission:
    """A validated mission; ``scenario`` has curve, params, obstacles with overrides applied."""

    name: str
    file: str
    scenario: Scenario
    takeoff_altitude: float = 1.0
    duration: float | None = None
    laps: float | None = None
    method: str = "safe"
    reverse: bool = False
    accel_feedforward: bool = True
    time_origin: str = "vehicle"
    max_speed: float = 2.0
    yaw: str = "fixed"
    altitude: float = 1.0
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))
    obstacle_source: str = "mavlink"
    obstacle_system_id: int = 200
    coast_after: float = 0.3
    hold_after: float = 1.0
    tracker: dict = field(default_factory=dict)
    obstacle_use: str = "poses"
    obstacle_max_rate: float = 30.0
    obstacle_feedforward: bool = True
    # arcs (degrees, body frame) the obstacle sensor covers; None: not declared
    obstacle_coverage: tuple[tuple[float, float], ...] | None = None
    static_obstacles: list[Obstacle] = field(default_factory=list)
    state_timeout: float = 0.3
    heartbeat_timeout: float = 15.0
    ready_timeout: float = 20.0
    lost_after: float = 10.0
    geofence: tuple[np.ndarray, np.ndarray] | None = None
    landing_method: str = "safe"
    clear_timeout: float = 20.0
    descent_speed: float = 0.5
    handover_height: float = 0.25
    landing_horizon: float = 2.0
    vehicles: list[VehicleSpec] = field(default_factory=list)
    separation: float | None = None
    # The vehicle's identified response (flightvf.vehicle_model) and the margin mode
    # the outer loop sizes from it; DEFAULT_RESPONSE when the mission gives none.
    response: VehicleResponse | None = None
    margin: str = "approach"

    @property
    def dimension(self) -> int:
        return self.scenario.dimension

    @property
    def curve(self) -> Curve:
        return self.scenario.curve

    @property
    def params(self) -> FieldParams:
        return self.scenario.params


# Every optional key's default is the dataclass field's (written once, above).
_DEFAULTS = dataclass_defaults(Mission)
_VEHICLE_DEFAULTS = dataclass_defaults(VehicleSpec)

_TOP_KEYS = {
    "name",
    "description",
    "scenario",
    "takeoff_altitude",
    "duration",
    "laps",
    "method",
    "reverse",
    "accel_feedforward",
    "time_origin",
    "max_speed",
    "yaw",
    "altitude",
    "origin",
    "curve",
    "params",
    "obstacles",
    "link",
    "geofence",
    "landing",
    "vehicles",
    "multirobot",
    "response",
    "margin",
}
_RESPONSE_KEYS = {"lag", "accel", "speed_max", "radius"}
# A conservative response for a vehicle nobody identified: slower and laggier than
# both shipped airframes (cf2x lag 0.204 s / 3.55 m/s^2; generic_quad 0.236 s / 2.72).
DEFAULT_RESPONSE = VehicleResponse(lag=0.3, accel=2.5, speed_max=5.0, radius=0.0)
# Sources of anonymous range returns (no obstacle id, no pose): the commander tracks
# clouds, and cannot know what the sensor covers unless the mission says.
ANONYMOUS_SOURCES = ("lidar", "depth", "rangefinders")
_OBSTACLE_KEYS = {
    "source",
    "system_id",
    "coast_after",
    "hold_after",
    "tracker",
    "list",
    "use",
    "max_rate",
    "feedforward",
    "coverage",
}
_LINK_KEYS = {"state_timeout", "heartbeat_timeout", "ready_timeout", "lost_after"}
_LANDING_KEYS = {"method", "clear_timeout", "descent_speed", "handover_height", "horizon"}
_VEHICLE_KEYS = {"system_id", "connect", "curve", "reverse", "phase", "origin"}


class _Reader:
    """Typed access to the parsed mission with errors that carry the line."""

    def __init__(self, file: str, index: dict[str, int]) -> None:
        self.file = file
        self.index = index

    def error(self, path: str, rule: str) -> MissionError:
        return MissionError(self.file, path, rule, _lookup(self.index, path))

    def unknown(self, data: dict, allowed: set[str], prefix: str) -> None:
        for key in sorted(set(data) - allowed):
            path = f"{prefix}.{key}" if prefix else key
            raise self.error(path, "unknown key (check the spelling)")

    def number(
        self, data: dict, key: str, prefix: str, default: Any, *, positive: bool = False
    ) -> Any:
        path = f"{prefix}.{key}" if prefix else key
        if key not in data:
            return default
        v = data[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.error(path, f"must be a number, got {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise self.error(path, f"must be finite, got {v}")
        if positive and v <= 0.0:
            raise self.error(path, f"must be > 0, got {v}")
        return v

    def integer(self, data: dict, key: str, prefix: str, default: int, lo: int, hi: int) -> int:
        path = f"{prefix}.{key}" if prefix else key
        if key not in data:
            return default
        v = data[key]
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise self.error(path, f"must be an integer in [{lo}, {hi}], got {v!r}")
        return v

    def string(self, data: dict, key: str, prefix: str, default: Any, choices=None) -> Any:
        path = f"{prefix}.{key}" if prefix else key
        if key not in data:
            return default
        v = data[key]
        if not isinstance(v, str):
            raise self.error(path, f"must be a string, got {v!r}")
        if choices is not None and v not in choices:
            raise self.error(path, f"must be one of {', '.join(choices)}; got {v!r}")
        return v

    def boolean(self, data: dict, key: str, prefix: str, default: bool) -> bool:
        path = f"{prefix}.{key}" if prefix else key
        if key not in data:
            return default
        v = data[key]
        if not isinstance(v, bool):
            raise self.error(path, f"must be true or false, got {v!r}")
        return v

    def vector(self, data: dict, key: str, prefix: str, n: int, default: Any) -> Any:
        path = f"{prefix}.{key}" if prefix else key
        if key not in data:
            return default
        v = data[key]
        ok = isinstance(v, list) and len(v) == n
        ok = ok and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
        if not ok:
            raise self.error(path, f"must be a list of {n} numbers, got {v!r}")
        a = np.array(v, dtype=float)
        if not np.all(np.isfinite(a)):
            raise self.error(path, "must be finite")
        return a

    def table(self, data: dict, key: str, prefix: str) -> dict:
        path = f"{prefix}.{key}" if prefix else key
        v = data.get(key, {})
        if not isinstance(v, dict):
            raise self.error(path, "must be a table")
        return v


def _coverage(rd: _Reader, obst: dict, source: str) -> tuple[tuple[float, float], ...] | None:
    """``[obstacles] coverage``: "all" or [[from, to], ...] degrees (see the format above)."""
    from flightvf.coverage import FULL, covered_degrees

    if "coverage" not in obst:
        return None if source in ANONYMOUS_SOURCES else FULL
    v = obst["coverage"]
    if v == "all":
        return FULL

    def pair(a: Any) -> bool:
        number = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in a)
        return isinstance(a, list) and len(a) == 2 and number

    if not (isinstance(v, list) and v and all(pair(a) for a in v)):
        raise rd.error(
            "obstacles.coverage", f'must be "all" or a list of [from, to] degrees, got {v!r}'
        )
    arcs = tuple((float(a), float(b)) for a, b in v)
    try:
        covered_degrees(arcs)
    except ValueError as exc:
        raise rd.error("obstacles.coverage", str(exc)) from None
    return arcs


def _scenario_text(ref: str, base: Path) -> tuple[str, str]:
    """(text, display name) of a scenario given by builtin name or by path."""
    p = Path(ref)
    if not p.is_absolute():
        p = base / p
    if p.suffix == ".toml" and p.is_file():
        return p.read_text(encoding="utf-8"), str(p)
    res = resources.files("flightvf") / "scenarios" / f"{ref.removesuffix('.toml')}.toml"
    if res.is_file():
        return res.read_text(encoding="utf-8"), f"{ref.removesuffix('.toml')}.toml"
    raise FileNotFoundError(ref)


def _build_curve(curve_table: dict, n: int) -> Curve:
    """A curve from a scenario-format [curve] table (validated by flightvf.scenario)."""
    doc = {"name": "curve", "dimension": n, "duration": 1.0, "start": [0.0] * n}
    doc["curve"] = curve_table
    return scenario_from_dict(doc).curve


def loads_mission(text: str, file: str = "<string>", base: Path | None = None) -> Mission:
    """Parse and validate mission TOML text; scenario paths are relative to ``base``."""
    try:
        doc = parse_toml(text, file)
    except TomlError as exc:
        raise MissionError(file, exc.field, exc.rule, exc.line) from None
    return mission_from_document(doc, base)


def mission_from_document(doc: TomlDocument, base: Path | None = None) -> Mission:
    """Validate a parsed mission file; scenario paths are relative to ``base``."""
    file = doc.file
    data = doc.data
    rd = _Reader(file, doc.lines)
    rd.unknown(data, _TOP_KEYS, "")
    base = base if base is not None else Path(".")

    if "scenario" not in data:
        raise rd.error("scenario", "is required (a builtin scenario name or a path)")
    ref = rd.string(data, "scenario", "", None)
    try:
        sc_text, sc_name = _scenario_text(ref, base)
    except FileNotFoundError:
        raise rd.error("scenario", f"no scenario file or builtin scenario {ref!r}") from None
    except (OSError, UnicodeDecodeError) as exc:
        why = exc.reason if isinstance(exc, UnicodeDecodeError) else exc.strerror
        raise rd.error("scenario", f"cannot read {ref!r}: {why}") from None
    try:
        sc_doc = parse_toml(sc_text, sc_name)
    except TomlError as exc:
        raise rd.error("scenario", f"{sc_name} is not valid TOML: {exc.rule}") from None
    sc_data = sc_doc.data

    # Overrides from the mission: keep which sections came from us, so an error
    # found by the scenario validator points at the right file and line.
    merged = dict(sc_data)
    ours: dict[str, str] = {}  # scenario path prefix -> mission path prefix
    if "curve" in data:
        merged["curve"] = rd.table(data, "curve", "")
        ours["curve"] = "curve"
    if "params" in data:
        params = dict(merged.get("params", {}))
        mp = rd.table(data, "params", "")
        if "lambda" in mp:
            params.pop("lam", None)
        if "lam" in mp:
            params.pop("lambda", None)
        params.update(mp)
        merged["params"] = params
        ours["params"] = "params"
    obst = rd.table(data, "obstacles", "")
    rd.unknown(obst, _OBSTACLE_KEYS, "obstacles")
    if "list" in obst:
        if not isinstance(obst["list"], list):
            raise rd.error("obstacles.list", "must be an array of tables ([[obstacles.list]])")
        merged["obstacles"] = obst["list"]
        ours["obstacles"] = "obstacles.list"
    for key in ("method", "reverse"):
        if key in data:
            merged[key] = data[key]
            ours[key] = key
    try:
        scenario = scenario_from_dict(merged, sc_name)
    except ScenarioError as exc:
        for sc_prefix, m_prefix in ours.items():
            if exc.path == sc_prefix or exc.path.startswith((sc_prefix + ".", sc_prefix + "[")):
                raise rd.error(m_prefix + exc.path[len(sc_prefix) :], exc.rule) from None
        where = f"{sc_name}:{sc_doc.line(exc.path)}" if sc_doc.line(exc.path) else sc_name
        raise rd.error("scenario", f"in {where}: {exc.path}: {exc.rule}") from None

    n = scenario.dimension
    D = _DEFAULTS
    m = Mission(name=rd.string(data, "name", "", scenario.name), file=file, scenario=scenario)
    m.method = scenario.method
    m.reverse = scenario.reverse
    m.takeoff_altitude = rd.number(
        data, "takeoff_altitude", "", D["takeoff_altitude"], positive=True
    )
    m.duration = rd.number(data, "duration", "", None, positive=True)
    m.laps = rd.number(data, "laps", "", None, positive=True)
    if m.duration is None and m.laps is None:
        m.duration = scenario.duration
    m.accel_feedforward = rd.boolean(data, "accel_feedforward", "", D["accel_feedforward"])
    m.time_origin = rd.string(data, "time_origin", "", D["time_origin"], ("vehicle", "mission"))
    # Default: twice the field's speed (the scenario's v_r), not a constant.
    m.max_speed = rd.number(data, "max_speed", "", 2.0 * scenario.params.v_r, positive=True)
    if m.max_speed > MAX_SPEED_LIMIT:
        raise rd.error(
            "max_speed",
            f"must be <= {MAX_SPEED_LIMIT:g} m/s (the bound above every airframe's speed "
            f"limit; the clamp on every setpoint), got {m.max_speed:g}",
        )
    m.yaw = rd.string(data, "yaw", "", D["yaw"], ("fixed", "velocity"))
    m.altitude = rd.number(data, "altitude", "", scenario.altitude, positive=True)
    m.origin = rd.vector(data, "origin", "", 3, D["origin"])

    m.obstacle_source = rd.string(
        obst,
        "source",
        "obstacles",
        D["obstacle_source"],
        ("mavlink", "static", "none", *ANONYMOUS_SOURCES),
    )
    m.obstacle_system_id = rd.integer(
        obst, "system_id", "obstacles", D["obstacle_system_id"], 1, 255
    )
    m.coast_after = rd.number(obst, "coast_after", "obstacles", D["coast_after"], positive=True)
    m.hold_after = rd.number(obst, "hold_after", "obstacles", D["hold_after"], positive=True)
    if m.hold_after <= m.coast_after:
        raise rd.error(
            "obstacles.hold_after",
            f"must be > obstacles.coast_after ({m.coast_after}), got {m.hold_after}",
        )
    m.tracker = rd.table(obst, "tracker", "obstacles")
    m.obstacle_use = rd.string(
        obst, "use", "obstacles", D["obstacle_use"], ("poses", "points", "both")
    )
    m.obstacle_max_rate = rd.number(
        obst, "max_rate", "obstacles", D["obstacle_max_rate"], positive=True
    )
    m.obstacle_feedforward = rd.boolean(obst, "feedforward", "obstacles", D["obstacle_feedforward"])
    m.obstacle_coverage = _coverage(rd, obst, m.obstacle_source)
    m.static_obstacles = list(scenario.obstacles)

    link = rd.table(data, "link", "")
    rd.unknown(link, _LINK_KEYS, "link")
    m.state_timeout = rd.number(link, "state_timeout", "link", D["state_timeout"], positive=True)
    m.heartbeat_timeout = rd.number(
        link, "heartbeat_timeout", "link", D["heartbeat_timeout"], positive=True
    )
    m.ready_timeout = rd.number(link, "ready_timeout", "link", D["ready_timeout"], positive=True)
    m.lost_after = rd.number(link, "lost_after", "link", D["lost_after"], positive=True)

    land = rd.table(data, "landing", "")
    rd.unknown(land, _LANDING_KEYS, "landing")
    m.landing_method = rd.string(land, "method", "landing", D["landing_method"], ("safe", "direct"))
    m.clear_timeout = rd.number(land, "clear_timeout", "landing", D["clear_timeout"])
    if m.clear_timeout < 0:
        raise rd.error("landing.clear_timeout", f"must be >= 0, got {m.clear_timeout}")
    m.descent_speed = rd.number(land, "descent_speed", "landing", D["descent_speed"], positive=True)
    m.handover_height = rd.number(
        land, "handover_height", "landing", D["handover_height"], positive=True
    )
    m.landing_horizon = rd.number(land, "horizon", "landing", D["landing_horizon"])
    if m.landing_horizon < 0:
        raise rd.error("landing.horizon", f"must be >= 0, got {m.landing_horizon}")

    m.margin = rd.string(data, "margin", "", D["margin"], MARGIN_MODES)
    resp = rd.table(data, "response", "")
    rd.unknown(resp, _RESPONSE_KEYS, "response")
    if resp:
        for key in ("lag", "accel", "speed_max"):
            if key not in resp:
                raise rd.error(f"response.{key}", "is required (python -m sim.identify prints it)")
        m.response = VehicleResponse(
            lag=rd.number(resp, "lag", "response", None),
            accel=rd.number(resp, "accel", "response", None, positive=True),
            speed_max=rd.number(resp, "speed_max", "response", None, positive=True),
            radius=rd.number(resp, "radius", "response", 0.0),
        )
        if m.response.lag < 0 or m.response.radius < 0:
            raise rd.error("response", "lag and radius must be >= 0")

    if "geofence" in data:
        gf = rd.table(data, "geofence", "")
        rd.unknown(gf, {"min", "max"}, "geofence")
        for key in ("min", "max"):
            if key not in gf:
                raise rd.error(f"geofence.{key}", "is required")
        lo = rd.vector(gf, "min", "geofence", 3, None)
        hi = rd.vector(gf, "max", "geofence", 3, None)
        if np.any(hi <= lo):
            raise rd.error("geofence.max", "must be > geofence.min in every axis")
        if m.takeoff_altitude > hi[2]:
            raise rd.error("takeoff_altitude", f"is above geofence.max z = {hi[2]}")
        m.geofence = (lo, hi)

    raw_vehicles = data.get("vehicles", [])
    if isinstance(raw_vehicles, dict):
        raw_vehicles = [raw_vehicles]
    if not isinstance(raw_vehicles, list):
        raise rd.error("vehicles", "must be an array of tables ([[vehicles]])")
    seen: set[int] = set()
    for i, v in enumerate(raw_vehicles):
        pre = f"vehicles[{i}]"
        if not isinstance(v, dict):
            raise rd.error(pre, "must be a table")
        rd.unknown(v, _VEHICLE_KEYS, pre)
        spec = VehicleSpec(
            system_id=rd.integer(v, "system_id", pre, i + 1, 1, 254),
            connect=rd.string(v, "connect", pre, None),
            reverse=rd.boolean(v, "reverse", pre, m.reverse),
            phase=rd.number(v, "phase", pre, _VEHICLE_DEFAULTS["phase"]),
            origin=rd.vector(v, "origin", pre, 3, m.origin.copy()),
        )
        if spec.connect is not None and (why := connection_error(spec.connect)):
            raise rd.error(f"{pre}.connect", why)
        if spec.system_id in seen:
            raise rd.error(f"{pre}.system_id", f"duplicate system id {spec.system_id}")
        seen.add(spec.system_id)
        if "curve" in v:
            try:
                spec.curve = _build_curve(rd.table(v, "curve", pre), n)
            except ScenarioError as exc:
                raise rd.error(f"{pre}.{exc.path}", exc.rule) from None
        m.vehicles.append(spec)
    if not m.vehicles:
        m.vehicles.append(
            VehicleSpec(system_id=1, reverse=m.reverse, origin=m.origin.copy(), any_system=True)
        )
    mr = rd.table(data, "multirobot", "")
    rd.unknown(mr, {"separation"}, "multirobot")
    m.separation = rd.number(mr, "separation", "multirobot", None, positive=True)
    if len(m.vehicles) > 1 and m.separation is None:
        m.separation = 2.0 * scenario.params.lam
    return m


def load_mission(path: str | Path) -> Mission:
    """Load and validate a mission file."""
    path = Path(path)
    try:
        doc = read_toml(path)
    except TomlError as exc:
        raise MissionError(str(path), exc.field, exc.rule, exc.line) from None
    return mission_from_document(doc, path.parent)


def builtin_mission_path(name: str) -> Path:
    """Path of a mission shipped in ``bridge/missions``."""
    return Path(str(resources.files("bridge") / "missions" / f"{name.removesuffix('.toml')}.toml"))
