"""The commander under attack and bad input (issue 14): nothing flies blind, nothing cuts it off.

Real links over 127.0.0.1: a scripted vehicle (and obstacle component, and attacker) in
a thread sends MAVLink to the commander's port; the commander's own parts run in the
test process. The kill -9 test flies the real simulator and commander processes.

| attack / bad input | outcome asserted |
|---|---|
| a frame without the key, the vehicle's ids, timestamp 2^48-2 | changes nothing, vehicle heard |
| the same at the obstacle stream (system 200, fast path) | the points still arrive |
| a key holder's frame one year ahead | refused; the stream goes on |
| a replayed signed frame | taken once |
| an unsigned HEARTBEAT "in AUTO.LAND" on a signed link | refused, mode unchanged |
| the vehicle clock jumps back 98 s (reboot) | hold ``clock``, re-sync, resume on the new clock |
| a 1 km jump in LOCAL_POSITION_NED | hold ``position`` (said), zero velocity, then resume |
| NaN position | dropped, no NaN on the wire |
| silence | hold ``state``, zero velocity |
| the field asks for more than max_speed | clamped, counted (first/last t) and said |
| kill -9 of the simulator | exit 3 within lost_after + 4 s wall, no land commands |
"""

from __future__ import annotations

import json
import math
import socket
import textwrap
import threading
import time

import numpy as np
import pytest

from bridge.commander import Commander, Options
from bridge.connection import Link, mavlink, mavutil, signing_key
from bridge.mission import loads_mission
from bridge.signing import timestamp_now
from tests.sitl_process import free_udp_ports

KEY = signing_key("hostile suite key")


def _mission(text: str):
    return loads_mission(textwrap.dedent(text).lstrip(), "m.toml")


def _vehicle(port: int, key: bytes | None = None, system: int = 1, component: int = 1):
    v = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}",
        source_system=system,
        source_component=component,
        dialect="ardupilotmega",
    )
    if key is not None:
        v.setup_signing(key, sign_outgoing=True)
    return v


def _beat(v) -> None:
    v.mav.heartbeat_send(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 6 << 16, mavlink.MAV_STATE_STANDBY
    )


def _signed_frame(msg, key: bytes, link_id: int, timestamp: int, system=1, component=1) -> bytes:
    """``msg`` packed as (system, component) would, signed with ``key`` at ``timestamp``."""
    tx = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    tx.signing.secret_key = key
    tx.signing.sign_outgoing = True
    tx.signing.link_id = link_id
    tx.signing.timestamp = timestamp
    return bytes(msg.pack(tx))


def _pump_until(link: Link, pred, timeout: float = 3.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        link.wait(0.02)
        link.pump()
        if pred():
            return True
    return False


# ---- signing: forged, future-stamped and replayed frames ----------------------------------


def test_forged_frame_with_a_huge_timestamp_does_not_cut_the_vehicle_off():
    port = free_udp_ports(1)[0]
    link = Link(f"udpin:127.0.0.1:{port}", key=KEY)
    got: list = []
    link.on("HEARTBEAT", got.append)
    veh = _vehicle(port, KEY)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        _beat(veh)
        assert _pump_until(link, lambda: len(got) == 1)
        # 34 bytes from someone without the key, claiming the vehicle's stream.
        hb = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)
        forged = _signed_frame(hb, signing_key("not the key"), veh.mav.signing.link_id, 2**48 - 2)
        assert len(forged) == 34
        raw.sendto(forged, ("127.0.0.1", port))
        time.sleep(0.05)
        link.pump()
        assert len(got) == 1  # the forged frame itself is not taken
        for _ in range(3):
            _beat(veh)
        assert _pump_until(link, lambda: len(got) == 4), "the vehicle was cut off"
        assert link.verifier.counts["bad_signature"] == 1
    finally:
        raw.close()
        veh.close()
        link.close()


def test_forged_obstacle_frame_does_not_cut_the_obstacle_stream_off():
    port = free_udp_ports(1)[0]
    link = Link(f"udpin:127.0.0.1:{port}", key=KEY)
    points: list = []
    link.on_obstacle_point(points.append)
    obs = _vehicle(port, KEY, system=200, component=196)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def scan(k: int) -> None:
        obs.mav.obstacle_distance_3d_send(
            1000 + k, 0, mavlink.MAV_FRAME_LOCAL_NED, k, 1.0, 2.0, -1.0, 0, 9
        )

    try:
        scan(0)
        assert _pump_until(link, lambda: len(points) == 1)
        od = mavlink.MAVLink_obstacle_distance_3d_message(
            5, 0, mavlink.MAV_FRAME_LOCAL_NED, 7, 0, 0, 0, 0, 9
        )
        forged = _signed_frame(
            od, signing_key("not the key"), obs.mav.signing.link_id, 2**48 - 2, 200, 196
        )
        heard = link.last_rx_wall
        raw.sendto(forged, ("127.0.0.1", port))
        time.sleep(0.05)
        link.pump()
        assert link.last_rx_wall == heard  # a frame that failed its check is not "heard"
        for k in range(1, 4):
            scan(k)
        assert _pump_until(link, lambda: len(points) == 4), "the obstacle stream was cut off"
        assert [p[3] for p in points] == [0, 1, 2, 3]
    finally:
        raw.close()
        obs.close()
        link.close()


def test_a_key_holders_frame_a_year_ahead_is_refused_and_locks_nothing_out():
    port = free_udp_ports(1)[0]
    link = Link(f"udpin:127.0.0.1:{port}", key=KEY)
    got: list = []
    link.on("HEARTBEAT", got.append)
    veh = _vehicle(port, KEY)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        _beat(veh)
        assert _pump_until(link, lambda: len(got) == 1)
        year = 365 * 24 * 3600 * 100_000
        hb = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)
        ahead = _signed_frame(hb, KEY, veh.mav.signing.link_id, timestamp_now() + year)
        raw.sendto(ahead, ("127.0.0.1", port))
        time.sleep(0.05)
        link.pump()
        assert len(got) == 1
        for _ in range(3):
            _beat(veh)
        assert _pump_until(link, lambda: len(got) == 4), "a future-stamped frame locked us out"
        assert link.verifier.counts["future"] == 1
        # Our own outgoing timestamp did not jump a year either.
        assert link.mav.signing.timestamp < timestamp_now() + 60 * 100_000
    finally:
        raw.close()
        veh.close()
        link.close()


def test_a_replayed_signed_frame_is_taken_once():
    port = free_udp_ports(1)[0]
    link = Link(f"udpin:127.0.0.1:{port}", key=KEY)
    got: list = []
    link.on("HEARTBEAT", got.append)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        hb = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)
        frame = _signed_frame(hb, KEY, 3, timestamp_now())
        for _ in range(3):
            raw.sendto(frame, ("127.0.0.1", port))
        _pump_until(link, lambda: False, 0.3)
        assert len(got) == 1 and link.verifier.counts["replay"] == 2
    finally:
        raw.close()
        link.close()


def test_unsigned_spoofed_heartbeat_on_a_signed_link_changes_no_mode():
    """An unsigned HEARTBEAT claiming the vehicle in LAND would end the mission if taken."""
    from bridge.telemetry import Telemetry

    port = free_udp_ports(1)[0]
    link = Link(f"udpin:127.0.0.1:{port}", key=KEY)
    tel = Telemetry(link, 1, "px4")
    veh = _vehicle(port, KEY)
    spoof = _vehicle(port, None)
    try:
        _beat(veh)  # OFFBOARD
        assert _pump_until(link, lambda: tel.in_control_mode())
        land = (4 << 16) | (6 << 24)  # AUTO.LAND
        spoof.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, land, 4)
        _pump_until(link, lambda: False, 0.3)
        assert tel.mode == "OFFBOARD" and tel.in_control_mode()
    finally:
        spoof.close()
        veh.close()
        link.close()


# ---- the vehicle's state: clock jumps, position jumps, NaN, silence --------------------------

MISSION = """
scenario = "paper-3d-dynamic"
max_speed = 1.0
[obstacles]
source = "none"
[link]
state_timeout = 0.5
"""


class ScriptedVehicle:
    """A vehicle in a thread: heartbeats and LOCAL_POSITION_NED at 100 Hz from ``script``."""

    def __init__(self, port: int) -> None:
        self.mav = _vehicle(port)
        self.t = 10.0
        self.pos = [0.3, -1.0, -1.0]  # NED
        self.sending = True
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        k = 0
        while not self._stop.is_set():
            if self.sending:
                if k % 20 == 0:
                    _beat(self.mav)
                x, y, z = self.pos
                self.mav.mav.local_position_ned_send(int(self.t * 1e3), x, y, z, 0.0, 0.0, 0.0)
            self.t += 0.01
            k += 1
            time.sleep(0.01)

    def __enter__(self) -> ScriptedVehicle:
        self._th.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._th.join(2)
        self.mav.close()


def _commander(tmp_path, port: int):
    cmdr = Commander(
        _mission(MISSION),
        Options(connect=f"udpin:127.0.0.1:{port}", log_dir=str(tmp_path), quiet=True),
    )
    said: list[str] = []
    cmdr.log.say = lambda text, t=None: said.append(text)
    return cmdr, said


def _start(cmdr) -> None:
    cmdr.connect()
    end = time.monotonic() + 5.0
    while cmdr.sessions[0].tel.state is None and time.monotonic() < end:
        cmdr.spin(0.02)
    cmdr.follow_t0 = cmdr.clock.now()


def _run_until(cmdr, pred, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        cmdr.spin(0.02)
        cmdr.tick()
        if pred():
            return True
    return False


def _close(cmdr) -> None:
    for s in cmdr.sessions:
        s.link.close()
    cmdr.log.close()


def test_vehicle_clock_jumping_back_holds_resyncs_and_resumes(tmp_path):
    port = free_udp_ports(1)[0]
    cmdr, said = _commander(tmp_path, port)
    with ScriptedVehicle(port) as veh:
        try:
            veh.t = 100.0
            _start(cmdr)
            assert _run_until(cmdr, lambda: False, 0.3) is False
            assert cmdr.hold.reason is None
            # A reboot: the clock starts again near 0 and the vehicle is somewhere else.
            veh.pos = [1.5, 0.5, -1.2]
            veh.t = 2.0
            tel = cmdr.sessions[0].tel
            assert _run_until(cmdr, lambda: cmdr.hold.reason is not None, 3.0)
            assert "clock" in cmdr.hold.reason, cmdr.hold.reason
            assert cmdr.sessions[0].offboard.last.velocity.tolist() == [0.0, 0.0, 0.0]
            assert _run_until(cmdr, lambda: cmdr.hold.reason is None, 3.0), said
            # Flying again on the new clock, from where the vehicle now is.
            assert tel.state.t < 50.0 and cmdr.clock.now() < 50.0
            np.testing.assert_allclose(tel.state.pos, [0.5, 1.5, 1.2])
            assert tel.state_age() < 0.5
            assert cmdr.hold.by_kind["clock"] == 1
            assert any(x.startswith("RESUME") for x in said)
        finally:
            _close(cmdr)


def test_implausible_position_jump_holds_and_says_so(tmp_path):
    port = free_udp_ports(1)[0]
    cmdr, said = _commander(tmp_path, port)
    with ScriptedVehicle(port) as veh:
        try:
            _start(cmdr)
            _run_until(cmdr, lambda: False, 0.3)
            assert cmdr.hold.reason is None
            veh.pos = [1000.3, -1.0, -1.0]  # 1 km north within one sample
            assert _run_until(cmdr, lambda: cmdr.hold.reason is not None, 3.0)
            assert "implausible" in cmdr.hold.reason and "jumped" in cmdr.hold.reason
            assert any("HOLD" in x and "implausible" in x for x in said)
            assert cmdr.sessions[0].offboard.last.velocity.tolist() == [0.0, 0.0, 0.0]
            # Nothing was ever sent toward the jump at speed.
            tick_rows = (tmp_path / "ticks.csv").read_text().splitlines()
            assert all(",follow," not in r or "1000" not in r for r in tick_rows)
            veh.pos = [0.3, -1.0, -1.0]  # back: one more jump, then consistent samples
            assert _run_until(cmdr, lambda: cmdr.hold.reason is None, 3.0), said
            assert cmdr.hold.by_kind["position"] >= 1
            assert cmdr.sessions[0].tel.position_jumps == 2
        finally:
            _close(cmdr)


def test_nan_position_is_dropped_and_never_reaches_the_wire(tmp_path):
    port = free_udp_ports(1)[0]
    cmdr, _ = _commander(tmp_path, port)
    with ScriptedVehicle(port) as veh:
        try:
            _start(cmdr)
            _run_until(cmdr, lambda: False, 0.2)
            good = cmdr.sessions[0].tel.state.pos.copy()
            veh.pos = [math.nan, 0.0, math.inf]
            _run_until(cmdr, lambda: False, 0.8)
            tel = cmdr.sessions[0].tel
            np.testing.assert_allclose(tel.state.pos, good)
            assert cmdr.hold.kind == "state"  # nothing usable arrives: the state ages out
            sent = cmdr.sessions[0].offboard.last.velocity
            assert np.all(np.isfinite(sent)) and sent.tolist() == [0.0, 0.0, 0.0]
        finally:
            _close(cmdr)


def test_silence_holds(tmp_path):
    port = free_udp_ports(1)[0]
    cmdr, said = _commander(tmp_path, port)
    with ScriptedVehicle(port) as veh:
        try:
            _start(cmdr)
            _run_until(cmdr, lambda: False, 0.2)
            assert cmdr.hold.reason is None
            veh.sending = False
            assert _run_until(cmdr, lambda: cmdr.hold.reason is not None, 3.0)
            assert cmdr.hold.kind == "state" and "s old" in cmdr.hold.reason
            assert cmdr.sessions[0].offboard.last.velocity.tolist() == [0.0, 0.0, 0.0]
        finally:
            _close(cmdr)


def test_field_asking_more_than_max_speed_is_clamped_counted_and_said(tmp_path):
    """Near the centre of the moving 2-D curve Φ_T is unbounded (issue 14, item 5)."""
    port = free_udp_ports(1)[0]
    cmdr = Commander(
        _mission(
            'scenario = "paper-2d-dynamic"\nmax_speed = 1.0\n'
            '[obstacles]\nsource = "none"\n[link]\nstate_timeout = 0.5\n'
        ),
        Options(connect=f"udpin:127.0.0.1:{port}", log_dir=str(tmp_path), quiet=True),
    )
    said: list[str] = []
    cmdr.log.say = lambda text, t=None: said.append(text)
    with ScriptedVehicle(port) as veh:
        try:
            # 0.05 m north of the centre of c(s, t) = 1.5 (cos s + cos(t/4), sin s) at t = 3
            # (it moves at 0.26 m/s along x): ‖Φ‖ = Φ_T = 2.3 m/s there (issue 14: bounded
            # by the witness condition-number cap, 7.4 m/s before; still > max_speed).
            veh.t = 3.0
            veh.pos = [0.05, 1.5 + 1.5 * math.cos(0.75), -1.0]  # NED
            _start(cmdr)
            _run_until(cmdr, lambda: False, 0.5)
            sat = cmdr.following.stats.saturation
            assert sat.count >= 1 and sat.first_t is not None and sat.max_asked > 1.0
            assert any("more than max_speed" in x for x in said)
            speeds = [np.linalg.norm(r.velocity) for r in [cmdr.sessions[0].offboard.last]]
            assert max(speeds) <= 1.0 + 1e-9
            summary = cmdr.summary(0, 1.0)
            assert summary.saturated.ticks == sat.count
            assert summary.saturated.first_t <= summary.saturated.last_t
        finally:
            _close(cmdr)
    rows = (tmp_path / "ticks.csv").read_text().splitlines()
    col = rows[0].split(",").index("saturated")
    flagged = [r.split(",")[col] for r in rows[1:]]
    assert "1" in flagged


# ---- link loss: the simulator killed ----------------------------------------------------


@pytest.mark.sitl
@pytest.mark.timeout(180)
def test_simulator_killed_commander_exits_promptly_with_the_link_code(tmp_path):
    from tests.flight_harness import fly

    lost_after = 2.0
    seen: dict = {}

    def during(flight) -> None:
        assert flight.commander.wait_for("following the field", 60.0), flight.commander.text
        time.sleep(1.0)
        flight.sitl.proc.kill()  # kill -9: no goodbye on the link
        t_kill = time.monotonic()
        seen["rc"] = flight.commander.wait(lost_after + 20.0)
        seen["after_s"] = time.monotonic() - t_kill

    res = fly(
        tmp_path,
        "paper-3d-dynamic",
        f"""
        scenario = "paper-3d-dynamic"
        duration = 60.0
        [obstacles]
        source = "static"
        [link]
        state_timeout = 0.3
        lost_after = {lost_after}
        """,
        during=during,
        timeout=30.0,
    )
    print("simulator killed:", seen)
    assert seen["rc"] == 3, (seen, res.text[-3000:])
    assert seen["after_s"] < lost_after + 4.0, (seen, res.text[-3000:])
    assert "link lost" in res.text
    assert "landing\n" not in res.text + "\n" and "vehicle 1: landing" not in res.text
    summary = json.loads((res.log_dir / "summary.json").read_text())
    assert summary["exit_code"] == 3 and summary["outcome"].startswith("link")
