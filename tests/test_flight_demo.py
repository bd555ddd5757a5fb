"""``flightvf-demo`` end to end (shortened to half a lap): two processes, a run directory
with every promised file, a summary whose safety figures are the simulator's truth."""

from __future__ import annotations

import json

import pytest

from flightlab.demo import main, read_truth

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(240)]


def test_demo_writes_the_run_directory_and_a_truthful_summary(tmp_path, capsys):
    out = tmp_path / "demo"
    rc = main(["--out", str(out), "--laps", "0.5", "--gif-frames", "6", "--quiet"])
    cap = capsys.readouterr()
    text = cap.out
    assert rc == 0, text + cap.err
    for name in (
        "mission.toml", "trajectory.png", "margin.png", "field.png", "path_error.png",
        "scene_3d.png", "top_view.png", "safety.png", "animation.gif", "vehicle1.tlog",
        "summary.json", "commander/ticks.csv", "truth/truth.csv", "truth/truth.json",
    ):  # fmt: skip
        assert (out / name).stat().st_size > 100, name
    s = json.loads((out / "summary.json").read_text())
    truth, _ = read_truth(out / "truth")
    assert s["min_true_distance_m"] == truth["min_center_distance"]  # from the simulator
    assert s["collisions"] == truth["collisions"] == 0
    assert s["outcome"] == "completed (laps)" and s["laps"] >= 0.5
    assert s["landed_and_disarmed"] and s["setpoint_rate_hz"] > 20.0
    assert s["real_time_factor"] > 1.0  # faster than real time
    assert "min TRUE distance" in text and "collisions         0" in text
    # The tlog reads back with both directions in it.
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(out / "vehicle1.tlog"), dialect="ardupilotmega")
    seen = set()
    while (m := log.recv_match()) is not None:
        seen.add(m.get_type())
    assert {"HEARTBEAT", "ODOMETRY", "SET_POSITION_TARGET_LOCAL_NED"} <= seen


def test_demo_refuses_bad_arguments(capsys):
    assert main(["--laps", "0"]) == 2
