"""Mission files: the shipped ones load; a bad one names the field and the line."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from bridge.mission import MissionError, line_index, load_mission, loads_mission

MISSIONS = sorted((Path(__file__).resolve().parents[1] / "bridge" / "missions").glob("*.toml"))


def _err(text: str) -> MissionError:
    with pytest.raises(MissionError) as info:
        loads_mission(textwrap.dedent(text).lstrip(), "m.toml")
    return info.value


def test_shipped_missions_load():
    assert len(MISSIONS) >= 4
    for path in MISSIONS:
        m = load_mission(path)
        assert m.dimension in (2, 3)
        assert m.duration is not None or m.laps is not None
        assert m.vehicles and all(v.system_id >= 1 for v in m.vehicles)


def test_overrides_are_applied():
    m = loads_mission(
        textwrap.dedent(
            """
            scenario = "paper-3d-dynamic"
            laps = 1.5
            [params]
            k_B = 12.0
            [curve]
            kind = "circle"
            radius = 1.3
            center = [0.0, 0.0, 1.0]
            [obstacles]
            source = "static"
            """
        ),
        "m.toml",
    )
    assert m.params.k_B == 12.0 and m.params.h == 0.2  # merged, the rest from the scenario
    p = m.curve.value(0.0, 0.0)
    assert np.isclose(np.linalg.norm(p[:2]), 1.3) and np.isclose(p[2], 1.0)
    assert m.laps == 1.5 and m.obstacle_source == "static"
    assert [o.id for o in m.static_obstacles] == ["cube"]


def test_wrong_type_names_field_and_line():
    e = _err(
        """
        scenario = "paper-2d-static"
        duration = 10.0

        takeoff_altitude = "high"
        """
    )
    assert e.field == "takeoff_altitude" and e.line == 4
    assert "m.toml:4: takeoff_altitude" in str(e) and "number" in str(e)


def test_unknown_key_in_a_table():
    e = _err(
        """
        scenario = "paper-2d-static"
        [link]
        state_timeout = 0.2
        heartbeat_timout = 3.0
        """
    )
    assert e.field == "link.heartbeat_timout" and e.line == 4 and "unknown key" in e.rule


def test_bad_param_reported_in_the_mission_not_the_scenario():
    e = _err(
        """
        scenario = "paper-3d-dynamic"
        [params]
        v_r = 1.0
        h = -0.2
        """
    )
    assert e.field == "params.h" and e.line == 4


def test_bad_vehicle_curve_names_the_vehicle():
    e = _err(
        """
        scenario = "paper-2d-static"
        [[vehicles]]
        system_id = 1
        connect = "udpin:127.0.0.1:14540"
        [[vehicles]]
        system_id = 2
        connect = "udpin:127.0.0.1:14541"
        curve = { kind = "circle", radius = -1.0 }
        """
    )
    assert e.field == "vehicles[1].curve.radius" and e.line == 8


def test_duplicate_vehicle_ids():
    e = _err(
        """
        scenario = "paper-2d-static"
        [[vehicles]]
        system_id = 3
        [[vehicles]]
        system_id = 3
        """
    )
    assert e.field == "vehicles[1].system_id" and e.line == 5


def test_static_obstacle_list_errors_point_into_the_mission():
    e = _err(
        """
        scenario = "paper-2d-static"
        [obstacles]
        source = "static"
        [[obstacles.list]]
        id = "a"
        shape = "sphere"
        radius = 0.2
        [[obstacles.list]]
        id = "b"
        shape = "sphere"
        radius = 0.2
        [obstacles.list.motion]
        offset = [1.0, 2.0, 3.0]
        """
    )
    assert e.field == "obstacles.list[1].motion.offset" and e.line == 13


def test_geofence_and_timeouts_are_checked():
    e = _err(
        """
        scenario = "paper-2d-static"
        [geofence]
        min = [-1, -1, 0]
        max = [1, -2, 2]
        """
    )
    assert e.field == "geofence.max" and e.line == 4
    e = _err(
        """
        scenario = "paper-2d-static"
        [obstacles]
        coast_after = 1.0
        hold_after = 0.5
        """
    )
    assert e.field == "obstacles.hold_after" and e.line == 4


def test_missing_and_unknown_scenario():
    assert _err('name = "x"\n').field == "scenario"
    e = _err('scenario = "no-such-scenario"\n')
    assert e.field == "scenario" and e.line == 1 and "no-such-scenario" in e.rule


def test_toml_syntax_error_has_a_line():
    e = _err(
        """
        scenario = "paper-2d-static"
        duration = = 3
        """
    )
    assert e.line == 2 and "TOML" in e.rule


def test_line_index_of_nested_arrays_and_inline_tables():
    idx = line_index(
        textwrap.dedent(
            """
            a = 1
            [[v]]
            x = 1
            [[v]]
            c = { kind = "circle", radius = 2 }
            [v.sub]
            y = 2
            """
        )
    )
    assert idx["a"] == 2 and idx["v[0].x"] == 4
    assert idx["v[1].c.radius"] == 6 and idx["v[1].sub.y"] == 8


def test_cli_reports_bad_mission_with_exit_code_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('scenario = "paper-2d-static"\n[link]\nstate_timeout = -1.0\n')
    proc = subprocess.run(
        [sys.executable, "-m", "bridge.cli", str(bad), "--connect", "udpin:127.0.0.1:0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert f"{bad}:3: link.state_timeout" in proc.stderr and "> 0" in proc.stderr


def test_landing_table_defaults_and_errors():
    m = loads_mission('scenario = "paper-2d-dynamic"\n')
    assert m.landing_method == "safe" and m.clear_timeout == 20.0
    m = loads_mission(
        'scenario = "paper-2d-dynamic"\n[landing]\nmethod = "direct"\nclear_timeout = 5\n'
        "descent_speed = 0.3\nhandover_height = 0.4\nhorizon = 1.0\n"
    )
    assert (m.landing_method, m.clear_timeout, m.descent_speed) == ("direct", 5.0, 0.3)
    assert (m.handover_height, m.landing_horizon) == (0.4, 1.0)
    e = _err('scenario = "paper-2d-dynamic"\n[landing]\nclear_timeout = -1.0\n')
    assert (e.field, e.line) == ("landing.clear_timeout", 3) and ">= 0" in e.rule
    e = _err('scenario = "paper-2d-dynamic"\n[landing]\nmethod = "fast"\n')
    assert e.field == "landing.method" and "safe, direct" in e.rule
    e = _err('scenario = "paper-2d-dynamic"\n[landing]\ndescent_sped = 1.0\n')
    assert e.field == "landing.descent_sped" and "unknown key" in e.rule


def test_max_speed_is_bounded_by_the_airframe_limit():
    e = _err(
        """
        scenario = "paper-2d-static"
        max_speed = 1e9
        """
    )
    assert e.field == "max_speed" and e.line == 2
    assert "<= 20 m/s" in e.rule and "airframe" in e.rule
    assert str(e).startswith("m.toml:2: max_speed: must be <= 20 m/s")
    ok = loads_mission('scenario = "paper-2d-static"\nmax_speed = 20.0\n', "m.toml")
    assert ok.max_speed == 20.0


def test_defaults_come_from_the_dataclass():
    import dataclasses

    from bridge.mission import Mission

    m = loads_mission('scenario = "paper-2d-static"\n', "m.toml")
    for f in dataclasses.fields(Mission):
        if f.name in ("accel_feedforward", "state_timeout", "coast_after", "landing_horizon"):
            assert getattr(m, f.name) == f.default
    assert m.accel_feedforward is True


def test_missing_file_says_why(tmp_path):
    with pytest.raises(MissionError, match="no such file"):
        load_mission(tmp_path / "nope.toml")


@pytest.mark.parametrize(
    "extra, needles",
    [
        (["--duration", "nan"], ["--duration", "nan"]),
        (["--duration", "-1"], ["--duration"]),
        (["--rate", "inf"], ["--rate"]),
        (["--connect", "bogus:thing"], ["--connect", "udpin:HOST:PORT", "bogus:thing"]),
        (["--connect", "udpin:127.0.0.1:99999"], ["--connect", "port", "99999"]),
        (["--connect", "udpout:127.0.0.1:0"], ["--connect", "[1, 65535]"]),
    ],
)
def test_cli_bad_options_are_usage_errors(extra, needles):
    proc = subprocess.run(
        [sys.executable, "-m", "bridge.cli", "paper-3d-dynamic", *extra],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stdout + proc.stderr
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in proc.stderr, proc.stderr
    for n in needles:
        assert n in err[0], err[0]


def test_connection_strings():
    from bridge.mission import connection_error

    good = ["udpin:0.0.0.0:14540", "udpin:127.0.0.1:0", "udpout:10.0.0.2:14550"]
    good += ["tcp:127.0.0.1:5760", "/dev/ttyACM0", "/dev/ttyUSB0,57600", "COM3,115200"]
    for ok in good:
        assert connection_error(ok) is None, ok
    bad_ones = ["bogus:thing", "udpin:127.0.0.1:99999", "udpin::14540", "udpin:14540", ""]
    bad_ones += ["tcp:127.0.0.1:0", "/dev/ttyACM0,fast"]
    for bad in bad_ones:
        assert connection_error(bad), bad


def test_vehicle_connect_is_checked_with_its_line():
    e = _err(
        """
        scenario = "paper-2d-static"
        [[vehicles]]
        connect = "udpin:127.0.0.1:70000"
        """
    )
    assert e.field == "vehicles[0].connect" and e.line == 3 and "65535" in e.rule


def test_unreadable_scenario_file_is_named(tmp_path):
    (tmp_path / "sc.toml").write_bytes(b"\xff\xfe bad")
    (tmp_path / "m.toml").write_text('scenario = "sc.toml"\n')
    with pytest.raises(MissionError) as info:
        load_mission(tmp_path / "m.toml")
    assert info.value.field == "scenario" and info.value.line == 1
    assert "cannot read 'sc.toml'" in info.value.rule


def test_obstacle_feedforward_switch():
    """The ablation switch: on by default, a boolean, named in its error."""
    assert loads_mission('scenario = "paper-2d-dynamic"\n').obstacle_feedforward is True
    m = loads_mission('scenario = "paper-2d-dynamic"\n[obstacles]\nfeedforward = false\n')
    assert m.obstacle_feedforward is False
    e = _err('scenario = "paper-2d-dynamic"\n[obstacles]\nfeedforward = "no"\n')
    assert (e.field, e.line) == ("obstacles.feedforward", 3) and "true or false" in e.rule
