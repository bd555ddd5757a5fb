"""The hardest in-envelope draws of the vehicle-cf2x campaign (v_r ≈ 2 m/s, obstacles at
1.4–1.6 m/s) flown over MAVLink by the real simulator and commander processes, lockstep,
judged by the simulator's ground truth: with the vehicle margin (docs/safety-on-the-
vehicle.md) no contact and the centre never closer than λ; the same flight without it
gets closer than λ. The scenarios were exported with ``campaign export`` (tests/data/).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.flight_harness import fly, truth_min

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(240)]

DATA = Path(__file__).resolve().parent / "data"
# How much closer than the in-process law (exact obstacle velocities) the commander may
# come: its velocities are a Kalman tracker's, which lag these orbiting obstacles, and
# the approach speed it fed the margin ran up to 0.15 m/s low, δ up to 0.10 m small
# (0.61 vs 0.71 m). Measured: -3.0 to +2.2 cm over 15 runs with one margin for every
# point, -4.5 cm once with each point its own (L4).
TRACKER_SLACK = 0.10

MISSION = """
scenario = "{scenario}"
takeoff_altitude = 1.0
duration = 20.0
margin = "{margin}"
[response]                 # the cf2x's, as sim/airframes/cf2x.toml identifies it
lag = 0.204
accel = {accel}
speed_max = 3.0
radius = 0.06
[obstacles]
source = "mavlink"
use = "poses"
[link]
state_timeout = 1.0
"""


def _fly(tmp_path, name: str, margin: str, accel: float):
    sc = DATA / f"{name}.toml"
    mission = MISSION.format(scenario=sc, margin=margin, accel=accel)
    return fly(tmp_path, str(sc), mission, lockstep=True, timeout=200, name=f"{name}-{margin}")


def _judge(res, name: str, whole_flight: bool = True) -> float:
    assert res.rc == 0, res.text
    d = truth_min(res.truth, "min_center_distance")
    print(name, "min centre distance", d, "contacts", res.truth["collisions"])
    if whole_flight:
        assert res.truth["collisions"] == 0, res.truth["collision_events"]
    margins = [float(r["margin"]) for r in res.follow_rows() if r["margin"] not in ("", None)]
    assert max(margins) > 0.3  # the margin was at work, and logged every tick
    return d


def test_hard_in_envelope_draw_keeps_lambda_over_mavlink(tmp_path):
    d = _judge(_fly(tmp_path, "vehicle-cf2x-133", "approach", 3.55), "vehicle-cf2x-133")
    assert d >= 0.1  # λ of the draw (0.82-0.89 m measured)


def _from_follow_start(sc, res):
    """The draw as the MAVLink flight met it: obstacles at their phase at the follow start
    t0 (the scenario shifted by t0), the vehicle where the truth has it then. The take-off
    (PX4's AUTO.TAKEOFF to 1 m, ~6-7 s of vehicle time) puts it elsewhere than the
    draw's start, at another obstacle phase."""
    import dataclasses

    import numpy as np

    t0, _ = res.follow_window()
    c = res.truth_cols
    i = int(np.searchsorted(c["t"], t0))
    p0 = np.array([c[f"v0_{a}"][i] for a in "xyz"])
    obstacles = []
    for ob in sc.obstacles:
        m = ob.motion
        shifted = dataclasses.replace(
            m,
            offset=tuple(np.asarray(m.offset) + np.asarray(m.velocity) * c["t"][i]),
            phase=tuple(np.asarray(m.phase) + np.asarray(m.omega) * c["t"][i]),
            yaw0=m.yaw0 + m.yaw_rate * c["t"][i],
        )
        obstacles.append(dataclasses.replace(ob, motion=shifted))
    return dataclasses.replace(sc, obstacles=obstacles, start=p0), float(c["t"][i])


def _in_process(sc, rate: float, duration: float = 4.0) -> float:
    """min centre distance of the same law flown in process (flightlab.fly.fly_world) from
    the scenario's start at rest, the campaign's margin policy at the commander's rate."""
    import numpy as np

    from flightlab.campaign.sitl import margin_policy
    from flightlab.fly import fly_world, scenario_loop_config
    from flightvf.outer_loop import OuterLoop
    from sim.airframes import load_airframe
    from sim.world import World

    policy = margin_policy(load_airframe("cf2x"), sc.dimension, rate, "approach")
    loop = OuterLoop(sc.curve, sc.params, scenario_loop_config(sc, margin=policy))
    start = tuple(float(x) for x in sc.start)
    with World(sc, n_vehicles=1, airframe="cf2x", positions=[start], airborne=True) as w:
        res = fly_world(w, loop, duration, rate=rate)
    return float(np.min(res.center_distance))


def test_hard_3d_draw_over_mavlink_flies_what_the_loop_flies_in_process(tmp_path):
    """The 3-D draw (v_r 1.98 m/s, two obstacles at 1.61 m/s) over MAVLink, strict
    lockstep. It is labelled outside the envelope by the campaign ("no room to react at
    the start": 0.70 m of room against δ = 0.84 m) and over MAVLink it is further out: the
    take-off ends next to obstacle 1 as it passes (0.14-0.33 m of room against δ ≈ 0.72 m
    at the follow start), so λ is not promised and was not kept in every run (0.064-0.162 m
    while following, across runs; the follow start moves by ±70 ms with the take-off's
    timing, and obstacle 1 closes at ~1.3 m/s). What is asserted: no contact while the
    commander flies; the centre beyond the body radius; λ kept whenever the follow start is inside
    the envelope; and, while following, at most TRACKER_SLACK closer than the same law
    flown in process from the same state and obstacle phase: the MAVLink path (state
    age, tick timing, stalls) costs no more than its one input the in-process loop does
    not share. That input is the obstacle velocity: the commander's Kalman tracker
    estimates it from poses, and on these orbits (3 m/s² of centripetal acceleration) it
    lags, so the approach speed w it feeds the margin ran up to 0.15 m/s low in the
    encounter and δ up to 0.1 m small (measured over 15 runs: -3.0 to +2.2 cm)."""
    from flightlab.campaign.sitl import envelope_label, margin_policy
    from flightvf.scenario import load_scenario
    from sim.airframes import load_airframe

    res = _fly(tmp_path, "vehicle-cf2x-5", "approach", 2.9)
    _judge(res, "vehicle-cf2x-5", whole_flight=False)
    follow = res.follow_safety()
    # While the commander flies (following, then its safe landing): no contact. Before
    # it (PX4's AUTO.TAKEOFF climbs blind at the draw's x, y, which lies on obstacle 1's
    # orbit: 0.00 m from it at z = 0.93 m) contacts are counted apart and reported; 3 of
    # 24 runs touched there (t 7.26 s, following began at 8.98-9.09 s).
    before = [e for e in res.truth["collision_events"] if e["t"] < res.follow_window()[0]]
    print("contacts before following (take-off):", before)
    assert follow["collisions"] == 0 and follow["landing_collisions"] == 0, follow
    d = follow["min_center"]
    assert d > float(res.truth["vehicle_radius"])
    sc, t0 = _from_follow_start(load_scenario(DATA / "vehicle-cf2x-5.toml"), res)
    rate = float(res.summary["rate_hz"])
    label = envelope_label(sc, margin_policy(load_airframe("cf2x"), 3, rate, "approach"))
    d_in = _in_process(sc, rate)
    print(f"follow start t0 {t0:.3f} s ({label}); min centre while following {d:.4f} m, "
          f"in process from the same state {d_in:.4f} m; lockstep {res.lockstep}")  # fmt: skip
    assert d >= d_in - TRACKER_SLACK, (d, d_in, t0)
    if label == "in":
        assert d >= sc.params.lam, (d, t0, label)


@pytest.mark.slow
def test_the_same_draw_without_the_margin_gets_closer_than_lambda(tmp_path):
    res = _fly(tmp_path, "vehicle-cf2x-133", "none", 3.55)
    d = truth_min(res.truth, "min_center_distance")
    print("without the margin: min centre distance", d, "contacts", res.truth["collisions"])
    assert d < 0.1, res.truth
