"""The commander against the real simulator process over loopback MAVLink.

Each test starts ``python -m sim.sitl.cli`` (tests/sitl_process.py, free ports, faster
than real time) and ``python -m bridge.cli`` as separate processes, and checks what the
commander logged and what the simulator reports at exit (armed, mode, position).
"""

from __future__ import annotations

import json
import signal
import textwrap
import time
from pathlib import Path

import pytest

from tests.flight_harness import CommanderProcess
from tests.sitl_process import SitlProcess, free_udp_ports
from tests.udp_proxy import UdpProxy

pytestmark = pytest.mark.sitl

SPEED = 4.0
RATE = 25.0  # Hz of vehicle time: 100 setpoints per wall second at 4x
# The machine is shared: a stall of 0.1 s wall is 0.4 s of vehicle time here, so the
# flights allow 1 s of state age before holding (the staleness test uses a real outage).
LINK = "[link]\nstate_timeout = 1.0\n"


def _commander(mission: Path, port: int, log_dir: Path, *extra: str) -> CommanderProcess:
    """The commander as a process at this file's RATE; stdout collected line by line."""
    return CommanderProcess(mission, port, log_dir, RATE, *extra)


OPEN = (
    'name = "open-circle"\ndimension = 2\naltitude = 1.0\nduration = 30.0\n'
    'start = [0.2, -0.3]\n[curve]\nkind = "circle"\nradius = 1.0\n[params]\nv_r = 0.8\n'
)


def _open_scenario(tmp_path: Path) -> Path:
    """A circle with no obstacles at all (the paper's have bodies one may land on)."""
    p = tmp_path / "open.toml"
    p.write_text(OPEN)
    return p


def _mission(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "mission.toml"
    p.write_text(textwrap.dedent(body).lstrip())
    return p


def _summary(log_dir: Path) -> dict:
    return json.loads((log_dir / "summary.json").read_text())


def _ticks(log_dir: Path) -> list[dict]:
    import csv

    with open(log_dir / "ticks.csv", newline="") as f:
        return list(csv.DictReader(f))


def _fly(tmp_path, scenario, mission_body, *, sim_args=(), cmd_args=(), during=None, timeout=60):
    mission = _mission(tmp_path, mission_body)
    log_dir = tmp_path / "run"
    port = free_udp_ports(1)[0]
    with SitlProcess(
        scenario, speed=SPEED, connect=False, api_ports=[port], args=list(sim_args),
        wall_timeout=120,
    ) as sitl:  # fmt: skip
        cmd = _commander(mission, port, log_dir, *cmd_args)
        try:
            if during is not None:
                during(cmd, sitl)
            rc = cmd.wait(timeout)
        finally:
            cmd.kill()
        sitl.stop()
    return rc, cmd, log_dir, sitl.exit_stats


def _no_contact(truth_dir: Path) -> dict:
    """The simulator's ground truth (--truth-dir): no contact while armed."""
    truth = json.loads((truth_dir / "truth.json").read_text())
    assert truth["collisions"] == 0, truth["collision_events"]
    return truth


def _landed(stats: dict) -> None:
    v = stats["vehicles"][0]
    assert not v["armed"], stats
    assert -v["pos_ned"][2] < 0.2, stats  # on the ground


def test_static_scenario_full_flight(tmp_path):
    rc, cmd, log_dir, stats = _fly(
        tmp_path,
        "paper-2d-static",
        """
        scenario = "paper-2d-static"
        altitude = 1.0
        takeoff_altitude = 1.0
        duration = 7.0
        accel_feedforward = true
        [obstacles]
        source = "mavlink"
        use = "points"
        """
        + LINK,
        sim_args=["--point-rate", "5"],
    )
    assert rc == 0, cmd.text
    s = _summary(log_dir)
    assert s["outcome"] == "completed (duration)" and s["vehicles"][0]["flavour"] == "px4"
    for step in (
        "arming",
        "taking off",
        "switching to OFFBOARD",
        "following",
        "landed and disarmed",
    ):
        assert step in cmd.text, (step, cmd.text)
    rows = [r for r in _ticks(log_dir) if r["mode"] == "follow"]
    assert len(rows) > 50 and s["field_errors"] == 0
    assert s["obstacles"]["point_messages"] > 100
    # It met the obstacle (the obstacle field took over: Θ < 1) and kept its distance:
    # B >= 0 holds for ṗ = F exactly; a quadrotor lags F, so allow half the margin λ.
    assert min(float(r["Theta"]) for r in rows) < 1.0
    assert s["min_smooth_distance"] > 0.05
    # Flown at the 2-D mission's altitude.
    z = [float(r["pz"]) for r in rows[len(rows) // 2 :]]
    assert abs(sum(z) / len(z) - 1.0) < 0.15
    _landed(stats)
    # The .tlog reads back with pymavlink and has both directions.
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(log_dir / "vehicle1.tlog"), dialect="ardupilotmega")
    seen = set()
    while (m := log.recv_match()) is not None:
        seen.add(m.get_type())
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "SET_POSITION_TARGET_LOCAL_NED"} <= seen


def test_dynamic_scenario_full_flight_and_plot(tmp_path):
    rc, cmd, log_dir, stats = _fly(
        tmp_path,
        "paper-3d-dynamic",
        """
        scenario = "paper-3d-dynamic"
        takeoff_altitude = 1.0
        duration = 9.0
        accel_feedforward = true
        [obstacles]
        source = "mavlink"
        use = "poses"
        """
        + LINK,
        sim_args=["--no-points"],
    )
    assert rc == 0, cmd.text
    s = _summary(log_dir)
    assert s["outcome"] == "completed (duration)"
    assert s["obstacles"]["accepted"] > 20 and s["obstacles"]["point_messages"] == 0
    rows = [r for r in _ticks(log_dir) if r["mode"] == "follow"]
    assert min(float(r["Theta"]) for r in rows) < 1.0  # avoided the moving cube
    assert s["min_smooth_distance"] > 0.05 and s["laps"] > 0.5
    _landed(stats)
    from bridge.plot import main as plot_main

    assert plot_main([str(log_dir)]) == 0
    for name in ("trajectory.png", "margin.png", "field.png", "path_error.png"):
        assert (log_dir / name).stat().st_size > 5000


def test_ardupilot_personality(tmp_path):
    rc, cmd, log_dir, stats = _fly(
        tmp_path,
        "paper-2d-static",
        """
        scenario = "paper-2d-static"
        duration = 4.0
        [obstacles]
        source = "static"
        """
        + LINK,
        # The bodies stay in the world (only their observations stop): the commander
        # knows them as a static list, and the ground truth shows it kept off them.
        sim_args=[
            "--autopilot",
            "ardupilot",
            "--no-obstacles",
            "--truth-dir",
            str(tmp_path / "truth"),
        ],
    )
    assert rc == 0, cmd.text
    _no_contact(tmp_path / "truth")
    s = _summary(log_dir)
    assert s["vehicles"][0]["flavour"] == "ardupilot"
    assert "switching to GUIDED" in cmd.text and "OFFBOARD" not in cmd.text
    assert s["outcome"] == "completed (duration)" and s["ticks"] > 30
    _landed(stats)


def test_vehicle_refusing_to_arm(tmp_path):
    rc, cmd, log_dir, stats = _fly(
        tmp_path,
        "paper-2d-static",
        """
        scenario = "paper-2d-static"
        duration = 4.0
        [obstacles]
        source = "none"
        [link]
        ready_timeout = 1.5
        """,
        sim_args=["--ready-time", "100000", "--no-obstacles"],
        timeout=40,
    )
    assert rc == 4, cmd.text
    refused = [ln for ln in cmd.lines if "REFUSED" in ln]
    # PX4 answers TEMPORARILY_REJECTED (retried, then given up) with its reason as STATUSTEXT.
    assert refused and "arm: vehicle refused MAV_CMD_COMPONENT_ARM_DISARM" in refused[0], cmd.text
    assert "REJECTED" in refused[0] or "DENIED" in refused[0]
    assert "vehicle says: 'Arming denied" in refused[0]
    s = _summary(log_dir)
    assert s["exit_code"] == 4 and s["outcome"].startswith("refused") and s["ticks"] == 0
    assert not stats["vehicles"][0]["armed"]


def test_state_staleness_holds_then_resumes(tmp_path):
    """A 0.6 s (wall) outage between vehicle and commander: hold, then resume.

    Flown on the obstacle-free circle: a paper scenario with ``--no-obstacles`` keeps its
    bodies in the world (only the observations stop), so the vehicle would fly into them.
    """
    scenario = _open_scenario(tmp_path)
    mission = _mission(
        tmp_path,
        f"""
        scenario = "{scenario}"
        duration = 12.0
        [link]
        state_timeout = 1.0
        """,
    )
    log_dir = tmp_path / "run"
    sim_port, cmd_port = free_udp_ports(2)
    # 2.4 s of vehicle time without setpoints is more than PX4's COM_OF_LOSS_T (1 s): the
    # vehicle's failsafe parks it in AUTO.LOITER, and the commander must re-engage OFFBOARD.
    truth_dir = tmp_path / "truth"
    sim_args = ["--truth-dir", str(truth_dir)]
    with (
        UdpProxy(sim_port, cmd_port) as proxy,
        SitlProcess(str(scenario), speed=SPEED, connect=False, api_ports=[sim_port],
                    args=sim_args, wall_timeout=120) as sitl,
    ):  # fmt: skip
        cmd = _commander(mission, cmd_port, log_dir)
        try:
            assert cmd.wait_for("following the field", 30), cmd.text
            time.sleep(0.4)
            proxy.outage(0.6)  # 2.4 s of vehicle time
            assert cmd.wait_for("HOLD:", 5), cmd.text
            assert cmd.wait_for("RESUME", 5), cmd.text
            rc = cmd.wait(40)
        finally:
            cmd.kill()
        sitl.stop()
    assert rc == 0, cmd.text
    assert _summary(log_dir)["outcome"] == "completed (duration)", cmd.text
    if "Failsafe" in cmd.text:
        assert "re-entering OFFBOARD" in cmd.text and "back in OFFBOARD" in cmd.text, cmd.text
    hold = next(ln for ln in cmd.lines if "HOLD:" in ln)
    assert "state is" in hold and "zero velocity" in hold
    s = _summary(log_dir)
    assert s["holds"] >= 1 and s["holds_by_kind"].get("state", 0) >= 1
    rows = _ticks(log_dir)
    held = [r for r in rows if r["mode"] == "hold"]
    assert held and all(float(r["cmd_vx"]) == float(r["cmd_vy"]) == 0.0 for r in held)
    after = rows.index(held[-1])
    assert any(r["mode"] == "follow" for r in rows[after:])  # resumed
    _landed(sitl.exit_stats)
    assert _no_contact(truth_dir)["obstacles"] == []  # nothing in the world to meet


def test_sigint_mid_flight_lands(tmp_path):
    def interrupt(cmd, sitl):
        assert cmd.wait_for("following the field", 30), cmd.text
        time.sleep(0.5)
        cmd.proc.send_signal(signal.SIGINT)

    scenario = _open_scenario(tmp_path)
    rc, cmd, log_dir, stats = _fly(
        tmp_path,
        str(scenario),
        f"""
        scenario = "{scenario}"
        duration = 300.0
        """
        + LINK,
        during=interrupt,
    )
    assert rc == 0, cmd.text
    s = _summary(log_dir)
    assert s["outcome"] == "interrupted (SIGINT)" and s["follow_vehicle_s"] < 60
    assert "SIGINT: ending the mission, landing" in cmd.text and "landed and disarmed" in cmd.text
    _landed(stats)


def test_two_vehicles_one_joint_field(tmp_path):
    """Two quadrotors on one circle in opposite directions, one configuration-space field."""
    import collections
    import math

    scenario = _open_scenario(tmp_path)
    p1, p2 = free_udp_ports(2)
    mission = _mission(
        tmp_path,
        f"""
        scenario = "{scenario}"
        duration = 8.0
        accel_feedforward = true
        [obstacles]
        source = "none"
        [multirobot]
        separation = 0.3
        [[vehicles]]
        system_id = 1
        connect = "udpin:127.0.0.1:{p1}"
        [[vehicles]]
        system_id = 2
        connect = "udpin:127.0.0.1:{p2}"
        reverse = true
        phase = 3.141592653589793
        """
        + LINK,
    )
    log_dir = tmp_path / "run"
    sim = dict(vehicles=2, speed=SPEED, connect=False, api_ports=[p1, p2], wall_timeout=120)
    with SitlProcess(str(scenario), args=["--no-obstacles"], **sim) as sitl:
        cmd = _commander(mission, p1, log_dir)  # --connect unused: each vehicle has its own
        try:
            rc = cmd.wait(60)
        finally:
            cmd.kill()
        sitl.stop()
    assert rc == 0, cmd.text
    s = _summary(log_dir)
    assert [v["system_id"] for v in s["vehicles"]] == [1, 2]
    assert all(v["setpoints_sent"] > 50 for v in s["vehicles"])
    by_t = collections.defaultdict(dict)
    for r in _ticks(log_dir):
        by_t[r["t"]][r["vehicle"]] = r
    gaps = [
        math.hypot(
            float(v["1"]["px"]) - float(v["2"]["px"]), float(v["1"]["py"]) - float(v["2"]["py"])
        )
        for v in by_t.values()
        if "1" in v and "2" in v and v["1"]["mode"] == "follow"
    ]
    assert len(gaps) > 50
    # rho holds for ṗ = F; the quadrotors lag F (the joint field drives them to B = 0).
    assert min(gaps) > 0.3 * 0.85
    assert max(gaps) > 1.5  # they did get round the circle, apart
    for v in sitl.exit_stats["vehicles"]:
        assert not v["armed"]


def test_signing_key_required_and_accepted(tmp_path):
    """A vehicle requiring MAVLink 2 signing: without the key nothing moves; with it, it flies."""
    scenario = _open_scenario(tmp_path)
    mission = _mission(
        tmp_path, f'scenario = "{scenario}"\nduration = 2.0\n[link]\nheartbeat_timeout = 10.0\n'
    )
    port = free_udp_ports(1)[0]
    with SitlProcess(str(scenario), speed=SPEED, connect=False, api_ports=[port],
                     signing_passphrase="s3cret", wall_timeout=120) as sitl:  # fmt: skip
        bare = _commander(mission, port, tmp_path / "bare")
        try:
            assert bare.wait(40) == 4, bare.text
        finally:
            bare.kill()
        assert "no COMMAND_ACK for MAV_CMD_COMPONENT_ARM_DISARM" in bare.text
        signed = _commander(mission, port, tmp_path / "signed", "--signing-key", "s3cret")
        try:
            rc = signed.wait(60)
        finally:
            signed.kill()
        sitl.stop()
    assert rc == 0, signed.text
    assert _summary(tmp_path / "signed")["outcome"] == "completed (duration)"
    sig = sitl.exit_stats["vehicles"][0]["links"]["api0"]["signing"]
    assert sig["rejected_unsigned"] > 0 and sig["accepted_signed"] > 50
    _landed(sitl.exit_stats)


def test_strict_lockstep_world_moves_only_with_our_setpoints(tmp_path):
    """--lockstep with no free-running fallback: the commander's own streams drive the clock."""
    scenario = _open_scenario(tmp_path)
    rc, cmd, log_dir, stats = _fly(
        tmp_path,
        str(scenario),
        f'scenario = "{scenario}"\nduration = 3.0\n' + LINK,
        sim_args=["--lockstep", "--lockstep-dt", "0.04", "--lockstep-timeout", "60"],
    )
    assert rc == 0, cmd.text
    s = _summary(log_dir)
    assert s["outcome"] == "completed (duration)" and s["ticks"] >= 60
    _landed(stats)
