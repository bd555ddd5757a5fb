"""Commander parts without a simulator: the tick computation, setpoints, clock, link, obstacles."""

from __future__ import annotations

import math
import socket
import textwrap
import time

import numpy as np
import pytest

from bridge.connection import (
    ARDUPILOT,
    PX4,
    Link,
    LinkError,
    VehicleClock,
    flavour_from_heartbeat,
    mavlink,
    mavutil,
    signing_key,
    wait_heartbeat,
)
from bridge.controller import FieldController, JointFieldController, landing_field
from bridge.mission import loads_mission
from bridge.obstacles import MavlinkObstacles
from bridge.offboard import (
    TYPE_MASK_VELOCITY_YAW,
    TYPE_MASK_VELOCITY_YAW_ACCEL,
    Offboard,
    Setpoint,
    SetpointError,
    encode_setpoint,
)
from flightvf.frames import ned_to_enu, yaw_ned_to_enu
from flightvf.safe_field import safe_field
from tests.sitl_process import free_udp_ports


def _mission(text: str):
    return loads_mission(textwrap.dedent(text).lstrip(), "m.toml")


# ---- the tick --------------------------------------------------------------------------


def test_tick_velocity_is_the_field_in_3d():
    m = _mission('scenario = "paper-3d-dynamic"\nmax_speed = 5.0\nmargin = "none"\n')
    ctl = FieldController(m)
    pts, vel = m.scenario.sample_obstacles(3.0)
    p = np.array([0.6, 0.1, 1.0])
    out = ctl.compute(3.0, p, pts, vel)
    F = safe_field(p, 3.0, m.curve, pts, vel, m.params)
    assert out.error is None
    np.testing.assert_allclose(out.velocity, F, atol=1e-9)
    assert np.linalg.norm(out.velocity) <= m.params.v_r + 1e-9  # a blend of two v_r fields
    far = ctl.compute(3.0, np.array([-1.0, 0.0, 1.0]), pts, vel)  # Θ = 1 here: F = Φ
    assert np.linalg.norm(far.velocity) == pytest.approx(m.params.v_r, rel=1e-6)


def test_tick_2d_holds_altitude_and_clamps_speed():
    m = _mission(
        'scenario = "paper-2d-dynamic"\naltitude = 1.2\nmax_speed = 0.8\nmargin = "none"\n'
    )
    ctl = FieldController(m)
    pts, vel = m.scenario.sample_obstacles(0.0)
    low = ctl.compute(0.0, np.array([2.2, -0.3, 0.7]), pts, vel)
    high = ctl.compute(0.0, np.array([2.2, -0.3, 1.7]), pts, vel)
    assert low.velocity[2] > 0 > high.velocity[2]
    assert np.linalg.norm(low.velocity) <= 0.8 + 1e-12
    assert np.linalg.norm(low.F) == pytest.approx(m.params.v_r, rel=1e-6)


def test_acceleration_feed_forward_is_dF_dt_along_the_flow():
    m = _mission(
        'scenario = "paper-3d-dynamic"\naccel_feedforward = true\nmax_speed = 5.0\n'
        'margin = "none"\n'
    )
    ctl = FieldController(m)
    t, p = 2.0, np.array([1.2, 0.5, 1.1])
    pts, vel = m.scenario.sample_obstacles(t)
    out = ctl.compute(t, p, pts, vel)
    assert out.accel is not None and np.all(np.isfinite(out.accel))
    # Against the flow itself: F at p(τ), t+τ, with the true moving obstacle, small τ.
    tau = 1e-3
    F0 = safe_field(p, t, m.curve, pts, vel, m.params)
    p1 = p + tau * F0
    pts1, vel1 = m.scenario.sample_obstacles(t + tau)
    F1 = safe_field(p1, t + tau, m.curve, pts1, vel1, m.params)
    fd = (F1 - F0) / tau
    assert np.linalg.norm(fd) > 0.05  # a point where the flow really turns
    assert np.linalg.norm(out.accel - fd) <= 0.05 + 0.1 * np.linalg.norm(fd)


def test_field_error_becomes_an_error_not_a_nan():
    m = _mission('scenario = "paper-3d-dynamic"\n')
    ctl = FieldController(m)
    pts = np.array([[np.nan, 0.0, 1.0]])
    out = ctl.compute(0.0, np.array([0.0, 0.0, 1.0]), pts, np.zeros((1, 3)))
    if out.error is None:  # the math may also refuse silently with a finite answer
        assert np.all(np.isfinite(out.velocity))
    else:
        assert out.velocity is None and out.error


def test_geofence_cuts_outward_components():
    m = _mission(
        'scenario = "paper-3d-dynamic"\nmax_speed = 5.0\n'
        "[geofence]\nmin = [-1, -1, 0.5]\nmax = [0.8, 1, 2]\n"
    )
    ctl = FieldController(m)
    none = (np.zeros((0, 3)), np.zeros((0, 3)))
    p = np.array([0.9, 0.0, 1.5])  # beyond the +x face; the curve (r = 1) pulls further out
    F = safe_field(p, 0.0, m.curve, *none, m.params)
    out = ctl.compute(0.0, p, *none)
    assert F[0] > 0.0 and out.velocity[0] == 0.0 and out.velocity[1] == pytest.approx(F[1])
    p_out = np.array([0.0, 0.0, 2.5])  # above the fence: the field points down, which is kept
    F_out = safe_field(p_out, 0.0, m.curve, *none, m.params)
    assert F_out[2] < 0 and ctl.compute(0.0, p_out, *none).velocity[2] == pytest.approx(F_out[2])
    # (0, 0.9, 1) is on the curve's symmetry plane: two witness branches tie, and the
    # warm start keeps its own, so compare with the field warm-started the same way.
    s_before = ctl.laps.s_prev
    inside = ctl.compute(0.0, np.array([0.0, 0.9, 1.0]), np.zeros((0, 3)), np.zeros((0, 3)))
    F = safe_field(
        np.array([0.0, 0.9, 1.0]), 0.0, m.curve, np.zeros((0, 3)), None, m.params,
        s_prev=s_before,
    )  # fmt: skip
    np.testing.assert_allclose(inside.velocity, F)


def test_joint_field_keeps_two_vehicles_apart():
    m = _mission(
        """
        scenario = "paper-2d-static"
        max_speed = 5.0
        [curve]
        kind = "circle"
        radius = 1.0
        [obstacles]
        source = "none"
        [multirobot]
        separation = 0.3
        [[vehicles]]
        system_id = 1
        connect = "udpin:127.0.0.1:1"
        [[vehicles]]
        system_id = 2
        connect = "udpin:127.0.0.1:2"
        reverse = true
        phase = 3.14159
        """
    )
    ctl = JointFieldController(m)
    P = np.array([[1.0, 0.0, 1.0], [-1.0, 0.0, 1.0]])
    dt = 0.02
    min_sep = math.inf
    V = np.zeros((2, 3))
    for k in range(400):
        outs = ctl.compute(k * dt, P, np.zeros((0, 2)), np.zeros((0, 2)), V)
        assert all(o.error is None for o in outs)
        V = np.array([o.velocity for o in outs])
        P = P + dt * V
        min_sep = min(min_sep, float(np.linalg.norm(P[0, :2] - P[1, :2])))
    assert min_sep >= 0.3
    assert ctl.laps.travel != 0.0


# ---- setpoints -------------------------------------------------------------------------


def _decode(msg):
    mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=191)
    buf = msg.pack(mav)
    rx = mavlink.MAVLink(None)
    return rx.parse_char(buf)


def test_setpoint_encoding_frames_and_type_mask():
    link = type("L", (), {"mav": mavlink.MAVLink(None)})()
    sp = Setpoint(np.array([1.0, 2.0, -0.5]), yaw=0.3)
    out = _decode(encode_setpoint(link, 1, 1, 1234, sp))
    assert out.type_mask == TYPE_MASK_VELOCITY_YAW == 2503
    assert out.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED
    np.testing.assert_allclose(ned_to_enu(np.array([out.vx, out.vy, out.vz])), sp.velocity, 1e-6)
    assert yaw_ned_to_enu(out.yaw) == pytest.approx(0.3, abs=1e-6)
    vals = [out.x, out.y, out.z, out.afx, out.afy, out.afz, out.yaw_rate]
    assert all(math.isfinite(v) for v in vals)
    sp2 = Setpoint(np.zeros(3), 0.0, accel=np.array([0.0, 0.0, 1.0]))
    out2 = _decode(encode_setpoint(link, 1, 1, 0, sp2))
    assert out2.type_mask == TYPE_MASK_VELOCITY_YAW_ACCEL and out2.afz == pytest.approx(-1.0)
    with pytest.raises(SetpointError):
        encode_setpoint(link, 1, 1, 0, Setpoint(np.array([np.nan, 0, 0]), 0.0))


def test_offboard_never_sends_nan():
    port = free_udp_ports(1)[0]
    rx = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="ardupilotmega")
    link = Link(f"udpout:127.0.0.1:{port}")
    try:
        ob = Offboard(link, 1, 1, max_speed=2.0)
        ob.send(Setpoint(np.array([np.inf, 0.0, 0.0]), 0.5), 1.0)
        ob.send(Setpoint(np.array([10.0, 0.0, 0.0]), 0.5), 1.02)
        got = []
        deadline = time.monotonic() + 3.0
        while len(got) < 2 and time.monotonic() < deadline:
            m = rx.recv_match(type="SET_POSITION_TARGET_LOCAL_NED", blocking=True, timeout=0.2)
            if m is not None:
                got.append(m)
        assert len(got) == 2 and ob.rejected == 1
        v0 = np.array([got[0].vx, got[0].vy, got[0].vz])
        v1 = np.array([got[1].vx, got[1].vy, got[1].vz])
        assert np.all(v0 == 0.0) and np.linalg.norm(v1) == pytest.approx(2.0, rel=1e-6)
    finally:
        link.close()
        rx.close()


# ---- clock, flavour, signing, link -----------------------------------------------------


def test_vehicle_clock_follows_a_fast_simulator_and_resets():
    c = VehicleClock()
    for k in range(30):
        c.observe(5.0 + 0.5 * k, wall=100.0 + 0.1 * k)  # 5x real time
    assert c.rate == pytest.approx(5.0, rel=1e-6)
    assert c.now(wall=100.0 + 2.9 + 0.2) == pytest.approx(5.0 + 14.5 + 1.0)
    c.observe(0.1, wall=104.0)  # simulator restarted
    assert c.rate == 1.0 and c.now(wall=104.0) == pytest.approx(0.1)


def test_vehicle_clock_never_runs_backwards_in_lockstep():
    """A lockstep simulator waits for our setpoint before its next step: the
    extrapolation between its messages overshoots the next timestamp, and the time
    the commander logs and flies on must not go back when that message arrives."""
    c = VehicleClock()
    dt = 0.04  # one lockstep step per setpoint
    t, wall = 10.0, 100.0
    given = []
    for k in range(200):
        # 2.3 x real time on average, with the simulator waiting now and then.
        wall += dt / 2.3 + (0.03 if k % 7 == 0 else 0.0)
        c.observe(t, wall=wall)
        for w in (wall + 0.005, wall + 0.02, wall + 0.04):  # ticks between messages
            given.append(c.now(wall=w))
        t += dt
    steps = np.diff(given)
    assert steps.min() >= 0.0, f"t went back by {-steps.min():.4f} s"
    # It still follows the vehicle: never behind its newest timestamp, never far ahead.
    assert given[-1] >= t - dt and given[-1] - (t - dt) < 0.2
    c.observe(0.5, wall=wall + 1.0)  # a restart still resets it
    assert c.now(wall=wall + 1.0) == pytest.approx(0.5)


def test_vehicle_clock_steps_back_to_a_vehicle_that_stood_still():
    """A strict lockstep simulator waits while the commander pauses: the extrapolation
    over the pause (rate x pause) is a time that never came. The first fresh timestamp
    more than OVERSHOOT_RESET_S behind it brings the clock back, and is counted; a
    vehicle that did run on (free-running at the same rate) moves nothing back."""
    from bridge.clock import OVERSHOOT_RESET_S

    c = VehicleClock()
    t, wall = 10.0, 100.0
    for _ in range(100):  # lockstep at 10 x real time: 40 ms per 4 ms of wall
        c.observe(t, wall=wall)
        t, wall = t + 0.04, wall + 0.004
    t -= 0.04
    paused = c.now(wall=wall + 0.5)  # we paused 0.5 s wall; the vehicle stood still
    assert paused - t > 10 * OVERSHOOT_RESET_S  # what the extrapolation believed
    c.observe(t, wall=wall + 0.5)  # the simulator's SYSTEM_TIME: the same time
    assert c.now(wall=wall + 0.5) == pytest.approx(t, abs=1e-9)
    assert c.overshoots == 1 and c.overshoot_max == pytest.approx(paused - t)
    # Free-running at the same rate, the vehicle's time moved on: no step back.
    f = VehicleClock()
    t, wall = 10.0, 100.0
    for _ in range(100):
        f.observe(t, wall=wall)
        t, wall = t + 0.04, wall + 0.004
    ahead = f.now(wall=wall + 0.5)
    f.observe(t - 0.04 + 5.0, wall=wall + 0.5)
    assert f.now(wall=wall + 0.5) >= ahead and f.overshoots == 0


def test_a_wait_in_vehicle_seconds_counts_the_vehicles_own_stamps():
    """A wait in vehicle seconds (a mode switch, arming) ends on the time the vehicle's
    own stamps say has passed, not on the clock's extrapolation: in a strict lockstep
    world at 13x, a 250 ms silence (its state stood still, waiting for a resent setpoint)
    extrapolated to 3.3 vehicle seconds and failed a 3 s OFFBOARD wait the vehicle was
    about to confirm. Silent for the whole timeout in wall seconds, it is not done."""
    from types import SimpleNamespace

    from bridge.action import Action, VehicleRefused
    from bridge.clock import VehicleClock

    clock = VehicleClock()
    wall0 = time.monotonic()
    for k in range(30):  # 13x real time, then silence
        clock.observe(13.0 * 0.02 * k, wall0 - 0.6 + 0.02 * k)
    tel = SimpleNamespace(clock=clock, last_refusal_text=lambda: None)
    action = Action(SimpleNamespace(on=lambda *a: None), tel, lambda dt: time.sleep(dt))
    done_at = time.monotonic() + 0.4
    action.wait_until("switch", lambda: time.monotonic() > done_at, 3.0)

    start = time.monotonic()
    with pytest.raises(VehicleRefused, match="not done within 0.3 s"):
        action.wait_until("switch", lambda: False, 0.3)
    assert time.monotonic() - start < 5.0  # the silence bound, not the 10 s wall cap


def test_landing_field_keeps_a_hovering_vehicle_safe_from_an_approaching_obstacle():
    """The landing field (nominal "stay here") flown exactly: a disc of points driven
    straight at the vehicle at 0.6 m/s; B never goes below 0 and the vehicle steps aside."""
    m = loads_mission('scenario = "paper-2d-dynamic"\n')
    params = m.params
    ang = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    disc = 0.3 * np.column_stack([np.cos(ang), np.sin(ang)])
    far = landing_field(np.zeros(2), disc + [5.0, 0.0], np.zeros((48, 2)), params, np.zeros(2))
    assert np.all(far.velocity == 0.0) and far.Theta == 1.0 and far.B > params.B_in0
    none = landing_field(np.zeros(2), np.zeros((0, 2)), np.zeros((0, 2)), params, np.zeros(2))
    assert np.all(none.velocity == 0.0) and math.isinf(none.B)
    p = np.array([0.0, 0.02])
    vel = np.tile([-0.6, 0.0], (48, 1))
    dt, Bs = 2e-3, []
    for k in range(2500):  # 5 s: the disc passes the vehicle's start
        centre = np.array([2.0 - 0.6 * k * dt, 0.0])
        c = landing_field(p, disc + centre, vel, params, np.zeros(2))
        Bs.append(c.B)
        p = p + dt * c.velocity
    assert min(Bs) >= -1e-3, min(Bs)
    assert min(Bs) < params.B_in0  # it did come close: the obstacle field acted
    assert abs(p[1]) > 0.3  # stepped aside (the disc went by along y = 0)


def test_flavour_from_heartbeat():
    assert flavour_from_heartbeat(mavlink.MAV_AUTOPILOT_PX4) == PX4
    assert flavour_from_heartbeat(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA) == ARDUPILOT
    with pytest.raises(LinkError, match="--autopilot"):
        flavour_from_heartbeat(mavlink.MAV_AUTOPILOT_GENERIC)


def test_signing_key_forms():
    hexkey = "ab" * 32
    assert signing_key(hexkey) == bytes.fromhex(hexkey)
    k = signing_key("correct horse")
    assert len(k) == 32 and k == signing_key("correct horse") != signing_key("other")
    with pytest.raises(ValueError):
        signing_key("  ")


def _fake_vehicle(port: int, key: bytes | None):
    v = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=1, source_component=1, dialect="ardupilotmega"
    )
    if key is not None:
        v.setup_signing(key, sign_outgoing=True)
    return v


def _beat(v):
    v.mav.heartbeat_send(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 6 << 16, mavlink.MAV_STATE_STANDBY
    )


def test_heartbeat_wait_signing_and_tlog(tmp_path):
    key = signing_key("secret")
    port = free_udp_ports(1)[0]
    tlog = tmp_path / "v.tlog"
    link = Link(f"udpin:127.0.0.1:{port}", key=key, tlog_path=str(tlog))
    veh = _fake_vehicle(port, key)
    try:
        _beat(veh)
        ident = wait_heartbeat(link, 5.0, keepalive=lambda: _beat(veh))
        assert ident.system_id == 1 and ident.flavour == PX4
        link.send_heartbeat()
    finally:
        link.close()
        veh.close()
    log = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    types = []
    while (m := log.recv_match()) is not None:
        types.append((m.get_type(), m.get_srcSystem()))
    assert ("HEARTBEAT", 1) in types and ("HEARTBEAT", 245) in types


def test_wrong_signing_key_hears_nothing():
    port = free_udp_ports(1)[0]
    link = Link(f"udpin:127.0.0.1:{port}", key=signing_key("mine"))
    veh = _fake_vehicle(port, signing_key("theirs"))
    try:
        with pytest.raises(LinkError, match="signing"):
            wait_heartbeat(link, 0.6, keepalive=lambda: _beat(veh))
    finally:
        link.close()
        veh.close()


# ---- obstacles -------------------------------------------------------------------------


def _packed(msg, src_system: int, src_component: int):
    mav = mavlink.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
    buf = msg.pack(mav)
    return mavlink.MAVLink(None).parse_char(buf)


def test_obstacle_points_are_tracked_in_the_world_frame():
    m = _mission('scenario = "paper-3d-dynamic"\n')
    obs = MavlinkObstacles(3, m.scenario.obstacles, use="points")
    handlers = {}

    class FakeLink:
        def on(self, mtype, h):
            handlers[mtype] = h

    origin = np.array([0.5, -0.5, 0.0])
    obs.attach(FakeLink(), origin)
    enc = mavlink.MAVLink(None)
    v_enu = np.array([0.2, 0.0, 0.1])
    base = np.array([[1.0, 0.0, 1.0], [1.2, 0.1, 0.9]])
    for k in range(20):
        t = 0.05 * k
        for i, pw in enumerate(base):
            local_enu = pw + v_enu * t - origin
            ned = np.array([local_enu[1], local_enu[0], -local_enu[2]])
            msg = enc.obstacle_distance_3d_encode(
                int(t * 1e3), 0, mavlink.MAV_FRAME_LOCAL_NED, i, *ned, 0.0, 100.0
            )
            handlers["OBSTACLE_DISTANCE_3D"](_packed(msg, 200, 196))
            handlers["OBSTACLE_DISTANCE_3D"](_packed(msg, 200, 196))  # duplicate: ignored
        # not from the obstacle component: ignored
        handlers["OBSTACLE_DISTANCE_3D"](_packed(msg, 1, 1))
    pts, vel, age = obs.estimate(0.95)
    assert pts.shape == (2, 3) and age == pytest.approx(0.0)
    np.testing.assert_allclose(pts, base + v_enu * 0.95, atol=0.02)
    np.testing.assert_allclose(vel, np.tile(v_enu, (2, 1)), atol=0.1)
    assert obs.point_messages == 40
    _, _, age = obs.estimate(1.5)
    assert age == pytest.approx(0.55)


def test_fast_obstacle_point_path_matches_pymavlink():
    from pymavlink.generator.mavcrc import x25crc_slow as x25crc

    from bridge.connection import split_obstacle_points, x25_crc

    rng = np.random.default_rng(3)
    for _ in range(20):
        b = rng.bytes(int(rng.integers(1, 60)))
        assert x25_crc(b) == x25crc(b).crc
    tx = mavlink.MAVLink(None, srcSystem=200, srcComponent=196)
    frames, want = [], []
    for i in range(6):
        x, y, z = (float(v) for v in rng.normal(size=3))
        msg = tx.obstacle_distance_3d_encode(
            1000 + i, 0, mavlink.MAV_FRAME_LOCAL_NED, i, x, y, z, 0, 9
        )
        frames.append(bytes(msg.pack(tx)))
        want.append((200, 196, 1000 + i, i, mavlink.MAV_FRAME_LOCAL_NED, x, y, z))
    hb = bytes(tx.heartbeat_encode(6, 8, 0, 0, 0).pack(tx))
    bad = bytearray(frames[5])
    bad[14] ^= 0xFF  # a flipped payload byte: the CRC must catch it
    data = b"".join(frames[:3]) + hb + b"".join(frames[3:5]) + bytes(bad)
    points, rest = split_obstacle_points(data)
    assert rest == hb and points[-1] is None
    for got, exp in zip(points[:5], want[:5]):
        assert got[:5] == exp[:5]
        np.testing.assert_allclose(got[5:], exp[5:], rtol=1e-6)


def test_stale_obstacles_and_field_errors_hold_then_resume(tmp_path):
    """Scripted vehicle + obstacle component over UDP: poses stop and return; a field fails."""
    import threading

    from bridge.commander import Commander, Options

    m = _mission(
        """
        scenario = "paper-3d-dynamic"
        max_speed = 5.0
        [obstacles]
        source = "mavlink"
        use = "poses"
        coast_after = 0.2
        hold_after = 0.5
        [link]
        state_timeout = 5.0
        """
    )
    port = free_udp_ports(1)[0]
    cmdr = Commander(
        m, Options(connect=f"udpin:127.0.0.1:{port}", log_dir=str(tmp_path), quiet=True)
    )
    said: list[str] = []
    cmdr.log.say = lambda text, t=None: said.append(text)
    veh = _fake_vehicle(port, None)
    obs = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=200, source_component=25, dialect="ardupilotmega"
    )
    stop = threading.Event()
    clock = {"t": 10.0, "poses": True}

    def vehicle() -> None:
        k = 0
        while not stop.is_set():
            t = clock["t"]
            ms = int(t * 1e3)
            if k % 20 == 0:
                _beat(veh)
            veh.mav.local_position_ned_send(ms, 0.3, -1.0, -1.0, 0.0, 0.0, 0.0)
            if clock["poses"]:
                q = [1.0, 0.0, 0.0, 0.0]
                z = -(1.0 + 0.5 * math.sin(t / 4))
                obs.mav.odometry_send(int(t * 1e6), 1, 12, 0.0, 1.0, z, q, 0, 0, 0, 0, 0, 0,
                                      [math.nan] * 21, [math.nan] * 21, 0, 0, 100)  # fmt: skip
            clock["t"] = t + 0.01
            k += 1
            time.sleep(0.01)

    th = threading.Thread(target=vehicle, daemon=True)
    th.start()
    try:
        cmdr.connect()
        deadline = time.monotonic() + 5.0
        while cmdr.sessions[0].tel.state is None and time.monotonic() < deadline:
            cmdr.spin(0.02)
        cmdr.follow_t0 = cmdr.clock.now()

        def run_until(pred, timeout: float) -> bool:
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                cmdr.spin(0.02)
                cmdr.tick()
                if pred():
                    return True
            return False

        assert run_until(lambda: len(cmdr.obstacles.tracker.bodies) == 1, 5.0)
        run_until(lambda: False, 0.3)
        assert cmdr.hold.reason is None
        clock["poses"] = False
        assert run_until(lambda: any("coasting" in x for x in said), 5.0)
        assert cmdr.hold.reason is None  # coasting first (0.2 s), hold only after 0.5 s
        assert run_until(lambda: cmdr.hold.reason is not None, 5.0)
        assert "obstacle data is" in cmdr.hold.reason and "not flying blind" in cmdr.hold.reason
        assert cmdr.sessions[0].offboard.last.velocity.tolist() == [0.0, 0.0, 0.0]
        clock["poses"] = True
        assert run_until(lambda: cmdr.hold.reason is None, 5.0)
        assert any(x.startswith("RESUME") for x in said)

        # Fault injection into the math: a field that fails -> hold, inputs saved, resume.
        ctl = cmdr.controllers[0]
        good = ctl.field

        def broken(p, *args, **kw):
            raise ArithmeticError("injected")

        ctl.field = broken
        assert run_until(lambda: cmdr.hold.reason is not None, 5.0)
        assert "field error ArithmeticError: injected" in cmdr.hold.reason
        saved = np.load(tmp_path / "field_error_1.npz")
        np.testing.assert_allclose(saved["p"][0], cmdr.sessions[0].tel.state.pos, atol=0.05)
        assert saved["points"].shape[0] > 0 and "injected" in str(saved["error"])
        assert cmdr.sessions[0].offboard.last.velocity.tolist() == [0.0, 0.0, 0.0]
        ctl.field = good
        assert run_until(lambda: cmdr.hold.reason is None, 5.0)
        assert cmdr.field_errors >= 1
        assert cmdr.hold.by_kind["obstacles"] == 1
    finally:
        stop.set()
        th.join(2)
        for s in cmdr.sessions:
            s.link.close()
        veh.close()
        obs.close()
        cmdr.log.close()


def test_baseline_method_behind_the_same_tick():
    m = _mission(
        'scenario = "paper-3d-dynamic"\nmethod = "baseline"\nmax_speed = 5.0\nmargin = "none"\n'
    )
    ctl = FieldController(m)
    pts, vel = m.scenario.sample_obstacles(1.0)
    from flightvf.baseline import baseline_field

    for p in (np.array([0.6, 0.0, 1.0]), np.array([-1.0, 0.2, 1.2])):
        out = ctl.compute(1.0, p, pts, vel)
        assert out.error is None and out.terms is not None
        np.testing.assert_allclose(
            out.velocity, baseline_field(p, 1.0, m.curve, pts, vel, m.params)
        )


def test_garbage_datagrams_are_counted_and_the_link_keeps_working():
    port = free_udp_ports(1)[0]
    link = Link(f"udpin:127.0.0.1:{port}")
    got = []
    link.on("HEARTBEAT", got.append)
    link.on("LOCAL_POSITION_NED", got.append)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    veh = _fake_vehicle(port, None)
    try:
        rng = np.random.default_rng(7)
        for _ in range(30):
            raw.sendto(rng.bytes(int(rng.integers(1, 300))), ("127.0.0.1", port))
        # A frame that looks like OBSTACLE_DISTANCE_3D but has a wrong CRC.
        tx = mavlink.MAVLink(None, srcSystem=200, srcComponent=196)
        frame = bytearray(tx.obstacle_distance_3d_encode(1, 0, 1, 0, 1, 2, 3, 0, 9).pack(tx))
        frame[-1] ^= 0x55
        raw.sendto(bytes(frame), ("127.0.0.1", port))
        _beat(veh)
        veh.mav.local_position_ned_send(1000, 1.0, 2.0, -1.0, 0.0, 0.0, 0.0)
        deadline = time.monotonic() + 3.0
        while len(got) < 2 and time.monotonic() < deadline:
            link.wait(0.05)
            link.pump()
        assert [m.get_type() for m in got] == ["HEARTBEAT", "LOCAL_POSITION_NED"]
        assert link.bad >= 1
    finally:
        raw.close()
        veh.close()
        link.close()


def test_fast_path_checks_signatures_like_pymavlink():
    from bridge.connection import split_obstacle_points

    key = signing_key("k")
    tx = mavlink.MAVLink(None, srcSystem=200, srcComponent=196)
    tx.signing.secret_key = key
    tx.signing.sign_outgoing = True
    tx.signing.link_id = 1
    tx.signing.timestamp = 10_000_000
    frames = [
        bytes(tx.obstacle_distance_3d_encode(5, 0, 1, i, 1.0 * i, 2.0, 3.0, 0, 9).pack(tx))
        for i in range(3)
    ]
    rx = mavlink.MAVLink(None)
    rx.signing.secret_key = key
    rx.signing.timestamp = 10_000_000
    points, rest = split_obstacle_points(b"".join(frames), verify=rx.check_signature)
    assert rest == b"" and [p[3] for p in points] == [0, 1, 2]
    # A replayed frame and a frame signed with another key are refused.
    again, _ = split_obstacle_points(frames[1], verify=rx.check_signature)
    assert again == [None]
    other = mavlink.MAVLink(None, srcSystem=200, srcComponent=196)
    other.signing.secret_key = signing_key("not k")
    other.signing.sign_outgoing = True
    other.signing.timestamp = 20_000_000
    forged = bytes(other.obstacle_distance_3d_encode(5, 0, 1, 7, 0, 0, 0, 0, 9).pack(other))
    assert split_obstacle_points(forged, verify=rx.check_signature)[0] == [None]
    # Unsigned frames are refused on a signed link unless allowed.
    bare = mavlink.MAVLink(None, srcSystem=200, srcComponent=196)
    plain = bytes(bare.obstacle_distance_3d_encode(5, 0, 1, 8, 0, 0, 0, 0, 9).pack(bare))
    assert split_obstacle_points(plain, verify=rx.check_signature, allow_unsigned=False)[0] == [
        None
    ]
    assert split_obstacle_points(plain, verify=rx.check_signature)[0][0][3] == 8


def _od3d_frames(tx, n: int, rng, ms: int = 1000, frame: int = 1) -> list[bytes]:
    out = []
    for i in range(n):
        x, y, z = (float(v) for v in rng.normal(size=3) * 10)
        out.append(bytes(tx.obstacle_distance_3d_encode(ms, 0, frame, i, x, y, z, 0, 9).pack(tx)))
    return out


def test_point_datagram_batch_path_agrees_with_frame_by_frame():
    """decode_point_datagram (a datagram of unsigned points at once) gives what
    split_obstacle_points gives, counts a broken CRC as bad, drops non-finite points,
    asks the gate once per scan, and hands anything else to the frame-by-frame path."""
    from bridge.framing import decode_point_datagram, split_obstacle_points

    rng = np.random.default_rng(7)
    tx = mavlink.MAVLink(None, srcSystem=200, srcComponent=196)
    frames = _od3d_frames(tx, 35, rng)
    data = b"".join(frames)
    batch = decode_point_datagram(data)
    ref, rest = split_obstacle_points(data)
    assert rest == b"" and batch is not None and batch.bad == 0
    assert batch.tuples() == ref  # the same float32 values, the same ids and headers
    # Broken CRCs and a NaN point: counted (CRC) or dropped (NaN), as frame by frame.
    bad = bytearray(data)
    bad[40 * 3 + 15] ^= 0x01  # payload of frame 3
    bad[40 * 9 + 39] ^= 0x80  # CRC of frame 9
    nan = bytes(tx.obstacle_distance_3d_encode(1000, 0, 1, 99, math.nan, 0, 0, 0, 9).pack(tx))
    bad += nan
    batch = decode_point_datagram(bytes(bad))
    ref, _ = split_obstacle_points(bytes(bad))
    assert batch.bad == 2 and ref.count(None) == 2
    assert batch.tuples() == [p for p in ref if p is not None]
    # The gate: asked once per run of equal scan times, refused scans dropped uncounted.
    asked: list[int] = []
    two = b"".join(frames[:5] + _od3d_frames(tx, 5, rng, ms=1040))
    batch = decode_point_datagram(two, gate=lambda ms: asked.append(ms) or ms == 1040)
    assert asked == [1000, 1040] and len(batch) == 5 and batch.bad == 0
    assert set(batch.time_boot_ms.tolist()) == {1040}
    # Not a datagram of unsigned points only: left to the general path.
    hb = bytes(tx.heartbeat_encode(6, 8, 0, 0, 0).pack(tx))
    signer = mavlink.MAVLink(None, srcSystem=200, srcComponent=196)
    signer.signing.secret_key, signer.signing.sign_outgoing = signing_key("k"), True
    signed = _od3d_frames(signer, 1, rng)[0]
    global_frame = _od3d_frames(tx, 1, rng, frame=0)[0]  # payload trimmed: 39 bytes
    for other in (data + hb, hb * 4, data[:-1], b"", signed * 3, global_frame, data[1:] + b"x"):
        assert decode_point_datagram(other) is None
    # Garbage of the right length never raises.
    for _ in range(200):
        g = bytearray(rng.bytes(40 * int(rng.integers(1, 5))))
        for r in range(0, len(g), 40):
            g[r : r + 10] = data[:10]  # a header that passes the structural checks
        got = decode_point_datagram(bytes(g))
        assert got is not None and len(got) + got.bad <= len(g) // 40


def test_link_hands_point_datagrams_to_batch_and_point_handlers():
    """Over a real socket: the same points reach a batch handler and a per-point handler,
    a datagram mixing points and telemetry too; a broken frame is counted in Link.bad."""
    from bridge.framing import PointBatch

    port = free_udp_ports(1)[0]
    link = Link(f"udpin:127.0.0.1:{port}")
    batches: list[PointBatch] = []
    singles: list[tuple] = []
    beats: list = []
    link.on_obstacle_points(batches.append)
    link.on_obstacle_point(singles.append)
    link.on("HEARTBEAT", beats.append)
    tx = mavlink.MAVLink(None, srcSystem=200, srcComponent=196)
    rng = np.random.default_rng(8)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        pure = _od3d_frames(tx, 35, rng)
        broken = bytearray(b"".join(pure))
        broken[-1] ^= 0xFF
        mixed = _od3d_frames(tx, 3, rng) + [bytes(tx.heartbeat_encode(6, 8, 0, 0, 0).pack(tx))]
        for gram in (bytes(broken), b"".join(mixed)):
            raw.sendto(gram, ("127.0.0.1", port))
        deadline = time.monotonic() + 5
        while len(singles) < 37 and time.monotonic() < deadline:
            link.wait(0.05)
            link.pump()
        assert len(singles) == 37 and len(beats) == 1
        assert sum(len(b) for b in batches) == 37 and link.bad == 1
        assert [p[3] for p in singles] == list(range(34)) + [0, 1, 2]
        assert sum((b.tuples() for b in batches), []) == singles
    finally:
        raw.close()
        link.close()


def test_a_scan_read_in_pieces_is_decoded_once_before_what_follows_it():
    """A scan's datagrams read one pump at a time reach the handlers together, in one
    batch, and before the state datagram that came after them (or at flush_points, or
    at a pump that finds the socket idle): never after it, never lost."""
    from bridge.framing import PointBatch

    port = free_udp_ports(1)[0]
    link = Link(f"udpin:127.0.0.1:{port}")
    batches: list[PointBatch] = []
    order: list[str] = []
    link.on_obstacle_points(lambda b: (batches.append(b), order.append("points")))
    link.on("HEARTBEAT", lambda _m: order.append("state"))
    tx = mavlink.MAVLink(None, srcSystem=200, srcComponent=196)
    rng = np.random.default_rng(11)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def pump_one(want: int) -> None:
        deadline = time.monotonic() + 5
        got = 0
        while got < want and time.monotonic() < deadline:
            link.wait(0.05)
            got += link.pump(1)

    try:
        frames = _od3d_frames(tx, 12, rng)
        for k in range(0, 12, 3):
            raw.sendto(b"".join(frames[k : k + 3]), ("127.0.0.1", port))
        raw.sendto(bytes(tx.heartbeat_encode(6, 8, 0, 0, 0).pack(tx)), ("127.0.0.1", port))
        pump_one(4)  # the four point datagrams, one a pump
        assert batches == []
        pump_one(1)  # the state: the scan first
        assert order == ["points", "state"] and len(batches) == 1
        assert [int(i) for i in batches[0].obstacle_id] == list(range(12))
        frames = _od3d_frames(tx, 6, rng, ms=1100)
        raw.sendto(b"".join(frames[:3]), ("127.0.0.1", port))
        raw.sendto(b"".join(frames[3:]), ("127.0.0.1", port))
        pump_one(2)
        assert len(batches) == 1
        link.flush_points()
        assert len(batches) == 2 and len(batches[1]) == 6
        raw.sendto(b"".join(_od3d_frames(tx, 2, rng, ms=1200)), ("127.0.0.1", port))
        pump_one(1)
        assert len(batches) == 2
        assert link.pump() == 0 and len(batches) == 3  # idle socket: handed over
    finally:
        raw.close()
        link.close()


def test_obstacle_points_batch_handler_matches_the_point_handler():
    """MavlinkObstacles takes a datagram's points at once exactly as one by one: the
    source filter, the frame check, the scan rate limit, the second link's duplicates."""
    from bridge.framing import PointBatch

    rng = np.random.default_rng(9)
    pts = []
    for ms in (1000, 1000, 1010, 1040, 1040, 1100, 1200):
        # the last scan in its stable point order (increasing ids: np.unique skipped)
        pids = rng.integers(0, 6, 4).tolist() if ms < 1200 else [0, 2, 3, 5]
        for pid in pids:
            src = (200, 196) if rng.uniform() > 0.1 else (201, 196)
            frame = 1 if rng.uniform() > 0.1 else 12
            pts.append((*src, ms, pid, frame, *(float(v) for v in rng.normal(size=3))))
    one = MavlinkObstacles(3, [], use="points")
    many = MavlinkObstacles(3, [], use="points")
    for k in (0, 1):  # the same datagrams on two vehicles' links
        for a in range(0, len(pts), 5):
            for p in pts[a : a + 5]:
                one._point_tuple(p, k)
            many._point_batch(PointBatch.from_tuples(pts[a : a + 5]), k)
    assert (one.point_messages, one.ignored) == (many.point_messages, many.ignored)
    assert sorted(one._pending) == sorted(many._pending)
    for t in one._pending:
        for a, b in zip(one._scan(t), many._scan(t)):
            np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(one._last_point_t, many._last_point_t)
    assert one.point_messages > 0
