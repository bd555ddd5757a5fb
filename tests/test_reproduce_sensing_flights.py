"""The MAVLink sensing comparison's set-up: what each source tells the commander and the
simulator (the flights themselves are docs/results/sensing.md's table, not a test)."""

from __future__ import annotations

import pytest

from bridge.mission import loads_mission
from flightlab.reproduce_sensing_flights import SOURCES, flight_setup, mission_for, scenario_path


@pytest.mark.parametrize("source", SOURCES)
def test_every_source_gives_a_mission_the_commander_accepts(source, tmp_path):
    kind, _, _ = flight_setup(source)
    text, sim_args = mission_for("paper-2d-dynamic", source, 5.0)
    m = loads_mission(text)
    assert m.yaw == ("velocity" if source == "depth-heading" else "fixed")
    assert m.obstacle_feedforward is (source != "no-ff")
    anonymous = source in ("lidar", "depth", "depth-ring", "depth-heading")
    # anonymous sources: the simulator sends neither ids nor poses
    assert ("--no-points" in sim_args) is anonymous and ("--no-poses" in sim_args) is anonymous
    if source == "depth-ring":
        assert "yaw_offsets_deg=0.0:90.0:180.0:270.0" in sim_args[1]
    if source in ("depth", "depth-heading"):
        assert "yaw_offsets_deg" not in sim_args[1]  # one forward camera
    assert m.obstacle_source == {"points-ids": "mavlink", "no-ff": "mavlink"}.get(source, kind)
    if not anonymous:
        assert m.obstacle_use == "points"


def test_unknown_source_is_refused():
    with pytest.raises(ValueError, match="source must be one of"):
        flight_setup("radar")


def test_two_crossing_is_written_for_the_simulator(tmp_path):
    from flightvf.scenario import load_scenario

    assert scenario_path("crossing-fast", tmp_path) == "crossing-fast"
    sc = load_scenario(scenario_path("two-crossing", tmp_path))
    assert sc.name == "two-crossing" and len(sc.obstacles) == 2
