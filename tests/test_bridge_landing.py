"""Landing next to a moving obstacle: the mission ends during the encounter.

PX4's AUTO.LAND (and ArduPilot's LAND) descend where the vehicle is and avoid nothing;
paper-2d-dynamic's square is a prism down to the ground. Flown with the real simulator
and commander processes (tests/flight_harness.py, lockstep), judged by the simulator's
ground truth (truth.json: contacts and minimum distance while armed), not by the
commander's own log.
"""

from __future__ import annotations

import math

import pytest

from tests.flight_harness import fly, truth_min

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(180)]

# 16 s of following ends beside the rotating square: landed in place (NAV_LAND) the
# square hit the vehicle twice, 1.6 s and 3.5 s after the end, in every run
# (docs/results/bridge.md).
MISSION = """
scenario = "paper-2d-dynamic"
takeoff_altitude = 1.0
duration = 16.0
accel_feedforward = true
[obstacles]
source = "mavlink"
use = "poses"
[link]
state_timeout = 1.0
"""
MARGIN = 0.05  # m beyond the vehicle's collision radius


def test_mission_ending_beside_the_moving_square_lands_without_contact(tmp_path):
    res = fly(tmp_path, "paper-2d-dynamic", MISSION, lockstep=True, timeout=90)
    assert res.rc == 0, res.text
    assert res.summary["outcome"] == "completed (duration)", res.summary
    # Ground truth over the whole time armed: following, clearing, descent, touchdown.
    assert res.truth["collisions"] == 0, res.truth["collision_events"]
    radius = float(res.truth["vehicle_radius"])
    assert truth_min(res.truth, "min_center_distance") >= radius + MARGIN, res.truth
    v = res.sim_stats["vehicles"][0]
    assert not v["armed"] and -v["pos_ned"][2] < 0.2, res.sim_stats  # landed, disarmed
    land = res.summary["landing"]
    assert land["method"] == "safe" and not land["forced"], land
    assert "clear after" in res.text and "landed and disarmed" in res.text, res.text
    assert math.isfinite(land["min_B"]) and land["min_B"] > 0.0, land
    # The descent was flown in offboard with the field on, down to the handover height.
    rows = [r for r in res.ticks if r["mode"] == "land"]
    assert len(rows) > 10 and min(float(r["pz"]) for r in rows) < 0.4


def test_clear_wait_is_bounded_then_it_lands_anyway_and_says_so(tmp_path):
    """``landing.clear_timeout``: after it the commander descends (avoidance still on)."""
    # Its subject is the bounded wait, so it needs an ending that cannot be clear: with
    # B_in0 = 2 m² "clear" means about 2 m from the square, which sits on the curve.
    mission = MISSION + "[params]\nB_in = 1.5\nB_in0 = 2.0\n[landing]\nclear_timeout = 0.3\n"
    res = fly(tmp_path, "paper-2d-dynamic", mission, lockstep=True, timeout=90)
    assert res.rc == 0, res.text
    land = res.summary["landing"]
    print("forced landing:", land, "contacts:", res.truth["collision_events"])
    assert land["forced"] and 0.3 <= land["clear_wait_s"] < 1.0, land
    warn = [ln for ln in res.lines if "not clear after 0.3 s" in ln]
    assert warn and "descending anyway" in warn[0], res.text
    assert "landed and disarmed" in res.text, res.text
    v = res.sim_stats["vehicles"][0]
    assert not v["armed"] and -v["pos_ned"][2] < 0.2, res.sim_stats
