"""Faults injected into real flights (simulator + commander processes over loopback),
judged by the simulator's ground truth (sim/sitl/truth.py):

- the commander killed mid-flight: the vehicle's offboard failsafe holds, then lands;
- a 1 s (vehicle time) link outage: the commander holds, then resumes, still safe;
- 20 % packet loss and 50 ms jitter both ways (tests/udp_proxy.py): still safe;
- obstacle poses with measurement noise and 20 % dropouts, velocities from the
  commander's tracker: still safe;
- signing on: a client without the key cannot arm, switch, land or push the vehicle.

These run free (``--speed``), not lockstep: the faults are in wall time.
"""

from __future__ import annotations

import random
import re
import signal
import time

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.flight_harness import fly

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(240)]

MARGIN = 0.05  # m beyond the vehicle radius, as in test_flight_scenarios.py
PASSPHRASE = "flightvf flight test key"

MISSION = """
scenario = "{scenario}"
takeoff_altitude = 1.0
duration = {duration}
accel_feedforward = true
[obstacles]
source = "{source}"
use = "poses"
[link]
state_timeout = {state_timeout}
"""


def _mission(scenario, duration, source="mavlink", state_timeout=0.5):
    return MISSION.format(
        scenario=scenario, duration=duration, source=source, state_timeout=state_timeout
    )


def _open_circle(tmp_path):
    """A unit circle at 1 m and nothing in the way (a scenario file)."""
    path = tmp_path / "open-circle.toml"
    path.write_text(
        'name = "open-circle"\ndimension = 2\naltitude = 1.0\nduration = 30.0\n'
        'start = [0.2, -0.3]\n[curve]\nkind = "circle"\nradius = 1.0\n[params]\nv_r = 1.0\n'
    )
    return path


def _safe(res) -> None:
    """Ground truth while following: no contact, centre >= radius + MARGIN from obstacles."""
    f = res.follow_safety()
    assert f["collisions"] == 0, f["events"]
    assert f["min_center"] >= float(res.truth["vehicle_radius"]) + MARGIN, f
    assert f["min_body"] > 0.0, f
    print(res.summary.get("mission"), f)


def _offboard_loss(res) -> tuple[float, float]:
    """(last setpoint, failsafe) vehicle times of the simulator's offboard-loss record."""
    text = (res.log_dir.parent / "sim.log").read_text()
    m = re.search(r"offboard lost at t=([0-9.]+) s: last setpoint at t=([0-9.]+) s", text)
    assert m, text[-2000:]
    return float(m.group(2)), float(m.group(1))


def _landed(res) -> None:
    v = res.sim_stats["vehicles"][0]
    assert not v["armed"] and -v["pos_ned"][2] < 0.2, res.sim_stats
    assert res.truth_cols["v0_armed"][-1] == 0.0


def test_commander_killed_mid_flight_vehicle_holds_then_lands(tmp_path):
    """SIGKILL, no goodbye: after COM_OF_LOSS_T (1 s) without setpoints PX4 holds position,
    after COM_FAIL_ACT_T (2 s here) more it lands and disarms."""
    state = {}

    def kill(f):
        assert f.commander.wait_for("following the field", 60), f.commander.text
        time.sleep(1.0)
        f.commander.proc.send_signal(signal.SIGKILL)
        f.commander.proc.wait(5)
        state["killed_wall"] = time.monotonic()
        # Listen where the commander listened: the vehicle still reports there.
        mon = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{f.cmd_ports[0]}", source_system=250, dialect="ardupilotmega"
        )
        try:
            deadline = time.monotonic() + 30.0
            while time.monotonic() < deadline:
                hb = mon.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
                if hb is not None and hb.get_srcSystem() == 1:
                    if not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
                        state["disarmed"] = True
                        break
        finally:
            mon.close()
        time.sleep(0.3)

    res = fly(
        tmp_path,
        str(_open_circle(tmp_path)),
        _mission(str(_open_circle(tmp_path)), 300.0, source="none"),
        sim_args=["--param", "COM_FAIL_ACT_T=2"],
        during=kill,
        timeout=10,
    )
    assert res.rc == -signal.SIGKILL
    assert state.get("disarmed"), "the vehicle never disarmed after the commander died"
    c = res.truth_cols
    # The last setpoint the vehicle received, by its own clock, as the simulator logs it
    # when the failsafe fires. Not the commander's ticks.csv: SIGKILL loses the rows it had
    # not flushed, and the time read from them came early (1.604 s to the hold, once).
    t_kill, t_fired = _offboard_loss(res)
    mode = c["v0_mode"]
    after = c["t"] > t_kill
    hold = np.flatnonzero(after & (mode == "hold"))
    land = np.flatnonzero(after & (mode == "land"))
    assert hold.size and land.size, list(zip(c["t"][after][::10], mode[after][::10]))
    t_hold, t_land = c["t"][hold[0]], c["t"][land[0]]
    assert 0.5 <= t_hold - t_kill <= 1.6, (t_kill, t_hold)  # COM_OF_LOSS_T = 1 s
    assert abs(t_hold - t_fired) <= 0.1, (t_fired, t_hold)  # truth shows the hold it logged
    assert 1.5 <= t_land - t_hold <= 2.6, (t_hold, t_land)  # COM_FAIL_ACT_T = 2 s
    # It held: within 0.5 m of where the hold began (flying on at ~1 m/s would have
    # covered 2 m), at flight height.
    held = (c["t"] >= t_hold) & (c["t"] < t_land)
    xy = np.column_stack([c["v0_x"][held], c["v0_y"][held]])
    assert held.sum() > 10 and np.max(np.linalg.norm(xy - xy[0], axis=1)) < 0.5
    assert np.min(c["v0_z"][held]) > 0.7
    _landed(res)
    assert res.truth["collisions"] == 0


def test_one_second_link_outage_commander_holds_and_resumes_safely(tmp_path):
    """All traffic both ways cut for 1 s of vehicle time (0.5 s wall at 2x) on the static
    scenario (both obstacles met in the lap): the commander's state goes stale -> it
    holds; data back -> it resumes, and still keeps its distance."""
    speed = 2.0

    def outage(f):
        assert f.commander.wait_for("following the field", 60), f.commander.text
        time.sleep(2.0)
        f.proxies[0].outage(1.0 / speed)
        assert f.commander.wait_for("HOLD:", 10), f.commander.text
        assert f.commander.wait_for("RESUME", 10), f.commander.text

    res = fly(
        tmp_path,
        "paper-2d-static",
        _mission("paper-2d-static", 9.0, state_timeout=0.3),
        speed=speed,
        proxy=dict(seed=1),
        sim_args=["--param", "COM_OF_LOSS_T=1.5"],
        during=outage,
    )
    assert res.rc == 0, res.text
    s = res.summary
    assert s["outcome"] == "completed (duration)", s
    assert s["holds_by_kind"].get("state", 0) >= 1
    assert 0.3 <= s["hold_s"] <= 2.0, s["hold_s"]
    assert res.proxy_stats[0].dropped_outage > 10
    held = [r for r in res.ticks if r["mode"] == "hold"]
    assert all(float(r["cmd_vx"]) == float(r["cmd_vy"]) == 0.0 for r in held)
    last_hold = res.ticks.index(held[-1])
    assert sum(r["mode"] == "follow" for r in res.ticks[last_hold:]) > 50  # resumed
    assert min(float(r["Theta"]) for r in res.follow_rows()) < 1.0  # met an obstacle
    _safe(res)
    _landed(res)


def test_packet_loss_and_jitter_still_safe(tmp_path):
    """20 % of datagrams lost and up to 50 ms (wall) of jitter, both directions."""
    res = fly(
        tmp_path,
        "paper-3d-dynamic",
        _mission("paper-3d-dynamic", 10.0),
        speed=2.0,
        proxy=dict(loss=0.2, jitter=0.05, seed=7),
    )
    assert res.rc == 0, res.text
    assert res.summary["outcome"] == "completed (duration)", res.summary
    ps = res.proxy_stats[0]
    lost = ps.dropped_loss / (ps.dropped_loss + ps.forwarded)
    assert 0.15 < lost < 0.25, ps
    assert min(float(r["Theta"]) for r in res.follow_rows()) < 1.0  # it met the cube
    _safe(res)
    _landed(res)


class _LoseHeartbeatsAfter:
    """Proxy transform: once the commander asks for OFFBOARD (DO_SET_MODE, main mode 6),
    the vehicle's next ``n`` HEARTBEATs are lost; everything else passes byte for byte.
    At 20 % loss three in a row go 0.8 % of the time, at each mode switch."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.armed = False
        self.dropped = 0
        self.up = mavlink.MAVLink(None)
        self.down = mavlink.MAVLink(None)
        self.up.robust_parsing = self.down.robust_parsing = True

    def __call__(self, direction: str, data: bytes) -> bytes | None:
        if direction == "up":
            for m in self.up.parse_buffer(data) or []:
                if (
                    m.get_type() == "COMMAND_LONG"
                    and m.command == mavlink.MAV_CMD_DO_SET_MODE
                    and int(m.param2) == 6
                ):
                    self.armed = True
            return data
        if not self.armed or self.dropped >= self.n:
            return data
        msgs = self.down.parse_buffer(data) or []
        beat = [m for m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1]
        if not beat:
            return data
        self.dropped += 1
        out = b"".join(m.get_msgbuf() for m in msgs if m is not beat[0])
        return out or None


def test_heartbeats_lost_after_a_mode_switch_do_not_fail_it(tmp_path):
    """The vehicle acked OFFBOARD but its next 4 HEARTBEATs (the only message carrying
    the mode) are lost: the commander still waits for one that shows it, and flies."""
    lose = _LoseHeartbeatsAfter(4)
    res = fly(
        tmp_path,
        str(_open_circle(tmp_path)),
        _mission(str(_open_circle(tmp_path)), 3.0, source="none"),
        speed=2.0,
        proxy=dict(transform=lose),
    )
    assert lose.dropped == 4
    assert res.rc == 0, res.text
    assert res.summary["outcome"] == "completed (duration)", res.summary
    _landed(res)


class _NoisyPoses:
    """Proxy transform: ODOMETRY from the obstacle system gets Gaussian position noise and
    is lost with probability ``dropout``; everything else passes byte for byte."""

    def __init__(self, std: float, dropout: float, seed: int = 0) -> None:
        self.std, self.dropout = std, dropout
        self.rng = random.Random(seed)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.encoders: dict[int, mavlink.MAVLink] = {}
        self.sent = self.dropped = 0

    def __call__(self, direction: str, data: bytes) -> bytes | None:
        if direction != "down":
            return data
        msgs = self.parser.parse_buffer(data) or []
        if not any(m.get_type() == "ODOMETRY" and m.get_srcSystem() == 200 for m in msgs):
            return data
        out = bytearray()
        for m in msgs:
            if m.get_type() != "ODOMETRY" or m.get_srcSystem() != 200:
                out += m.get_msgbuf()
                continue
            if self.rng.random() < self.dropout:
                self.dropped += 1
                continue
            m.x += self.rng.gauss(0.0, self.std)
            m.y += self.rng.gauss(0.0, self.std)
            m.z += self.rng.gauss(0.0, self.std)
            comp = m.get_srcComponent()
            enc = self.encoders.setdefault(comp, mavlink.MAVLink(None, 200, comp))
            out += m.pack(enc)
            enc.seq = (enc.seq + 1) % 256
            self.sent += 1
        return bytes(out) if out else None


def test_tracker_velocities_with_noise_and_dropouts_still_safe(tmp_path):
    """The cube's poses with 2 cm noise (each axis) and 20 % of them lost: the commander's
    Kalman tracker estimates the cube's velocity from what gets through."""
    noisy = _NoisyPoses(std=0.02, dropout=0.2, seed=3)
    res = fly(
        tmp_path,
        "paper-3d-dynamic",
        _mission("paper-3d-dynamic", 10.0),
        speed=2.0,
        proxy=dict(transform=noisy),
        sim_args=["--no-points"],
    )
    assert res.rc == 0, res.text
    total = noisy.sent + noisy.dropped
    assert total > 100 and 0.15 < noisy.dropped / total < 0.25, (noisy.sent, noisy.dropped)
    obs = res.summary["obstacles"]
    assert obs["pose_messages"] > 50
    assert min(float(r["Theta"]) for r in res.follow_rows()) < 1.0  # it met the cube
    _safe(res)
    _landed(res)


def test_signing_client_without_the_key_cannot_move_the_vehicle(tmp_path):
    """Signed link (sim and commander share the key; the obstacle poses come signed too).
    A rogue client without it sends
    DISARM (forced), LAND, a mode change and 2 m/s velocity setpoints to the vehicle's own
    port while the commander flies: none of it has any effect."""
    rogue_window = {}

    def rogue(f):
        assert f.commander.wait_for("following the field", 60), f.commander.text
        addr = tuple(f.sitl.ready["vehicles"][0]["api_local"])
        conn = mavutil.mavlink_connection(
            f"udpout:{addr[0]}:{addr[1]}", source_system=255, dialect="ardupilotmega"
        )
        mav = conn.mav
        rogue_window["wall0"] = time.monotonic()
        try:
            end = time.monotonic() + 1.5
            while time.monotonic() < end:
                mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                      0, 21196, 0, 0, 0, 0, 0)  # fmt: skip
                mav.command_long_send(1, 1, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
                mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                      mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3,
                                      0, 0, 0, 0)  # fmt: skip
                for _ in range(5):
                    mav.set_position_target_local_ned_send(
                        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111000111,
                        0, 0, 0, 2.0, 0.0, 0.0, 0, 0, 0, 0, 0,
                    )  # fmt: skip
                    time.sleep(0.01)
        finally:
            conn.close()

    res = fly(
        tmp_path,
        "paper-2d-static",
        _mission("paper-2d-static", 8.0),
        speed=2.0,
        sim_args=["--signing-passphrase", PASSPHRASE, "--no-points"],
        cmd_args=["--signing-key", PASSPHRASE],
        during=rogue,
    )
    assert res.rc == 0, res.text
    assert res.summary["outcome"] == "completed (duration)", res.summary  # never left OFFBOARD
    links = res.sim_stats["vehicles"][0]["links"]["api0"]
    assert links["signing"]["rejected_unsigned"] > 100, links  # the rogue's traffic
    assert links["signing"]["accepted_signed"] > 100, links  # the commander's
    c = res.truth_cols
    t0, t1 = res.follow_window()
    flying = res.in_window(t0, t1)
    assert set(c["v0_mode"][flying]) == {"velocity"}  # no hold, no land, no disarm
    # 2 m/s north would be ENU +y at 2 m/s; the field never asks more than v_r ~ 1 m/s.
    speed = np.hypot(c["v0_vx"][flying], c["v0_vy"][flying])
    assert np.max(speed) < 1.6, np.max(speed)
    _safe(res)  # the obstacle poses came signed, and were used
    assert res.summary["obstacles"]["pose_messages"] > 50
    _landed(res)
