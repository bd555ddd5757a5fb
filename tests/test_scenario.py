"""Scenario files: the shipped ones load with the paper's data; bad files name the field."""

import math

import numpy as np
import pytest

from flightvf.geometry import Box, Polygon
from flightvf.scenario import ScenarioError, builtin, builtin_names, load_scenario, loads_scenario

GOOD = """
name = "t"
dimension = 3
duration = 5.0
start = [0.0, 0.0, 0.0]

[curve]
kind = "circle"
radius = 1.5
center = [0.0, 0.0, 1.0]

[params]
k_B = 40.0
M = [[0, -1, 0], [1, 0, 0], [0, 0, 0]]

[[obstacles]]
id = "cube"
shape = "box"
size = [0.4, 0.4, 0.4]
[obstacles.motion]
offset = [1.0, 0.0, 1.0]
omega = [0.0, 0.0, 0.25]
amplitude = [0.0, 0.0, 0.5]

[sim]
anything = "goes"
"""


def test_builtins_load():
    names = builtin_names()
    for name in ("paper-2d-static", "paper-2d-dynamic", "paper-3d-dynamic", "crossing-fast"):
        assert name in names
        sc = builtin(name)
        assert sc.name == name
        assert sc.curve.n == sc.dimension == len(sc.start)
        pts, vel = sc.sample_obstacles(0.0)
        assert pts.shape == vel.shape and pts.shape[1] == sc.dimension and len(pts) > 0


def test_paper_2d_dynamic_matches_the_paper():
    sc = builtin("paper-2d-dynamic")
    assert np.allclose(sc.start, [2.2, -0.3])
    assert sc.params.k_B == 40.0 and sc.params.lam == 0.1 and sc.params.h == 0.2
    (sq,) = sc.obstacles
    assert isinstance(sq.shape, Box) and sq.shape.size == (0.8, 0.8)
    for t in (0.0, 3.3, 17.0):
        assert np.allclose(sq.motion.center(t), [math.cos(-t / 5), math.sin(-t / 5)])
        assert math.isclose(sq.motion.yaw(t), t)


def test_paper_3d_dynamic_matches_the_paper():
    sc = builtin("paper-3d-dynamic")
    assert np.allclose(sc.start, [-2.2, -0.3, -0.1])
    assert np.allclose(sc.params.skew(3), [[0, -1, 0], [1, 0, 0], [0, 0, 0]])
    (cube,) = sc.obstacles
    assert cube.shape.size == (0.4, 0.4, 0.4)
    for t in (0.0, 5.0, 11.0):
        assert np.allclose(cube.motion.center(t), [1.0, 0.0, 1.0 + 0.5 * math.sin(t / 4)])
    s = np.array([0.3, 2.0])
    c = sc.curve.value(s, 1.7)
    assert np.allclose(c[:, 2], 0.5 * np.cos(2 * s) * np.cos(1.7 / 2) + 1.0)


def test_paper_2d_static_has_two_disjoint_obstacles_one_non_convex_on_the_path():
    sc = builtin("paper-2d-static")
    assert len(sc.obstacles) == 2
    assert any(isinstance(o.shape, Polygon) for o in sc.obstacles)
    a, b = sc.obstacles
    pa, _ = a.sample(0.0)
    assert np.min(b.true_distance(pa, 0.0)) > 0.5
    s, c = sc.curve.sample(720)
    on_path = sc.true_distance(c, 0.0)
    assert np.sum(on_path < 0.0) > 0  # the curve runs through both obstacles
    for o in sc.obstacles:
        assert np.any(o.true_distance(c, 0.0) < 0.0)


def test_good_text_and_passthrough(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(GOOD)
    sc = load_scenario(f)
    assert sc.sim == {"anything": "goes"} and sc.sensing == {}
    assert sc.params.k_B == 40.0 and sc.params.v_r == 1.0
    assert sc.true_distance(np.array([1.0, 0.0, 2.0]), 0.0) == pytest.approx(0.8)


def _err(text: str) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        loads_scenario(text, "bad.toml")
    return info.value


@pytest.mark.parametrize(
    "old, new, path, rule",
    [
        (
            "omega = [0.0, 0.0, 0.25]",
            "omega = [0.0, 0.25]",
            "obstacles[0].motion.omega",
            "3 entries",
        ),
        (
            "omega = [0.0, 0.0, 0.25]",
            "omgea = [0.0, 0.0, 0.25]",
            "obstacles[0].motion.omgea",
            "unknown",
        ),
        ('shape = "box"', 'shape = "blob"', "obstacles[0].shape", "one of"),
        ("size = [0.4, 0.4, 0.4]", "size = [0.4, -0.4, 0.4]", "obstacles[0].size", "> 0"),
        ("size = [0.4, 0.4, 0.4]", 'size = "big"', "obstacles[0].size", "list"),
        ("dimension = 3", "dimension = 4", "dimension", "2 or 3"),
        ("duration = 5.0", "duration = -1.0", "duration", "> 0"),
        ("start = [0.0, 0.0, 0.0]", "start = [0.0, 0.0]", "start", "3 entries"),
        ("k_B = 40.0", "k_B = 0.0", "params.k_B", "> 0"),
        ("k_B = 40.0", "B_in0 = 0.01", "params.B_in0", "B_in"),
        (
            "M = [[0, -1, 0], [1, 0, 0], [0, 0, 0]]",
            "M = [[0, 1, 0], [1, 0, 0], [0, 0, 0]]",
            "params.M",
            "skew",
        ),
        ("k_B = 40.0", "kB = 4.0", "params.kB", "unknown"),
        ('kind = "circle"', 'kind = "paper-2d-dynamic"', "curve.kind", "2-D curve"),
        ("radius = 1.5", "radius = 0", "curve.radius", "> 0"),
        ('id = "cube"', 'id = "cube"\nspacing = 0.0001', "obstacles[0].spacing", "too fine"),
        ('name = "t"', 'name = "t"\ncolour = "red"', "colour", "unknown"),
    ],
)
def test_errors_name_the_field(old, new, path, rule):
    assert old in GOOD
    e = _err(GOOD.replace(old, new, 1))
    assert e.path == path, str(e)
    assert rule in e.rule, str(e)
    # file:line: field: rule (the line where the field, or its table, is written)
    assert e.line is not None, str(e)
    assert str(e).startswith(f"bad.toml:{e.line}: " + path)
    written = (GOOD.replace(old, new, 1)).splitlines()[e.line - 1]
    assert path.rsplit(".", 1)[-1].split("[")[0] in written or "[" in written, (written, str(e))


def test_missing_and_malformed():
    e = _err(GOOD.replace('name = "t"\n', ""))
    assert e.path == "name" and "required" in e.rule
    e = _err(GOOD.replace("[curve]", "[curve\n"))
    assert "TOML" in e.rule
    e = _err(GOOD + '\n[[obstacles]]\nid = "cube"\nshape = "sphere"\nradius = 0.1\n')
    assert e.path == "obstacles[1].id" and "duplicate" in e.rule
    polygon_3d = GOOD.replace('shape = "box"\nsize = [0.4, 0.4, 0.4]', 'shape = "polygon"')
    e = _err(polygon_3d)
    assert e.path == "obstacles[0].shape" and "2-D" in e.rule
    with pytest.raises(ScenarioError, match="no builtin"):
        builtin("no-such-scenario")
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario("/nonexistent/x.toml")


def test_lambda_alias_vehicles_and_2d_shapes():
    text = (
        GOOD.replace("k_B = 40.0", "k_B = 40.0\nlambda = 0.2")
        + '\n[[vehicles]]\nairframe = "cf2x"\n'
    )
    sc = loads_scenario(text)
    assert sc.params.lam == 0.2 and sc.vehicles == [{"airframe": "cf2x"}]
    e = _err(GOOD.replace("k_B = 40.0", "lam = 0.1\nlambda = 0.2"))
    assert e.path == "params.lambda" and "not both" in e.rule
    flat = """
name = "flat"
dimension = 2
duration = 1.0
start = [0.0, 0.0]
[curve]
kind = "spline"
waypoints = [[1, 0], [0, 1], [-1, 0], [0, -1]]
[[obstacles]]
shape = "cylinder"
radius = 0.2
[[obstacles]]
shape = "wall"
point = [0.0, -2.0]
normal = [0.0, 1.0]
"""
    sc = loads_scenario(flat)
    assert [o.id for o in sc.obstacles] == ["obstacle0", "obstacle1"]
    assert sc.true_distance(np.array([0.0, 0.5]), 0.0) == pytest.approx(0.3)
    assert sc.true_distance(np.array([0.0, -1.5]), 0.0) == pytest.approx(0.5)
    assert sc.params.skew(2).shape == (2, 2)  # default M for even n


def test_errors_give_the_line_of_the_field():
    text = GOOD.replace("omega = [0.0, 0.0, 0.25]", "omega = [0.0, 0.25]")
    e = _err(text)
    assert e.line == text.splitlines().index("omega = [0.0, 0.25]") + 1
    assert str(e) == f"bad.toml:{e.line}: obstacles[0].motion.omega: must have 3 entries, got 2"
    e = _err(GOOD.replace('name = "t"\n', ""))  # a missing key: no line of its own
    assert str(e).startswith("bad.toml: name: is required")
    e = _err(GOOD.replace("[curve]", "[curve\n"))
    assert e.line is not None and str(e).startswith(f"bad.toml:{e.line}: not valid")


def test_file_errors_say_why(tmp_path):
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario(tmp_path / "missing.toml")
    with pytest.raises(ScenarioError, match="directory"):
        load_scenario(tmp_path)
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ScenarioError, match="UTF-8"):
        load_scenario(tmp_path / "bin.toml")


def test_defaults_are_the_dataclass_fields():
    import dataclasses

    from flightvf.geometry import Obstacle
    from flightvf.scenario import Scenario

    sc = loads_scenario(GOOD)
    fields = {f.name: f.default for f in dataclasses.fields(Scenario)}
    assert (sc.altitude, sc.method, sc.reverse, sc.description) == (
        fields["altitude"], fields["method"], fields["reverse"], fields["description"],
    )  # fmt: skip
    spacing = {f.name: f.default for f in dataclasses.fields(Obstacle)}["spacing"]
    assert sc.obstacles[0].spacing == spacing
