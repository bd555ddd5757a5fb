"""A real flight (simulator + commander processes over loopback) with the obstacle known
only through an anonymous lidar: the simulator's lidar sends OBSTACLE_DISTANCE_3D
returns (obstacle_id = UINT16_MAX, body FRD, per-scan time), the commander's
``[obstacles] source = "lidar"`` tracks them (CloudObstacles) and flies the safe field
on the tracked points and velocities. Judged by the simulator's ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from tests.flight_harness import fly

pytestmark = [pytest.mark.sitl, pytest.mark.slow, pytest.mark.timeout(240)]

MARGIN = 0.05  # m beyond the vehicle radius, as in test_flight_scenarios.py
# A track of the square begins at the centroid of the part seen, inside the square: within
# its half-diagonal (paper-2d-dynamic: side 0.8 m, 0.57 m) of its centre, plus the scan's
# noise and pose error. The ground's ghosts were arcs 5-8 m away.
SQUARE_REACH = 0.7

MISSION = """
scenario = "paper-3d-dynamic"
takeoff_altitude = 1.0
duration = {duration}
accel_feedforward = true
[obstacles]
source = "lidar"
[obstacles.tracker]
sigma = 0.03
q = 0.5
q_yaw = 0.1
min_points = 4
"""

LIDAR = "n_azimuth=360,n_elevation=24,elevation_deg=-30.0:30.0,range=6.0,std=0.01,dropout=0.2"


def test_anonymous_lidar_flight_is_safe(tmp_path):
    # Lockstep: free at 2x this lidar (86 400 returns a vehicle second) was more than the
    # commander could decode, and it missed 153 of 309 ticks: the safety judged below
    # would have been that of a 12 Hz commander, not of the law at its 25 Hz.
    res = fly(
        tmp_path,
        "paper-3d-dynamic",
        MISSION.format(duration=20.0),
        lockstep=True,
        sim_args=["--lidar", LIDAR, "--no-points", "--no-poses"],
        timeout=200.0,
    )
    assert res.rc == 0, res.text
    # the law at its rate (free at 2x: 15 Hz); missed_ticks is no measure of it in
    # lockstep (the world waits: none missed; clock_ahead_ticks counts the commander's
    # clock running ahead of the world that waited for it)
    assert res.summary["achieved_rate_hz"] >= 0.95 * 25.0, res.summary
    obs = res.summary["obstacles"]
    assert obs["point_messages"] > 10000 and obs["scans"] > 100, obs
    # whole scans reach the tracker: no scan is split into a refused tail
    assert obs.get("duplicate_timestamp", 0) == 0
    assert obs["late_returns"] < 0.01 * obs["point_messages"], obs
    assert min(float(r["Theta"]) for r in res.follow_rows()) < 1.0  # it met the cube
    f = res.follow_safety()
    print(res.summary.get("mission"), f, obs)
    assert f["collisions"] == 0, f["events"]
    assert f["min_center"] >= float(res.truth["vehicle_radius"]) + MARGIN, f
    v = res.sim_stats["vehicles"][0]
    assert not v["armed"] and -v["pos_ned"][2] < 0.2, res.sim_stats


RANGEFINDER_MISSION = """
scenario = "paper-2d-dynamic"
takeoff_altitude = 1.0
duration = {duration}
[obstacles]
source = "rangefinders"
[obstacles.tracker]
sigma = 0.03
q = 0.5
"""


def test_rangefinder_ring_flight_over_distance_sensor(tmp_path):
    """The commander with only DISTANCE_SENSOR readings: the simulator's ring of eight
    rangefinders (45° apart, 3° cones, 8 m, σ 1 cm, 10 % of the readings lost) and one
    looking down. The wire and the tracker are what is asserted; the distance kept is
    reported (eight beams are a sparse view: docs/results/sensing.md)."""
    res = fly(
        tmp_path,
        "paper-2d-dynamic",
        RANGEFINDER_MISSION.format(duration=20.0),
        speed=2.0,
        sim_args=["--rangefinders", "std=0.01,dropout=0.1", "--no-points", "--no-poses"],
    )
    assert res.rc == 0, res.text
    obs = res.summary["obstacles"]
    print(res.summary.get("mission"), obs)
    # nine sensors at 20 Hz for the whole flight, 10 % lost, none refused
    assert obs["rangefinder_messages"] > 9 * 20 * 20 * 0.8, obs
    assert obs.get("rangefinder_rejected", {}) == {}, obs
    assert obs["rangefinder_returns"] > 50 and obs["scans"] > 300, obs
    # Readings are handed to the tracker from the start of following; those taken more
    # than the pose history's 2 s before have no pose (they used to get its oldest).
    t_follow = res.follow_window()[0]
    assert obs["no_pose"] <= 20 * max(t_follow - 2.0, 0.0) + 9, (t_follow, obs)
    assert obs["late_returns"] == 0, obs
    # the downward sensor reads the ground, which the ground cut keeps out of the field
    f = res.follow_safety()
    print(f)
    v = res.sim_stats["vehicles"][0]
    assert not v["armed"] and -v["pos_ned"][2] < 0.2, res.sim_stats


def test_3d_lidar_on_a_2d_mission_in_lockstep_keeps_lam(tmp_path):
    # The finding: this flight (lockstep, the 16-row lidar of reproduce_sensing_flights)
    # came 0.025 m from the square, body to body, against lam = 0.1 m: ground returns in
    # the flight plane, 22 tracks for one obstacle, track speeds of 13 and 27 m/s, a
    # 30-105 m margin and Theta = 1 while passing the square.
    from flightlab.reproduce_sensing_flights import mission_for

    mission, sim_args = mission_for("paper-2d-dynamic", "lidar", 20.0)
    res = fly(
        tmp_path, "paper-2d-dynamic", mission, lockstep=True, sim_args=sim_args, timeout=200.0
    )
    assert res.rc == 0, res.text
    obs = res.summary["obstacles"]
    assert obs["scans"] > 150 and obs["ground_returns"] > 0, obs
    # One square: no ghost tracks of the ground beside it. Not ``created``: that also
    # counts the square lost and found again (a fresh-clone CI run: 4 created, 3 dropped,
    # one alive), which depends on where the square was when following began.
    assert obs["peak_tracks"] <= 2, obs  # the square, and for a scan a fragment of it
    # and every track began on the square (where the truth had it at that time)
    c = res.truth_cols
    assert len(obs["births"]) == obs["created"], obs
    for t, x, y in obs["births"]:
        sq = np.array([np.interp(t, c["t"], c["square_x"]), np.interp(t, c["t"], c["square_y"])])
        assert np.hypot(x - sq[0], y - sq[1]) < SQUARE_REACH, (t, x, y, sq, obs)
    rows = res.follow_rows()
    assert max(float(r["obstacle_speed"] or 0.0) for r in rows) < 3.0  # the cf2x's speed_max
    assert min(float(r["Theta"]) for r in rows) < 1.0  # it met the square
    f = res.follow_safety()
    print(f, obs)
    assert f["collisions"] == 0, f["events"]
    assert f["min_center"] - float(res.truth["vehicle_radius"]) >= 0.1, f  # body to body >= lam
