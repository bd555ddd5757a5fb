"""Scenario files: curve, obstacles (geometry + motion), field parameters, start.

One TOML format is read by the kinematic runner, the simulator and the
commander (docs/ARCHITECTURE.md §3). Every rule is checked here, in one place;
a bad file raises :class:`ScenarioError` naming the file, the line, the dotted
field path (``obstacles[0].motion.omega``) and the rule it breaks
(``file:line: field: rule``; the lines come from :mod:`flightvf.tomlfile`).

Top level::

    name, dimension (2|3), duration (> 0), start (n numbers)
    altitude (> 0, default 1.0; the flight height of a 2-D scenario in the simulator)
    method ("safe"|"baseline", default "safe"), reverse (bool, default false)
    description (text, optional)
    [curve]        kind + kind-specific keys (see _CURVES)
    [params]       FieldParams fields: v_r k_G lam (alias lambda) B_in B_in0 k_B h M
    [[obstacles]]  id, shape (box|sphere|cylinder|polygon|wall), shape keys,
                   spacing (surface sampling, m), [obstacles.motion]
    [sim], [sensing], [vehicles] / [[vehicles]]  passed through unchecked as dicts,
                   for the simulator and the commander.

Any other key is an error (a typo must not be silently ignored).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from flightvf import curves as _curves
from flightvf.geometry import Box, Cylinder, Motion, Obstacle, Polygon, Sphere, Wall
from flightvf.geometry import sample_obstacles as _sample
from flightvf.geometry import true_distance as _true_distance
from flightvf.params import FieldParams, ParameterError
from flightvf.tomlfile import TomlError, dataclass_defaults, parse_toml, read_toml

__all__ = [
    "Scenario",
    "ScenarioError",
    "load_scenario",
    "loads_scenario",
    "scenario_from_dict",
    "scenario_from_document",
    "builtin",
    "builtin_names",
]

METHOD_NAMES = ("safe", "baseline")
MAX_POINTS_PER_OBSTACLE = 200_000


class ScenarioError(TomlError):
    """A scenario file breaks a rule: ``.file``, ``.line``, ``.path`` (dotted), ``.rule``;
    ``str()`` is ``file:line: path: rule``."""

    def __init__(self, path: str, rule: str, file: str | None = None, line: int | None = None):
        super().__init__(file, path, rule, line)


@dataclass
class Scenario:
    """A loaded, validated scenario. ``obstacles`` are :class:`geometry.Obstacle`."""

    name: str
    dimension: int
    duration: float
    start: np.ndarray
    curve: _curves.Curve
    params: FieldParams
    obstacles: list[Obstacle] = field(default_factory=list)
    altitude: float = 1.0
    method: str = "safe"
    reverse: bool = False
    description: str = ""
    curve_spec: dict = field(default_factory=dict)
    sim: dict = field(default_factory=dict)
    sensing: dict = field(default_factory=dict)
    vehicles: Any = None
    source: str | None = None

    def sample_obstacles(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """All obstacle surface samples (points, velocities) at time t."""
        if not self.obstacles:
            return np.zeros((0, self.dimension)), np.zeros((0, self.dimension))
        return _sample(self.obstacles, t)

    def true_distance(self, p: np.ndarray, t: float):
        """Minimum signed distance from p to the true obstacle geometry at t."""
        return _true_distance(self.obstacles, p, t)


# The optional top-level keys take their defaults from the dataclass (written once).
_DEFAULTS = dataclass_defaults(Scenario)
_OBSTACLE_DEFAULTS = dataclass_defaults(Obstacle)
_MOTION_DEFAULTS = dataclass_defaults(Motion)

# ---------------------------------------------------------------------------
# Validation helpers
# ---------------------------------------------------------------------------

_MISSING = object()


class _Table:
    """A TOML table being read: tracks which keys were used, raises with the path."""

    def __init__(self, data: Any, path: str, file: str | None):
        self.file = file
        self.path = path
        if not isinstance(data, dict):
            raise self.error("", "must be a table")
        self.data = data
        self.used: set[str] = set()

    def sub(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def error(self, key: str, rule: str) -> ScenarioError:
        return ScenarioError(self.sub(key) if key else self.path, rule, self.file)

    def raw(self, key: str, default: Any = _MISSING) -> Any:
        self.used.add(key)
        if key not in self.data:
            if default is _MISSING:
                raise self.error(key, "is required")
            return default
        return self.data[key]

    def number(self, key: str, default: Any = _MISSING, *, positive=False, min_=None) -> float:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.error(key, f"must be a number, got {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise self.error(key, f"must be finite, got {v}")
        if positive and v <= 0.0:
            raise self.error(key, f"must be > 0, got {v}")
        if min_ is not None and v < min_:
            raise self.error(key, f"must be >= {min_}, got {v}")
        return v

    def string(self, key: str, default: Any = _MISSING, choices=None) -> str:
        v = self.raw(key, default)
        if not isinstance(v, str):
            raise self.error(key, f"must be a string, got {v!r}")
        if choices is not None and v not in choices:
            raise self.error(key, f"must be one of {', '.join(choices)}; got {v!r}")
        return v

    def boolean(self, key: str, default: Any = _MISSING) -> bool:
        v = self.raw(key, default)
        if not isinstance(v, bool):
            raise self.error(key, f"must be true or false, got {v!r}")
        return v

    def vector(self, key: str, n: int | None, default: Any = _MISSING) -> np.ndarray:
        v = self.raw(key, default)
        return _numbers(v, self.sub(key), self.file, shape=(n,))

    def matrix(self, key: str, shape: tuple, default: Any = _MISSING) -> np.ndarray:
        v = self.raw(key, default)
        return _numbers(v, self.sub(key), self.file, shape=shape)

    def table(self, key: str, default: Any = _MISSING) -> _Table:
        v = self.raw(key, default)
        return _Table(v, self.sub(key), self.file)

    def finish(self, allowed_extra: tuple = ()) -> None:
        unknown = sorted(set(self.data) - self.used - set(allowed_extra))
        if unknown:
            raise self.error(unknown[0], "unknown key (check the spelling)")


def _numbers(v: Any, path: str, file: str | None, shape: tuple) -> np.ndarray:
    """A nested list of numbers of the given shape (None = any length)."""

    def bad(rule):
        return ScenarioError(path, rule, file)

    def walk(x, depth):
        if depth == len(shape):
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise bad(f"must contain numbers only, got {x!r}")
            return float(x)
        if not isinstance(x, list):
            raise bad(f"must be a list (expected shape {_shape_text(shape)}), got {x!r}")
        if shape[depth] is not None and len(x) != shape[depth]:
            raise bad(f"must have {shape[depth]} entries, got {len(x)}")
        return [walk(y, depth + 1) for y in x]

    a = np.array(walk(v, 0), dtype=float)
    if len(shape) > 1 and a.ndim != len(shape):
        raise bad(f"rows must all have the same length (shape {_shape_text(shape)})")
    if not np.all(np.isfinite(a)):
        raise bad("must be finite")
    return a


def _shape_text(shape: tuple) -> str:
    return "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"


# ---------------------------------------------------------------------------
# Sections
# ---------------------------------------------------------------------------


def _curve(tab: _Table, n: int) -> tuple[_curves.Curve, dict]:
    kind = tab.string("kind")
    spec = dict(tab.data)
    if kind == "circle":
        curve = _curves.Circle(
            tab.number("radius", 1.0, positive=True),
            tab.vector("center", n, [0.0] * n),
            _basis(tab, n),
        )
    elif kind in ("ellipse", "figure-eight"):
        cls = _curves.Ellipse if kind == "ellipse" else _curves.FigureEight
        curve = cls(
            tab.number("a", 1.0, positive=True),
            tab.number("b", 1.0, positive=True),
            tab.vector("center", n, [0.0] * n),
            _basis(tab, n),
        )
    elif kind == "spline":
        W = tab.matrix("waypoints", (None, n))
        if len(W) < 3:
            raise tab.error("waypoints", "needs at least 3 waypoints")
        try:
            curve = _curves.PeriodicSpline(W)
        except ValueError as e:
            raise tab.error("waypoints", str(e)) from None
    elif kind in _PAPER_CURVES:
        factory, dim = _PAPER_CURVES[kind]
        if dim != n:
            raise tab.error("kind", f"{kind!r} is a {dim}-D curve; the scenario has dimension {n}")
        curve = factory()
    else:
        kinds = ", ".join(["circle", "ellipse", "figure-eight", "spline", *_PAPER_CURVES])
        raise tab.error("kind", f"must be one of {kinds}; got {kind!r}")
    tab.finish()
    if curve.n != n:
        raise tab.error("", f"curve has dimension {curve.n}, scenario has {n}")
    return curve, spec


_PAPER_CURVES = {
    "paper-2d-static": (_curves.paper_2d_static_curve, 2),
    "paper-2d-dynamic": (_curves.paper_2d_dynamic_curve, 2),
    "paper-3d-dynamic": (_curves.paper_3d_dynamic_curve, 3),
}


def _basis(tab: _Table, n: int):
    if "basis" not in tab.data:
        tab.used.add("basis")
        return None
    B = tab.matrix("basis", (2, n))
    if np.linalg.matrix_rank(B) < 2:
        raise tab.error("basis", "the two vectors must be linearly independent")
    return B


_PARAM_KEYS = ("v_r", "k_G", "lam", "B_in", "B_in0", "k_B", "h")


def _params(tab: _Table, n: int) -> FieldParams:
    kw: dict[str, Any] = {}
    if "lam" in tab.data and "lambda" in tab.data:
        raise tab.error("lambda", "give either lam or lambda, not both")
    for key in _PARAM_KEYS:
        src = "lambda" if key == "lam" and "lambda" in tab.data else key
        if src in tab.data:
            kw[key] = tab.number(src)
    if "M" in tab.data:
        kw["M"] = tab.matrix("M", (n, n))
    tab.finish()
    try:
        params = FieldParams(**kw)
        params.skew(n)
    except ParameterError as e:
        name = "lambda" if e.name == "lam" and "lambda" in tab.data else e.name
        raise tab.error(name, e.rule) from None
    return params


_MOTION_VECTORS = ("offset", "velocity", "amplitude", "omega", "phase")


def _motion(tab: _Table, n: int) -> Motion:
    kw = {k: tab.vector(k, n, [0.0] * n) for k in _MOTION_VECTORS}
    kw["yaw0"] = tab.number("yaw0", _MOTION_DEFAULTS["yaw0"])
    kw["yaw_rate"] = tab.number("yaw_rate", _MOTION_DEFAULTS["yaw_rate"])
    tab.finish()
    return Motion(**kw, dim=n)


_SHAPES = ("box", "sphere", "cylinder", "polygon", "wall")


def _shape(tab: _Table, kind: str, n: int):
    if kind == "box":
        size = tab.vector("size", n)
        if np.any(size <= 0.0):
            raise tab.error("size", "side lengths must be > 0")
        return Box(tuple(size))
    if kind == "sphere":
        return Sphere(tab.number("radius", positive=True), dim=n)
    if kind == "cylinder":
        r = tab.number("radius", positive=True)
        height = tab.number("height", 1.0 if n == 2 else _MISSING, positive=True)
        return Cylinder(r, height, dim=n)
    if kind == "polygon":
        if n != 2:
            raise tab.error("shape", "polygon is 2-D only (use box, sphere or cylinder in 3-D)")
        V = tab.matrix("vertices", (None, 2))
        try:
            return Polygon(V)
        except ValueError as e:
            raise tab.error("vertices", str(e).removeprefix("vertices: ")) from None
    # wall
    normal = tab.vector("normal", n)
    if not np.any(normal):
        raise tab.error("normal", "must be non-zero")
    return Wall(
        tuple(tab.vector("point", n)), tuple(normal), tab.number("extent", 6.0, positive=True)
    )


def _estimate_points(shape, spacing: float) -> float:
    """A cheap upper estimate of the number of surface samples (guards huge spacings)."""
    if isinstance(shape, Box):
        m = [math.ceil(s / spacing) + 1 for s in shape.size]
        return float(np.prod(m))
    if isinstance(shape, Wall):
        return (shape.extent / spacing + 1) ** (shape.n - 1)
    if isinstance(shape, Polygon):
        e = np.roll(shape.vertices, -1, axis=0) - shape.vertices
        return float(np.sum(np.linalg.norm(e, axis=1)) / spacing + len(e))
    r = shape.radius
    extra = getattr(shape, "height", 0.0) if shape.n == 3 else 0.0
    return (
        (2 * math.pi * r / spacing + 8) * ((r + extra) / spacing + 2) * (2 if shape.n == 3 else 1)
    )


def _obstacle(tab: _Table, n: int, index: int) -> Obstacle:
    oid = tab.string("id", f"obstacle{index}")
    kind = tab.string("shape", choices=_SHAPES)
    spacing = tab.number("spacing", _OBSTACLE_DEFAULTS["spacing"], positive=True)
    tab.string("description", "")
    shape = _shape(tab, kind, n)
    if _estimate_points(shape, spacing) > MAX_POINTS_PER_OBSTACLE:
        raise tab.error("spacing", f"too fine: more than {MAX_POINTS_PER_OBSTACLE} surface points")
    motion = _motion(tab.table("motion", {}), n)
    tab.finish()
    return Obstacle(oid, shape, motion, spacing)


# ---------------------------------------------------------------------------
# Entry points
# ---------------------------------------------------------------------------


def scenario_from_dict(data: dict, file: str | None = None) -> Scenario:
    """Validate a parsed TOML document and build the :class:`Scenario`."""
    top = _Table(data, "", file)
    name = top.string("name")
    n = top.raw("dimension")
    if isinstance(n, bool) or n not in (2, 3):
        raise top.error("dimension", f"must be 2 or 3, got {n!r}")
    duration = top.number("duration", positive=True)
    altitude = top.number("altitude", _DEFAULTS["altitude"], positive=True)
    start = top.vector("start", n)
    method = top.string("method", _DEFAULTS["method"], choices=METHOD_NAMES)
    reverse = top.boolean("reverse", _DEFAULTS["reverse"])
    description = top.string("description", _DEFAULTS["description"])
    curve, spec = _curve(top.table("curve"), n)
    params = _params(top.table("params", {}), n)
    raw_obs = top.raw("obstacles", [])
    if not isinstance(raw_obs, list):
        raise top.error("obstacles", "must be an array of tables ([[obstacles]])")
    obstacles = [_obstacle(_Table(o, f"obstacles[{i}]", file), n, i) for i, o in enumerate(raw_obs)]
    seen: set[str] = set()
    for i, o in enumerate(obstacles):
        if o.id in seen:
            raise ScenarioError(f"obstacles[{i}].id", f"duplicate id {o.id!r}", file)
        seen.add(o.id)
    passthrough = {}
    for key in ("sim", "sensing"):
        passthrough[key] = top.raw(key, {})
        if not isinstance(passthrough[key], dict):
            raise top.error(key, "must be a table")
    vehicles = top.raw("vehicles", None)
    if vehicles is not None and not isinstance(vehicles, (dict, list)):
        raise top.error("vehicles", "must be a table or an array of tables")
    top.finish()
    return Scenario(
        name=name,
        dimension=n,
        duration=duration,
        start=start,
        curve=curve,
        params=params,
        obstacles=obstacles,
        altitude=altitude,
        method=method,
        reverse=reverse,
        description=description,
        curve_spec=spec,
        sim=passthrough["sim"],
        sensing=passthrough["sensing"],
        vehicles=vehicles,
        source=file,
    )


def scenario_from_document(doc) -> Scenario:
    """Validate a :class:`flightvf.tomlfile.TomlDocument`; errors carry its file and line."""
    try:
        return scenario_from_dict(doc.data, doc.file)
    except ScenarioError as e:
        if e.line is not None:
            raise
        raise ScenarioError(e.path, e.rule, doc.file, doc.line(e.path)) from None


def loads_scenario(text: str, file: str = "<string>") -> Scenario:
    """Parse and validate scenario TOML text."""
    try:
        doc = parse_toml(text, file)
    except TomlError as e:
        raise ScenarioError(e.field, e.rule, e.file, e.line) from None
    return scenario_from_document(doc)


def load_scenario(path: str | Path) -> Scenario:
    """Load and validate a scenario file."""
    try:
        doc = read_toml(path)
    except TomlError as e:
        raise ScenarioError(e.field, e.rule, e.file, e.line) from None
    return scenario_from_document(doc)


def _scenario_dir():
    return resources.files("flightvf") / "scenarios"


def builtin_names() -> list[str]:
    """Names of the scenarios shipped in ``flightvf/scenarios``."""
    return sorted(p.name[:-5] for p in _scenario_dir().iterdir() if p.name.endswith(".toml"))


def builtin(name: str) -> Scenario:
    """Load a shipped scenario by name (``paper-3d-dynamic``) or file name."""
    stem = name.removesuffix(".toml")
    res = _scenario_dir() / f"{stem}.toml"
    if not res.is_file():
        raise ScenarioError("", f"no builtin scenario {stem!r}; have {', '.join(builtin_names())}")
    return loads_scenario(res.read_text(encoding="utf-8"), f"{stem}.toml")
