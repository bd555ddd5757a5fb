"""Two and three quadrotors on one circle, some in opposite directions, flown by one
commander process with one joint configuration-space field (flightvf.multirobot), each
vehicle on its own MAVLink link: no pair ever closer than the separation rho, no contact,
by the simulator's ground truth (centre-to-centre and body-to-body, every physics step).
The quadrotors lag F; the vehicle margin, evaluated in configuration space
(flightvf.joint_loop), covers the lag."""

from __future__ import annotations

import math

import pytest

from tests.flight_harness import fly, truth_min

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(240)]

RHO = 0.3  # m, the mission's separation

SCENARIO = (
    'name = "open-circle"\ndimension = 2\naltitude = 1.0\nduration = 30.0\n'
    'start = [0.2, -0.3]\n[curve]\nkind = "circle"\nradius = 1.0\n[params]\nv_r = 0.8\n'
)


def _mission(k: int, reverse: list[bool]) -> str:
    body = f"""
    scenario = "{{scenario}}"
    duration = 8.0
    [obstacles]
    source = "none"
    [link]
    state_timeout = 1.0
    [multirobot]
    separation = {RHO}
    """
    for i in range(k):
        body += f"""
    [[vehicles]]
    system_id = {i + 1}
    connect = "udpin:127.0.0.1:{{port{i}}}"
    reverse = {str(reverse[i]).lower()}
    phase = {2.0 * math.pi * i / k}
    """
    return body


@pytest.mark.parametrize(
    "k,reverse",
    [(2, [False, True]), pytest.param(3, [False, True, False], marks=pytest.mark.slow)],
    ids=["two", "three"],
)
def test_vehicles_in_opposite_directions_keep_the_separation(tmp_path, k, reverse):
    scenario = tmp_path / "open-circle.toml"
    scenario.write_text(SCENARIO)
    mission = _mission(k, reverse).replace("{scenario}", str(scenario))
    res = fly(tmp_path, str(scenario), mission, vehicles=k, lockstep=True)
    assert res.rc == 0, res.text
    assert [v["system_id"] for v in res.summary["vehicles"]] == list(range(1, k + 1))
    assert all(v["setpoints_sent"] > 100 for v in res.summary["vehicles"])
    t = res.truth
    assert len(t["pairs"]) == k * (k - 1) // 2
    print({tuple(p["vehicles"]): p["min_center_distance"] for p in t["pairs"]})
    assert truth_min(t, "min_pair_center_distance") >= RHO, t["pairs"]
    assert truth_min(t, "min_pair_body_distance") > 0.0, t["pairs"]
    assert t["collisions"] == 0, t["collision_events"]
    # They did travel: each vehicle covered most of a lap's worth of arc.
    c = res.truth_cols
    for i in range(k):
        x, y = c[f"v{i}_x"], c[f"v{i}_y"]
        path = sum(math.hypot(x[j + 1] - x[j], y[j + 1] - y[j]) for j in range(len(x) - 1))
        assert path > 2.5, (i, path)  # 8 s at 0.8 m/s is 6.4 m; swerves take some of it
    for v in res.sim_stats["vehicles"]:
        assert not v["armed"]
