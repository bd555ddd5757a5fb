"""The paper's scenarios flown by a quadrotor: real simulator and commander processes over
loopback MAVLink, lockstep (reproducible, faster than real time), judged by the
simulator's ground truth (sim/sitl/truth.py), not by what the commander believed.

Stated bounds (docs/results/flight.md):

- no collision (Bullet contact between the vehicle's and the obstacle's shapes) while
  the commander follows the field (its holds and the landing's clear wait included;
  contacts after it -- the safe landing's offboard descent and the flight stack's last
  0.25 m -- are counted apart as ``landing_collisions``; tests/test_bridge_landing.py
  judges the landing);
- minimum true distance from the vehicle's centre to the obstacle's true geometry
  >= the vehicle's collision radius + MARGIN;
- once converged -- >= SETTLE s into following, and the obstacle field off (Θ = 1)
  for >= FREE_FOR s -- the true path error ‖p − c(s*, t)‖ <= PATH_FREE_MAX: it comes back
  to the curve after every swerve. Every flight is long enough to hold such a stretch.
"""

from __future__ import annotations

import numpy as np
import pytest

from flightlab.flights import flight_figures
from tests.flight_harness import fly

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(240)]

MARGIN = 0.05  # m beyond the vehicle radius (half the paper's lambda = 0.1)
SETTLE = 5.0  # s of following before the path error counts
FREE_FOR = 2.5  # s with Θ = 1 before the path error counts (a swerve takes ~2 s back)
# The static scenario's lap is crowded: between the L and the disc it is free for 2.8-3.5 s
# (three flights), which leaves too few samples after 2.5 s; 2 s after the swerve the error
# read 0.15-0.19 m.
FREE_FOR_STATIC = 2.0
PATH_FREE_MAX = 0.25  # m
# The return to the curve is judged after each encounter (Θ back to 1), not over a fixed
# last part of the flight: with the vehicle margin the detours are wider, and the closest
# return in the last third of a flight read 0.178-0.270 m depending on how late the last
# encounter ended (docs/results/flight.md).

MISSION = """
scenario = "{scenario}"
takeoff_altitude = 1.0
duration = {duration}
method = "{method}"
accel_feedforward = true
[obstacles]
source = "mavlink"
use = "poses"
[link]
state_timeout = 1.0
[response]                 # the cf2x flown, as sim/airframes/cf2x.toml identifies it
lag = 0.204
accel = {accel}
speed_max = 3.0
radius = 0.06
"""

# (scenario, follow duration in vehicle s): long enough to meet every obstacle once (the
# square of paper-2d-dynamic comes round 9-15 s after the start: kinematic check) and to
# be free of them for FREE_FOR s afterwards (paper-2d-static: the L and the disc are met
# by 7.5 s, so 9 s held no such stretch; the next one starts about 10.5 s).
SCENARIOS = [("paper-2d-static", 12.0), ("paper-2d-dynamic", 18.0), ("paper-3d-dynamic", 10.0)]


def figures(res) -> dict:
    """Ground-truth figures of one flight (what the table in flight.md reports)."""
    static = res.scenario.name == "paper-2d-static"
    return flight_figures(res, SETTLE, FREE_FOR_STATIC if static else FREE_FOR)


def _fly(tmp_path, scenario, duration, method="safe", margin="approach", **kw):
    accel = 2.9 if scenario.startswith("paper-3d") else 3.55  # the worse axis in 3-D
    body = MISSION.format(scenario=scenario, duration=duration, method=method, accel=accel)
    body = f'margin = "{margin}"\n' + body
    name = f"{scenario}-{method}-{margin}"
    return fly(tmp_path, scenario, body, lockstep=True, name=name, **kw)


def _landed(res) -> None:
    v = res.sim_stats["vehicles"][0]
    assert not v["armed"] and -v["pos_ned"][2] < 0.2, res.sim_stats


@pytest.fixture(scope="module")
def static_safe(tmp_path_factory):
    """The static scenario flown with the safe field once."""
    return _fly(tmp_path_factory.mktemp("static-safe"), "paper-2d-static", SCENARIOS[0][1])


@pytest.mark.parametrize("scenario,duration", SCENARIOS, ids=[s for s, _ in SCENARIOS])
def test_paper_scenario_safe_field(tmp_path, scenario, duration, request):
    if scenario == "paper-2d-static":
        res = request.getfixturevalue("static_safe")
    else:
        res = _fly(tmp_path, scenario, duration)
    assert res.rc == 0, res.text
    assert res.summary["outcome"] == "completed (duration)", res.summary
    f = figures(res)
    print(scenario, f)
    assert f["follow_s"] >= duration - 0.5
    # A lockstep world waits for every setpoint: no tick can be missed. Counted before:
    # the commander's clock, extrapolated while the world waited, ran past the next tick
    # after a slow one (16-17 a 20 s flight, counted apart since); and a resend to a
    # world that was only slow stepped it twice for one state (1 a flight in CI: each
    # setpoint now names its state, tests/test_sitl_lockstep.py).
    assert res.summary["missed_ticks"] == 0, res.summary
    assert f["collisions"] == 0, res.truth["collision_events"]  # while following
    assert f["min_center"] >= f["radius"] + MARGIN, f
    assert f["min_body"] > 0.0
    assert f["path_free_n"] > 5, f
    assert f["path_free_max"] <= PATH_FREE_MAX, f
    # It did meet the obstacle: the obstacle field took over somewhere.
    assert min(float(r["Theta"]) for r in res.follow_rows()) < 1.0
    if scenario.startswith("paper-2d"):  # flown at the scenario's altitude
        z = res.truth_cols["v0_z"][res.in_window(*res.follow_window())]
        assert np.median(np.abs(z - 1.0)) < 0.1
    _landed(res)


@pytest.mark.slow
def test_baseline_field_beside_the_safe_field(tmp_path):
    """The Euclidean baseline on the static scenario with the non-convex L, flown the same
    way: its field jumps (‖dF/dt‖ several times the safe field's) and it passes closer;
    both judged by the same ground truth (figures in docs/results/flight.md). The paper's
    contrast of the two fields, so both fly without the vehicle margin."""
    # 9 s, as measured for this contrast (49.7-49.9 vs 6.4-10.7 m/s^2, three runs: the
    # baseline's jumps come in the landing's clear wait after the L); the safe flight's 12 s
    # is for its return to the curve, and at 12 s one CI run read 17.7 vs 6.5.
    safe_res = _fly(tmp_path, "paper-2d-static", 9.0, margin="none")
    res = _fly(tmp_path, "paper-2d-static", 9.0, method="baseline", margin="none")
    assert safe_res.rc == 0 and res.rc == 0, res.text
    assert res.summary["method"] == "baseline"
    safe, base = figures(safe_res), figures(res)
    print("safe", safe, "\nbaseline", base)
    assert safe["collisions"] == 0
    assert base["max_dFdt"] > 3.0 * safe["max_dFdt"], (safe, base)
    assert base["min_center"] < safe["min_center"], (safe, base)
    _landed(res)


def test_ardupilot_personality_end_to_end(tmp_path):
    """ArduCopter (GUIDED, takeoff, velocity targets, LAND) on the static scenario (both
    obstacles met in one lap), obstacles over MAVLink: the PX4 flights' bounds."""
    res = _fly(tmp_path, "paper-2d-static", SCENARIOS[0][1], sim_args=["--autopilot", "ardupilot"])
    assert res.rc == 0, res.text
    assert res.summary["vehicles"][0]["flavour"] == "ardupilot"
    assert "switching to GUIDED" in res.text and "OFFBOARD" not in res.text
    f = figures(res)
    print("ardupilot", f)
    assert f["collisions"] == 0 and f["min_center"] >= f["radius"] + MARGIN, f
    assert f["path_free_n"] > 5 and f["path_free_max"] <= PATH_FREE_MAX, f
    assert min(float(r["Theta"]) for r in res.follow_rows()) < 1.0
    _landed(res)
