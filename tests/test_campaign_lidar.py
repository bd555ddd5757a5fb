"""The campaign's lidar sensor model (issue 16): quadrotor runs in which the obstacles
reach the field only through the simulated lidar and the anonymous CloudTracker.

A few runs of the shipped ``lidar-cf2x`` family (shortened): deterministic in any order
and on the local pool, the same draws as ``lidar-cf2x-truth`` (exact points), the field
really flew on tracked lidar returns (scans, tracks, points near the true surfaces),
and the file rules (quadrotor mode, 2-D, no velocity noise)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightlab.campaign.backends import run_local, run_serial
from flightlab.campaign.sampling import sample_run
from flightlab.campaign.spec import CampaignError, load_campaign, parse_campaign
from flightlab.campaign.store import NONDETERMINISTIC

pytest.importorskip("pybullet")

RUNS = 3
DURATION = 4.0


def _spec(name: str):
    spec = load_campaign(name)
    return parse_campaign(dict(spec.raw, runs=RUNS, duration=DURATION), source=spec.source)


@pytest.fixture(scope="module")
def lidar_rows():
    rows = list(run_serial(_spec("lidar-cf2x"), range(RUNS)))
    assert all(r["status"] == "ok" for r in rows), [r["error"] for r in rows]
    return rows


def test_lidar_runs_are_deterministic_in_any_order_and_on_the_pool(lidar_rows):
    pooled = {r["index"]: r for r in run_local(_spec("lidar-cf2x"), [2, 0, 1], workers=2)}
    for r in lidar_rows:
        p = pooled[r["index"]]
        for k, v in r.items():
            if k in NONDETERMINISTIC:
                continue
            same = (isinstance(v, float) and math.isnan(v) and math.isnan(p[k])) or v == p[k]
            assert same, (r["index"], k, v, p[k])


def test_the_field_flies_on_tracked_lidar_returns(lidar_rows):
    for r in lidar_rows:
        assert r["sensor_model"] == "lidar"
        # 10 scans a second for the whole flight, each with returns on the obstacles
        assert r["lidar_scans"] >= 10.0 * DURATION - 2
        assert r["lidar_returns_median"] > 5
        assert 1 <= r["cloud_tracks_max"] <= 2 * r["n_obstacles"] + 2
        # what the field saw is the obstacles' near side: its closest point lies within
        # what vehicle and obstacle can close in one scan period of the true closest
        # distance (between scans the estimate is extrapolated with the tracked velocity;
        # a fixed 0.1 m held until the vehicle margin (L4) changed the encounters, then one
        # run at v_r 1.96, obstacles 1.38 m/s read 0.171 m)
        closing = (r["v_r"] + r["max_obstacle_speed"]) / 10.0
        assert abs(r["min_point_distance"] - r["min_true_distance"]) < max(0.1, closing)
        # velocities came from the tracker, and are not the truth
        assert 0.0 < r["point_velocity_rmse"] < 1.5
        assert not r["collision"] and r["margin"] > 0.0
    # labelled before the flight, with the lidar's time to first see an obstacle
    assert [r["envelope"] for r in lidar_rows] == [
        "in", "out:no room to see and react at the start", "in",
    ]  # fmt: skip


def test_lidar_family_draws_what_its_ids_known_comparison_draws():
    lidar, truth = _spec("lidar-cf2x"), _spec("lidar-cf2x-truth")
    for i in range(20):
        a, b = sample_run(lidar, i), sample_run(truth, i)
        assert {**a.scenario, "name": ""} == {**b.scenario, "name": ""}
        assert a.sitl == b.sitl and a.labels == b.labels
        assert a.lidar and not b.lidar and not b.noisy
    # and the truth runs are the exact-points quadrotor runs
    (row,) = run_serial(truth, [0])
    assert row["status"] == "ok" and row["sensor_model"] == "points"
    assert math.isnan(row["lidar_scans"])


def test_lidar_changes_what_the_field_sees_not_the_scenario(lidar_rows):
    (truth,) = run_serial(_spec("lidar-cf2x-truth"), [0])
    lid = lidar_rows[0]
    for k in ("v_r", "n_obstacles", "max_obstacle_speed", "duration", "lam"):
        assert truth[k] == lid[k]
    assert truth["min_true_distance"] != lid["min_true_distance"]
    # the exact samples sit on the true surface; the lidar's points are measured
    assert abs(truth["min_point_distance"] - truth["min_true_distance"]) < 0.05


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"mode": "kinematic"}, "sensor.model"),
        ({"dimension": [2, 3]}, "dimension"),
        ({"sensor": {"model": "lidar", "velocity_noise": 0.1}}, "sensor.velocity_noise"),
        ({"sensor": {"model": "radar"}}, "sensor.model"),
        ({"sensor": {"model": "lidar", "beams": 0}}, "sensor.beams"),
        ({"sensor": {"model": "lidar", "fov": 400.0}}, "sensor.fov"),
    ],
)
def test_lidar_family_rules(change: dict, field: str):
    raw = dict(load_campaign("lidar-cf2x").raw)
    if "sensor" in change:
        raw["sensor"] = change["sensor"]
    else:
        raw.update(change)
    with pytest.raises(CampaignError) as exc:
        parse_campaign(raw)
    assert exc.value.field == field


def test_pose_at_scan_time_interpolates_the_estimates():
    from flightlab.campaign.sensor import LidarSensor

    s = LidarSensor.__new__(LidarSensor)  # only the pose history, no world
    q0 = np.array([0.0, 0.0, 0.0, 1.0])
    q1 = np.array([0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)])  # yaw 90°
    s._pose_t, s._pose = [0.0, 0.1], [(np.zeros(3), q0), (np.array([1.0, 0, 0]), q1)]
    pos, q = s.pose_at(0.05)
    assert np.allclose(pos, [0.5, 0, 0])
    assert math.isclose(2 * math.atan2(q[2], q[3]), math.pi / 4, abs_tol=1e-9)
    assert np.allclose(s.pose_at(0.3)[0], [1.0, 0, 0])  # newest when the scan is newer


def test_the_envelope_leaves_the_sensor_time_to_see_an_obstacle():
    """A run that starts with an obstacle closing in has room for the vehicle's lag with
    known obstacles; with a lidar the vehicle reacts only after two scans (first sight,
    then a velocity), and the same start may not leave room for that: labelled apart."""
    from flightlab.campaign.rows import build_scenario
    from flightlab.campaign.sitl import envelope_label, margin_policy
    from sim.airframes import load_airframe

    # run 877 of lidar-cf2x: 0.62 m from an obstacle closing at ~1.2 m/s
    sample = sample_run(load_campaign("lidar-cf2x"), 877)
    sc = build_scenario(sample)
    pol = margin_policy(load_airframe("cf2x"), 2, 50.0, "approach", 0.01)
    assert envelope_label(sc, pol, 2.0 * sc.params.v_r) == "in"
    assert envelope_label(sc, pol, 2.0 * sc.params.v_r, acquisition=0.2) == (
        "out:no room to see and react at the start"
    )
