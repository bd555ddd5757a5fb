"""``flightvf-demo`` end to end (shortened to half a lap): two processes, a run directory
with every promised file, a summary whose safety figures are the simulator's truth."""

from __future__ import annotations

import json
from pathlib import Path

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
    # Strict lockstep while following: the simulator's counters reach the summary and
    # the report (how often and how long the world waited for the commander).
    lock = s["simulator_lockstep"]
    assert lock["strict_steps"] > 100 and lock["fallbacks"] == 0, lock
    assert s["simulator_guard"] is None and "lockstep stalls" in text
    # The tlog reads back with both directions in it.
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(out / "vehicle1.tlog"), dialect="ardupilotmega")
    seen = set()
    while (m := log.recv_match()) is not None:
        seen.add(m.get_type())
    assert {"HEARTBEAT", "ODOMETRY", "SET_POSITION_TARGET_LOCAL_NED"} <= seen


def test_demo_refuses_bad_arguments(capsys):
    assert main(["--laps", "0"]) == 2


def _one_line(capsys, *needles) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    for n in needles:
        assert n in err[0], err[0]
    return err[0]


@pytest.mark.parametrize(
    "argv, needles",
    [
        (["--scenario", "missing.toml"], ["--scenario", "missing.toml", "no such file"]),
        (["--scenario", "no-such-builtin"], ["--scenario", "no builtin scenario"]),
        (["--laps", "nan"], ["--laps", "nan"]),
        (["--laps", "inf"], ["--laps"]),
        (["--rate", "0"], ["--rate"]),
        (["--speed", "0"], ["--speed"]),
        (["--speed", "fast"], ["--speed", "'max'"]),
        (["--max-duration", "nan"], ["--max-duration"]),
        (["--wall-timeout", "-1"], ["--wall-timeout"]),
        (["--gif-frames", "1"], ["--gif-frames"]),
        (["--out", "/proc/no/such"], ["--out", "cannot create /proc/no/such"]),
        (["--out", "/etc/passwd"], ["--out", "not a directory"]),
    ],
)
def test_demo_bad_options_say_why_in_one_line(argv, needles, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    _one_line(capsys, *needles)
    assert not (tmp_path / "runs").exists()  # nothing started, nothing written


def test_demo_bad_scenario_file_names_file_line_field(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs").mkdir()
    text = Path(__file__).resolve().parents[1] / "flightvf/scenarios/paper-3d-dynamic.toml"
    bad = text.read_text().replace("duration = ", "duration = -", 1)
    (tmp_path / "runs" / "x.toml").write_text(bad)
    assert main(["--scenario", "runs/x.toml"]) == 2
    line = bad.splitlines().index(next(ln for ln in bad.splitlines() if "duration = -" in ln))
    _one_line(capsys, f"runs/x.toml:{line + 1}: duration: must be > 0")


def test_demo_mission_reads_from_any_directory(tmp_path, monkeypatch):
    """A relative --scenario is the shell user's; the mission the commander reads names it
    absolutely, so it loads from the project root (where the children run) too."""
    from bridge.mission import load_mission
    from flightlab.demo import build_parser, mission_text, obstacle_phrase, resolve_scenario

    monkeypatch.chdir(tmp_path)
    src = Path(__file__).resolve().parents[1] / "flightvf/scenarios/paper-3d-dynamic.toml"
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "x.toml").write_text(src.read_text().replace('"cube"', '"crate"'))
    ref, sc = resolve_scenario("runs/x.toml")
    assert Path(ref).is_absolute() and sc.obstacles[0].id == "crate"
    assert obstacle_phrase(sc) == "the box 'crate'"
    args = build_parser().parse_args(["--scenario", "runs/x.toml", "--out", "runs/d"])
    out = tmp_path / "runs" / "d"
    out.mkdir()
    (out / "mission.toml").write_text(mission_text(args, ref, sc))
    monkeypatch.chdir(Path(__file__).resolve().parents[1])
    m = load_mission(out / "mission.toml")
    assert m.scenario.obstacles[0].id == "crate" and m.laps == 2.0


def test_demo_clock_is_lockstep_by_default_and_said():
    from flightlab.demo import build_parser, clock_phrase

    args = build_parser().parse_args([])
    assert not args.free and clock_phrase(args).startswith("lockstep")
    free = build_parser().parse_args(["--free", "--speed", "max"])
    phrase = clock_phrase(free)
    assert "free-running at max" in phrase and "switches to lockstep" in phrase


def test_demo_terminal_has_no_status_line_off_a_tty(capsys):
    from flightlab.demo import _Terminal

    term = _Terminal(2.0, quiet=False)
    assert not term.live  # pytest's stdout is not a terminal
    term.status(1.0, "t=3.0 s")
    term.line("  commander: hello")
    term.close()
    assert capsys.readouterr().out == "  commander: hello\n"


def test_demo_free_at_max_speed_switches_to_lockstep_and_says_so(tmp_path, capsys):
    """--free --speed max: a simulator as fast as the CPU allows, faster than the commander
    can keep 25 Hz of vehicle time (issue 17 measured 337 missed ticks and a drop to
    AUTO.LOITER). The simulator's guard switches to lockstep and the report says so."""
    out = tmp_path / "demo-free"
    argv = ["--out", str(out), "--laps", "0.5", "--no-gif", "--quiet", "--free", "--speed", "max"]
    rc = main(argv)
    text = capsys.readouterr().out
    assert rc == 0, text
    s = json.loads((out / "summary.json").read_text())
    guard = s["simulator_guard"]
    assert guard is not None and guard["achieved_hz"] < 0.8 * guard["asked_hz"], s
    assert "switched to lockstep" in text, text
    assert s["simulator_lockstep"]["strict_steps"] > 100, s["simulator_lockstep"]
    assert s["collisions"] == 0 and s["landed_and_disarmed"], s


def test_a_commander_that_never_followed_gets_no_report(tmp_path):
    """The CI run where the commander lost OFFBOARD to a failsafe before its first tick
    crashed the report (min() of no ticks); now the demo says the commander never
    followed the field."""
    from bridge.logs import TICK_COLUMNS
    from flightlab.demo import _followed

    log = tmp_path / "commander"
    log.mkdir()
    assert not _followed(log)  # no ticks.csv at all
    (log / "ticks.csv").write_text(",".join(TICK_COLUMNS) + "\n")
    assert not _followed(log)  # the header only
    row = dict.fromkeys(TICK_COLUMNS, "0")
    row.update(mode="land", reason="")
    (log / "ticks.csv").write_text(
        ",".join(TICK_COLUMNS) + "\n" + ",".join(row[c] for c in TICK_COLUMNS) + "\n"
    )
    assert not _followed(log)  # landing rows only
    row["mode"] = "follow"
    with open(log / "ticks.csv", "a") as f:
        f.write(",".join(row[c] for c in TICK_COLUMNS) + "\n")
    assert _followed(log)
