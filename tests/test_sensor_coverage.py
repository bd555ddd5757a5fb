"""The obstacle sensor's coverage in the vehicle envelope (flightvf.coverage, bridge.envelope).

Over MAVLink one forward depth camera touched the obstacle in three of four scenarios
while the commander said nothing: obstacles from the side were never seen. A mission
now declares what its sensor covers, and a blind gap in which the thinnest obstacle
hides nearer than the field's reach puts the mission outside the envelope, said by
``check`` and by the commander before it flies.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from bridge.envelope import envelope_lines, mission_envelope
from bridge.mission import MissionError, loads_mission
from flightvf.coverage import (
    FULL,
    blind_gaps,
    covered_degrees,
    hiding_distance,
    min_half_width,
)

RESPONSE = "[response]\nlag = 0.204\naccel = 3.55\nspeed_max = 3.0\nradius = 0.06\n"
RING = [[y - 36.5, y + 36.5] for y in (0.0, 90.0, 180.0, 270.0)]  # 73° cameras


def _mission(scenario: str, obstacles: str) -> str:
    return f'scenario = "{scenario}"\n{RESPONSE}[obstacles]\n{obstacles}\n'


def test_gaps_between_arcs_wrap_around_the_nose_and_merge_overlaps():
    assert blind_gaps(FULL) == []
    assert covered_degrees(FULL) == 360.0
    assert blind_gaps([[-43.5, 43.5]]) == [(43.5, 273.0)]
    assert covered_degrees([[-10, 10], [5, 20], [350, 370]]) == pytest.approx(30.0)
    gaps = blind_gaps(RING)
    assert len(gaps) == 4 and all(w == pytest.approx(17.0) for _, w in gaps)
    assert sorted(round(s, 6) for s, _ in gaps) == [36.5, 126.5, 216.5, 306.5]
    with pytest.raises(ValueError, match="from < to"):
        covered_degrees([[10.0, 10.0]])


@given(
    st.floats(1.0, 179.0),
    st.floats(0.05, 2.0),
)
def test_at_the_hiding_distance_the_obstacle_fills_the_gap_exactly(gap, rho):
    r = hiding_distance(gap, rho)
    assert math.degrees(2.0 * math.asin(rho / r)) == pytest.approx(gap)
    # nearer it is wider than the gap (seen), farther narrower (it can hide)
    assert math.degrees(2.0 * math.asin(min(1.0, rho / (0.9 * r)))) > gap


def test_a_gap_of_half_the_horizon_or_more_hides_an_obstacle_until_contact():
    assert hiding_distance(273.0, 0.2) == pytest.approx(0.2)
    assert hiding_distance(180.0, 0.2) == pytest.approx(0.2)


def test_half_width_is_the_narrowest_horizontal_extent_over_two():
    square = [[0.2, 0.2], [-0.2, 0.2], [-0.2, -0.2], [0.2, -0.2]]
    bar = [[x, 0.05 * s, 0.0] for x in (-1.0, 1.0) for s in (-1, 1)]
    assert min_half_width([square]) == pytest.approx(0.2, abs=1e-9)
    assert min_half_width([square, bar]) == pytest.approx(0.05, abs=1e-3)


@pytest.mark.parametrize("scenario", ["paper-2d-dynamic", "paper-3d-dynamic", "crossing-fast"])
def test_one_forward_camera_is_outside_the_envelope_a_lidar_inside(scenario):
    fwd = mission_envelope(
        loads_mission(_mission(scenario, 'source = "depth"\ncoverage = [[-36.5, 36.5]]'))
    )
    assert not fwd.inside
    assert any("blind over 287 deg" in r for r in fwd.reasons)
    lidar = mission_envelope(
        loads_mission(_mission(scenario, 'source = "lidar"\ncoverage = "all"'))
    )
    assert lidar.inside and not lidar.warnings


def test_the_ring_of_four_cameras_is_outside_for_a_thin_obstacle_its_diagonals_hide():
    # 17° diagonals: the 3-D cube (half-width 0.2 m) hides there beyond 1.35 m, but the
    # field for a 1.12 m/s approach must see it from 2.05 m.
    arcs = ", ".join(f"[{a}, {b}]" for a, b in RING)
    env = mission_envelope(
        loads_mission(_mission("paper-3d-dynamic", f'source = "depth"\ncoverage = [{arcs}]'))
    )
    assert not env.inside
    assert len(env.reasons) == 4 and all("blind over 17 deg" in r for r in env.reasons)
    # a wide obstacle does not fit: with 3° gaps (87° cameras) it is seen from 7.6 m
    wide = ", ".join(f"[{y - 43.5}, {y + 43.5}]" for y in (0, 90, 180, 270))
    env = mission_envelope(
        loads_mission(_mission("paper-3d-dynamic", f'source = "depth"\ncoverage = [{wide}]'))
    )
    assert env.inside


def test_an_anonymous_source_without_declared_coverage_is_warned_about():
    m = loads_mission(_mission("paper-2d-dynamic", 'source = "depth"'))
    assert m.obstacle_coverage is None
    env = mission_envelope(m)
    assert any("coverage is not declared" in w for w in env.warnings)
    lines = envelope_lines(m, env)
    assert any(line.startswith("WARNING: the depth sensor's coverage") for line in lines)
    # obstacle ids from an external system (motion capture) see everything
    ids = loads_mission(_mission("paper-2d-dynamic", 'use = "points"'))
    assert ids.obstacle_coverage == FULL
    assert mission_envelope(ids).warnings == ()


@pytest.mark.parametrize(
    "value, says",
    [
        ('"half"', 'must be "all" or a list'),
        ("[]", 'must be "all" or a list'),
        ("[[0, 90, 180]]", 'must be "all" or a list'),
        ('[[0, "x"]]', 'must be "all" or a list'),
        ("[[90, 10]]", "from < to"),
        ("[[0, inf]]", "finite"),
    ],
)
def test_a_malformed_coverage_names_the_field(value, says):
    with pytest.raises(MissionError, match=r"obstacles\.coverage") as exc:
        loads_mission(_mission("paper-2d-dynamic", f'source = "depth"\ncoverage = {value}'))
    assert says in str(exc.value)


def test_check_exits_1_for_a_forward_camera_mission(tmp_path, capsys):
    from bridge.cli import main

    path = tmp_path / "fwd.toml"
    path.write_text(_mission("paper-2d-dynamic", 'source = "depth"\ncoverage = [[-36.5, 36.5]]'))
    assert main(["check", str(path)]) == 1
    out = capsys.readouterr().out
    assert "OUTSIDE the vehicle envelope: the obstacle sensor is blind over 287 deg" in out
