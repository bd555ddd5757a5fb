"""The ground-truth recorder (sim/sitl/truth.py) on an in-process World: its minima agree
with the obstacle's exact geometry and Bullet's contact figures, a collision is counted
while armed, a disarmed vehicle is not part of the flight, and the files read back."""

from __future__ import annotations

import math

import numpy as np

from flightlab.demo import read_truth
from sim.sitl.truth import TruthRecorder
from sim.world import World

SCENARIO = """
name = "one-ball"
dimension = 3
duration = 10.0
start = [0.0, 0.0, 1.0]
[curve]
kind = "circle"
radius = 1.0
[params]
M = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
[[obstacles]]
id = "ball"
shape = "sphere"
radius = 0.2
[obstacles.motion]
offset = [1.0, 0.0, 1.0]
"""


def _world(tmp_path, n=1, airborne=True):
    path = tmp_path / "ball.toml"
    path.write_text(SCENARIO)
    pos = [(0.0, 0.0, 1.0), (0.0, 1.0, 1.0)][:n]
    return World(path, n_vehicles=n, positions=pos, airborne=airborne, ground=False)


def test_minima_match_the_geometry_and_a_collision_is_counted(tmp_path):
    w = _world(tmp_path)
    rec = TruthRecorder(w, period=0.1)
    v = w.vehicles[0]
    v.set_velocity_setpoint(np.array([1.0, 0.0, 0.0]))
    for _ in range(int(2.0 / w.dt)):
        w.step()
        rec.update()
    s = rec.summary()
    # The vehicle flew through the ball's centre line: contact, then the minimum.
    assert s["collisions"] >= 1 and s["collision_events"][0]["other"] == "ball"
    assert s["min_body_distance"] <= 0.0
    assert s["min_center_distance"] < s["vehicle_radius"]  # closer than its own radius
    # Every recorded row's centre distance is the exact geometry's at that position.
    rows = np.array([r[1:4] for r in rec.rows])
    d = np.array([r[-2] for r in rec.rows])
    assert np.allclose(d, np.linalg.norm(rows - [1.0, 0.0, 1.0], axis=1) - 0.2, atol=1e-6)
    assert s["min_center_distance"] <= d.min() + 1e-9
    t_min = s["vehicles"][0]["obstacles"]["ball"]["min_center_distance_t"]
    assert 0.0 < t_min <= 2.0
    # Body distance is centre distance less the vehicle's extent (collision cylinder).
    assert s["min_body_distance"] < s["min_center_distance"]
    w.close()


def test_disarmed_vehicle_is_not_part_of_the_flight_and_files_read_back(tmp_path):
    w = _world(tmp_path, n=2)
    w.vehicles[1].disarm()
    rec = TruthRecorder(w, period=0.05)
    for _ in range(int(0.5 / w.dt)):
        w.step()
        rec.update()
    s = rec.summary()
    # Vehicle 0 hovers 0.8 m from the ball's surface; vehicle 1 (disarmed, falling) is
    # not counted: its minimum stays inf.
    assert math.isclose(s["vehicles"][0]["min_center_distance"], 0.8, abs_tol=0.02)
    assert s["vehicles"][1]["min_center_distance"] == "inf"
    assert len(s["pairs"]) == 1
    pair = s["pairs"][0]["min_center_distance"]
    assert 0.9 < pair <= 1.0 + 1e-6  # one armed vehicle is enough for the pair to count
    csv_path, json_path = rec.write(tmp_path / "truth")
    summary, cols = read_truth(tmp_path / "truth")
    assert summary["rows"] == len(rec.rows) == len(cols["t"])
    assert set(cols["v1_mode"]) == {"disarmed"} and set(cols["v0_armed"]) == {1.0}
    assert np.all(np.diff(cols["t"]) > 0.049)
    assert np.allclose(cols["ball_v0_center"], np.hypot(cols["v0_x"] - 1.0, 0.0) - 0.2, atol=0.02)
    w.close()


def test_truth_taken_at_each_step_and_folded_later_is_the_same(tmp_path):
    """A lockstep tick defers the truth of its steps until its telemetry is out
    (TruthRecorder.defer, fold): the rows, minima and collisions are those of recording
    at every step, through a collision and a disarm."""

    def fly(deferred: bool) -> tuple:
        w = _world(tmp_path)
        rec = TruthRecorder(w, period=0.02)
        v = w.vehicles[0]
        v.set_velocity_setpoint(np.array([1.0, 0.0, 0.0]))
        try:
            for k in range(int(2.0 / w.dt)):
                if k == 400:
                    v.disarm()
                w.step()
                if deferred:
                    rec.defer(w.t)
                    if k % 10 == 9:
                        rec.fold()
                else:
                    rec.update()
            s = rec.summary()  # folds what is left
            return rec.rows, s, rec.steps
        finally:
            w.close()

    now, later = fly(False), fly(True)
    assert now[1]["collisions"] >= 1 and now[2] == later[2]
    assert now[0] == later[0]
    assert now[1] == later[1]


def test_a_row_reuses_the_steps_centre_distance_exactly(tmp_path):
    """A row due at a step where the minimum was checked takes that centre distance: the
    rows are those of a recorder that never checks (so computes every row's itself)."""
    w = _world(tmp_path)
    try:
        reuse = TruthRecorder(w, period=0.02)
        alone = TruthRecorder(w, period=0.02)
        alone.near, alone.check_period = -math.inf, math.inf  # checks once, at the start
        w.vehicles[0].set_velocity_setpoint(np.array([1.0, 0.0, 0.0]))
        for _ in range(int(1.0 / w.dt)):
            w.step()
            reuse.update()
            alone.update()
        assert len(reuse.rows) > 40 and reuse.rows == alone.rows
    finally:
        w.close()
