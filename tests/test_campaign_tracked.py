"""The campaign's tracked sensor models: quadrotor runs in which the field gets the
obstacles as the commander does from an id-carrying stream (points or poses) through
its ObstacleTracker, the tracker's covariance in the margin.

A few shortened runs of the shipped ``tracked-cf2x`` family: deterministic on the pool,
the field really flew on the tracker's estimates (updates at the sensor's rate,
estimated velocities, not the truth), the same draws as the exact-points family would
make, and the file rules."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightlab.campaign.backends import run_local, run_serial
from flightlab.campaign.sampling import sample_run
from flightlab.campaign.spec import CampaignError, load_campaign, parse_campaign
from tests.test_campaign import assert_rows_equal

pytest.importorskip("pybullet")

RUNS = 4
DURATION = 3.0


def _spec(name: str = "tracked-cf2x", **over):
    spec = load_campaign(name)
    return parse_campaign(dict(spec.raw, runs=RUNS, duration=DURATION, **over), source=spec.source)


@pytest.fixture(scope="module")
def tracked_rows():
    rows = list(run_serial(_spec(), range(RUNS)))
    assert all(r["status"] == "ok" for r in rows), [r["error"] for r in rows]
    return rows


def test_tracked_runs_are_deterministic_on_the_pool(tracked_rows):
    assert_rows_equal(run_local(_spec(), [3, 1, 0, 2], workers=2), tracked_rows)


def test_the_field_flies_on_the_trackers_estimates(tracked_rows):
    models = {r["sensor_model"] for r in tracked_rows}
    assert models <= {"tracked-points", "tracked-poses"} and len(models) == 2
    for r in tracked_rows:
        # 20 frames a second: a points frame is one update (it loses 20 % of its points),
        # a body's pose one each, 20 % of them lost (binomial: 4 σ below the mean)
        frames = 20.0 * DURATION
        if r["sensor_model"] == "tracked-points":
            assert r["tracked_updates"] >= frames - 2
        else:
            N = frames * r["n_obstacles"]
            assert r["tracked_updates"] >= 0.8 * N - 4.0 * math.sqrt(0.16 * N)
        # velocities came from the tracker: not the truth, not garbage
        assert 0.0 < r["point_velocity_rmse"] < 1.0
        assert r["tracked_speed_gated"] == 0
        assert not r["collision"]


def test_tracked_draws_are_the_exact_points_draws():
    # tracked-cf2x-truth, the comparison family, flies the same draws with exact points
    tracked = _spec()
    exact = _spec("tracked-cf2x-truth")
    for i in range(10):
        a, b = sample_run(tracked, i), sample_run(exact, i)
        assert {**a.scenario, "name": ""} == {**b.scenario, "name": ""}
        assert a.tracked in ("points", "poses") and b.tracked is None
        assert not a.noisy and not a.lidar


def test_the_tracker_covariance_reaches_the_margin():
    # The same draw with exact points has no uncertainty to add; through the tracker the
    # margin grows by each point's 3σ (the largest margin of the flight is larger).
    spec = _spec(sensor={"model": "tracked-points", "noise": 0.02, "dropout": 0.2, "rate": 20.0})
    exact = _spec(sensor={"model": "points"})
    (t_row,) = run_serial(spec, [1])
    (e_row,) = run_serial(exact, [1])
    assert np.isfinite(t_row["vehicle_margin_max"]) and np.isfinite(e_row["vehicle_margin_max"])
    assert t_row["vehicle_margin_max"] > e_row["vehicle_margin_max"]


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"mode": "kinematic"}, "sensor.model"),
        ({"sensor": {"model": "tracked-points", "velocity_noise": 0.1}}, "sensor.velocity_noise"),
        ({"sensor": {"model": "tracked-radar"}}, "sensor.model"),
    ],
)
def test_tracked_family_rules(change: dict, field: str):
    raw = dict(load_campaign("tracked-cf2x").raw)
    if "sensor" in change:
        raw["sensor"] = change["sensor"]
    else:
        raw.update(change)
    with pytest.raises(CampaignError) as exc:
        parse_campaign(raw)
    assert exc.value.field == field
