"""The commander's phases and parts without sockets: a link that only records.

Telemetry, Offboard, Follow, the holds, the landing are the real classes; only the
link is replaced by :class:`RecordingLink` (messages are delivered to its handlers as
pymavlink decodes them, what is sent is kept and decoded back). The same phases over
real sockets and processes: tests/test_bridge_units.py, test_bridge_sitl.py,
test_commander_hostile.py.
"""

from __future__ import annotations

import dataclasses
import math
import textwrap
import time
from collections import defaultdict
from types import SimpleNamespace

import numpy as np
import pytest

from bridge.action import Action
from bridge.controller import FieldController
from bridge.flavours import ardupilot, flavour, mode_name, px4
from bridge.holds import HoldTracker
from bridge.logs import TICK_COLUMNS, RunLog, TickRow, loop_fields
from bridge.mission import loads_mission
from bridge.obstacles import NoObstacles
from bridge.offboard import Offboard
from bridge.phases.follow import Follow
from bridge.phases.landing import land_all
from bridge.phases.prepare import regain
from bridge.runtime import Runtime
from bridge.session import EXIT_LINK, Options, VehicleSession
from bridge.signing import SignatureVerifier, signing_key, timestamp_now
from bridge.streams import STREAM_MESSAGES, request_rates
from bridge.telemetry import Telemetry
from bridge.wire import mavlink
from flightvf.outer_loop import LoopOutput


class _Capture:
    def __init__(self) -> None:
        self.data = bytearray()

    def write(self, b: bytes) -> None:
        self.data += b


class RecordingLink:
    """The Link interface without a socket: handlers by type, sent messages kept."""

    def __init__(self) -> None:
        self.out = _Capture()
        self.mav = mavlink.MAVLink(self.out, srcSystem=245, srcComponent=191)
        self.conn = SimpleNamespace(fd=None)
        self.connect = "recording"
        self.handlers: dict[str, list] = defaultdict(list)
        self.sent: list = []
        self.heartbeats = 0
        self.verifier = None
        self.received = self.bad = 0

    def on(self, mtype: str, handler) -> None:
        self.handlers[mtype].append(handler)

    def deliver(self, msg, system: int = 1, component: int = 1) -> None:
        tx = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
        decoded = mavlink.MAVLink(None).parse_char(msg.pack(tx))
        for h in self.handlers[decoded.get_type()]:
            h(decoded)

    def send(self, msg) -> None:
        self.sent.append(msg)

    def send_heartbeat(self) -> None:
        self.heartbeats += 1

    def pump(self) -> int:
        return 0

    def flush_points(self) -> None:
        pass

    def commands(self) -> list:
        return [m for m in mavlink.MAVLink(None).parse_buffer(bytes(self.out.data)) or []]


def _mission(text: str):
    return loads_mission(textwrap.dedent(text).lstrip(), "m.toml")


MISSION = """
scenario = "paper-3d-dynamic"
max_speed = 1.0
[obstacles]
source = "none"
[link]
state_timeout = 0.5
"""


def _heartbeat(custom_mode: int = px4.custom_mode(px4.MAIN_OFFBOARD), armed: bool = True):
    base = mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, custom_mode, 4, 3
    )


def _position(t: float, ned=(0.3, -1.0, -1.0)):
    return mavlink.MAVLink_local_position_ned_message(int(t * 1e3), *ned, 0.0, 0.0, 0.0)


def _runtime(tmp_path, text: str = MISSION):
    m = _mission(text)
    log = RunLog(tmp_path, echo=False)
    rt = Runtime(m, Options(rate=50.0, quiet=True), log)
    said: list[str] = []
    log.say = lambda text, t=None: said.append(text)
    link = RecordingLink()
    tel = Telemetry(link, 1, "px4")
    s = VehicleSession(spec=m.vehicles[0], link=link, tel=tel)
    s.ident = SimpleNamespace(system_id=1, flavour="px4")
    s.offboard = Offboard(link, 1, 1, m.max_speed)
    rt.sessions.append(s)
    return m, rt, s, link, said


def _follow(m, rt) -> Follow:
    return Follow(rt, NoObstacles(m.dimension), [FieldController(m)], None)


# ---- follow ------------------------------------------------------------------------------


def test_follow_tick_flies_the_field_and_logs_a_row(tmp_path):
    m, rt, s, link, _ = _runtime(tmp_path)
    link.deliver(_heartbeat())
    link.deliver(_position(5.0))
    f = _follow(m, rt)
    f.tick()
    ctl = FieldController(m)
    want = ctl.compute(rt.now(), s.tel.state.pos, np.zeros((0, 3)), np.zeros((0, 3)))
    np.testing.assert_allclose(s.offboard.last.velocity, want.velocity, atol=0.05)
    assert rt.holds.current is None and f.stats.ticks == 1
    rt.log.close()
    rows = (tmp_path / "ticks.csv").read_text().splitlines()
    assert rows[0].split(",") == list(TICK_COLUMNS)
    row = dict(zip(TICK_COLUMNS, rows[1].split(",")))
    assert row["mode"] == "follow" and row["saturated"] == "0" and float(row["pz"]) == 1.0


def test_a_resend_names_the_state_of_the_setpoint_before(tmp_path):
    """Each tick's setpoint is stamped (time_boot_ms) with the vehicle stamp of the state
    it was paced on, and the resend after STILL_RESEND_S without a newer state with the
    same one: a lockstep world that had stepped on the first does not step on it again
    (sim.sitl.offboard). Stamped with our extrapolated clock, the resend named no state,
    the world stepped twice for one, and a later tick saw the vehicle two ticks on."""
    m, rt, s, link, _ = _runtime(tmp_path)
    link.deliver(_heartbeat())
    link.deliver(_position(5.0))
    f = _follow(m, rt)
    time.sleep(0.05)  # our clock extrapolates past the state's stamp meanwhile
    rt.pace(rt.clock.now(), time.monotonic())
    f.tick()
    rt.pace(rt.clock.now() + rt.period, time.monotonic() - 1.0)  # the wall bound, nothing new
    assert rt.still_ticks == 1 and rt.tick_moved == 0.0
    f.tick()
    link.deliver(_position(5.25))
    rt.pace(rt.clock.now(), time.monotonic())
    assert rt.tick_moved == 0.25
    f.tick()
    stamps = [m.time_boot_ms for m in link.sent if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert stamps == [5000, 5000, 5250]


def test_follow_tick_holds_when_the_vehicle_clock_restarts(tmp_path):
    m, rt, s, link, said = _runtime(tmp_path)
    link.deliver(_heartbeat())
    for k in range(5):
        link.deliver(_position(100.0 + 0.01 * k))
    f = _follow(m, rt)
    f.tick()
    assert rt.holds.current is None
    link.deliver(_position(2.0, (1.0, 1.0, -1.0)))  # a reboot: 98 s back
    f.tick()
    assert rt.holds.kind == "clock" and "jumped back 98" in rt.holds.reason
    assert s.offboard.last.velocity.tolist() == [0.0, 0.0, 0.0]
    assert s.tel.state.t == pytest.approx(2.0)  # the new clock's sample is taken
    for k in range(1, 12):
        link.deliver(_position(2.0 + 0.01 * k, (1.0, 1.0, -1.0)))
    time.sleep(0.31)
    link.deliver(_position(2.5, (1.0, 1.0, -1.0)))
    f.tick()
    assert rt.holds.current is None and any(x.startswith("RESUME") for x in said)
    assert f.stats.elapsed < 1.0  # the mission's time did not jump with the clock


def test_a_restart_first_seen_on_attitude_still_lets_positions_in(tmp_path):
    _, rt, s, link, _ = _runtime(tmp_path)
    link.deliver(_position(100.0))
    link.deliver(mavlink.MAVLink_attitude_message(2000, 0, 0, 0, 0, 0, 0))
    assert s.tel.clock.restarts == 1
    assert s.tel.state_age() == math.inf  # the old state is not fresh on the new clock
    link.deliver(_position(2.01, (5.0, 0.0, -1.0)))
    assert s.tel.state.t == pytest.approx(2.01, abs=2e-3) and s.tel.state.pos[1] == 5.0


def test_position_jump_is_flagged_then_settles(tmp_path):
    _, _, s, link, _ = _runtime(tmp_path)
    link.deliver(_position(1.0))
    link.deliver(_position(1.02, (1000.0, 0.0, -1.0)))
    assert s.tel.implausible is not None and "1e+03 m" in s.tel.implausible
    for k in range(10):
        link.deliver(_position(1.04 + 0.02 * k, (1000.0, 0.0, -1.0)))
    assert s.tel.implausible is None and s.tel.position_jumps == 1
    link.deliver(_position(1.5, (1000.2, 0.0, -1.0)))  # 0.2 m in 0.3 s: a flight
    assert s.tel.implausible is None


def test_saturated_loop_output_is_counted_and_said_once(tmp_path):
    m, rt, s, link, said = _runtime(tmp_path)
    link.deliver(_heartbeat())
    link.deliver(_position(5.0))
    f = _follow(m, rt)
    terms = SimpleNamespace(B=1.0, D_h=1.0, Theta=1.0, s_star=0.0, curve_distance=0.01)
    out = LoopOutput(np.array([1.0, 0.0, 0.0]), None, np.array([7.0, 0.0, 0.0]), terms, True)
    f._measure(5.0, out)
    f._measure(5.5, out)
    sat = f.stats.saturation
    assert (sat.count, sat.first_t, sat.last_t, sat.max_asked) == (2, 5.0, 5.5, 7.0)
    assert sum("more than max_speed" in x for x in said) == 1
    assert loop_fields(out)["saturated"] == 1


# ---- rows, holds, flavours, streams, signing ---------------------------------------------


def test_tick_row_columns_are_its_fields_and_a_misspelt_one_is_an_error(tmp_path):
    assert TICK_COLUMNS == tuple(f.name for f in dataclasses.fields(TickRow))
    with pytest.raises(TypeError):
        TickRow(t=0.0, wall=0.0, vehicle=1, Thetaa=1.0)
    log = RunLog(tmp_path, echo=False)
    with pytest.raises(TypeError):
        log.tick({"t": 0.0})
    log.close()


def test_every_scalar_loop_output_field_has_its_tick_column():
    out = LoopOutput(np.zeros(3))
    scalars = [
        f.name
        for f in dataclasses.fields(LoopOutput)
        if isinstance(getattr(out, f.name), (bool, int, float))
    ]
    assert "saturated" in scalars
    missing = [name for name in scalars if name not in TICK_COLUMNS]
    assert missing == [], f"add these LoopOutput fields to bridge.logs.TickRow: {missing}"
    assert set(loop_fields(out)) >= set(scalars)
    TickRow(t=0.0, wall=0.0, vehicle=1, **loop_fields(out))  # every key is a column


def test_hold_tracker_kinds_counts_and_durations():
    said: list[str] = []
    h = HoldTracker(say=said.append)
    assert h.start("state", "stale", 1.0) and not h.start("state", "stale again", 1.5)
    assert h.start("obstacles", "blind", 2.0)  # another kind: the first ends quietly
    assert h.end(3.5) == pytest.approx(1.5)
    assert h.end(4.0) is None
    assert (h.count, dict(h.by_kind), h.total_s) == (2, {"state": 1, "obstacles": 1}, 2.5)
    assert said == ["HOLD: stale", "HOLD: blind", "RESUME after 1.50 s of hold (blind)"]


def test_flavour_modules_decode_and_name_our_mode():
    cm = px4.custom_mode(px4.MAIN_AUTO, px4.SUB_LAND)
    assert px4.decode(cm) == (4, 6) and mode_name("px4", cm) == "AUTO.LAND"
    assert px4.in_control_mode(px4.custom_mode(6)) and not px4.in_control_mode(cm)
    assert ardupilot.in_control_mode(4) and mode_name("ardupilot", 9) == "LAND"
    assert flavour("px4").is_manual("POSCTL") and flavour("ardupilot").is_manual("LOITER")
    assert not px4.is_manual("AUTO.LOITER")  # PX4's failsafe hold, re-entered, not a pilot
    with pytest.raises(ValueError):
        flavour("betaflight")


def test_stream_rates_are_requested_by_name():
    link = RecordingLink()
    request_rates(link, 1, position=50.0, attitude=20.0)
    cmds = link.commands()
    assert [(c.command, c.param1, c.param2) for c in cmds] == [
        (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, STREAM_MESSAGES["position"], 20000.0),
        (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, STREAM_MESSAGES["attitude"], 50000.0),
    ]
    with pytest.raises(TypeError, match="positon"):
        request_rates(link, 1, positon=50.0)


def test_signature_verifier_checks_the_signature_before_any_state():
    key = signing_key("k")
    rx = mavlink.MAVLink(None)
    rx.signing.secret_key = key
    rx.signing.timestamp = timestamp_now()
    check = SignatureVerifier(rx)

    def frame(k: bytes, ts: int) -> bytes:
        tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        tx.signing.secret_key, tx.signing.sign_outgoing = k, True
        tx.signing.link_id, tx.signing.timestamp = 0, ts
        return bytes(_heartbeat().pack(tx))

    now = timestamp_now()
    assert not check(frame(signing_key("x"), 2**48 - 2), 1, 1)
    assert rx.signing.stream_timestamps == {}  # the forged frame stored nothing
    assert not check(frame(key, now + 3600 * 100_000), 1, 1)  # an hour ahead
    assert check(frame(key, now), 1, 1) and not check(frame(key, now), 1, 1)
    assert check.counts == {
        "accepted": 1, "bad_signature": 1, "replay": 1, "future": 1, "short": 0
    }  # fmt: skip


# ---- prepare / landing decisions -----------------------------------------------------------


def test_regain_leaves_a_pilot_alone(tmp_path):
    _, rt, s, link, said = _runtime(tmp_path)
    link.deliver(_heartbeat(px4.custom_mode(3)))  # POSCTL
    ok, outcome = regain(rt, s)
    assert not ok and s.pilot and outcome == "pilot took over (vehicle 1 in POSCTL)"


def test_land_all_sends_nothing_to_a_silent_vehicle_and_does_not_wait(tmp_path):
    _, rt, s, link, said = _runtime(tmp_path)
    link.deliver(_heartbeat())
    link.deliver(_position(5.0))
    s.airborne = True
    s.action = Action(link, s.tel, rt.spin, rt.say)
    s.tel.last_heartbeat_wall = time.monotonic() - rt.m.lost_after - 1.0
    t0 = time.monotonic()
    assert land_all(rt) == EXIT_LINK
    assert time.monotonic() - t0 < 1.0
    assert link.commands() == []  # no NAV_LAND, no DO_SET_MODE
    assert any("no land command" in x for x in said)


class RecordingAction:
    """The Action steps prepare() calls, in order (the real ones need a vehicle to answer)."""

    def __init__(self) -> None:
        self.steps: list[str] = []

    def __getattr__(self, name: str):
        def step(*args, **kw) -> None:
            self.steps.append(name)

        return step


@pytest.mark.parametrize(
    ("flavour_name", "flying", "steps"),
    [
        ("px4", False, ["wait_ready", "wait_until", "arm", "takeoff", "enter_control_mode"]),
        ("ardupilot", False, ["wait_ready", "enter_control_mode", "arm", "takeoff"]),
        ("px4", True, ["wait_ready", "wait_until", "enter_control_mode"]),
    ],
)
def test_prepare_follows_each_flavours_flow(tmp_path, flavour_name, flying, steps):
    from bridge.phases.prepare import prepare

    _, rt, s, link, said = _runtime(tmp_path)
    s.ident = SimpleNamespace(system_id=1, flavour=flavour_name)
    s.tel.flavour = flavour_name
    link.deliver(_position(5.0))
    if flying:
        s.tel.armed, s.tel.relative_alt = True, 1.0
    s.action = RecordingAction()
    prepare(rt, s)
    assert s.action.steps == steps
    assert s.streaming and s.airborne
    mode = "OFFBOARD" if flavour_name == "px4" else "GUIDED"
    assert f"vehicle 1: switching to {mode}" in said


def test_landing_clearance_waits_for_an_obstacle_close_by(tmp_path):
    from bridge.phases.landing import SafeLanding

    m, rt, s, link, _ = _runtime(tmp_path)
    link.deliver(_position(5.0, (0.0, 0.0, -1.0)))  # world (0, 0, 1), 1 m up
    landing = SafeLanding(rt, NoObstacles(3), _follow(m, rt))
    far = np.array([[5.0, 0.0, 1.0]])
    near = np.array([[0.3, 0.0, 1.0]])
    still = np.zeros((1, 3))
    assert landing.clearance(s, far, still)[1]
    c, clear = landing.clearance(s, near, still)
    assert not clear and c.B < m.params.B_in0
    # Far now but coming at 2 m/s: not clear either (it would arrive during the descent).
    coming = np.array([[-2.0, 0.0, 0.0]])
    assert not landing.clearance(s, np.array([[2.0, 0.0, 1.0]]), coming)[1]


def test_pace_ticks_once_the_vehicle_moved_a_period_whatever_its_clock_estimate(tmp_path):
    """Strict lockstep just after OFFBOARD: the commander's clock had run ahead of the
    vehicle (by less than bridge.clock.OVERSHOOT_RESET_S, so it holds) at a rate estimate
    the standing world had dragged down, and the next tick was due on that clock. The
    vehicle's state of its next tick (one period of its own time) came, yet pace waited
    for the extrapolation and ticked only on the STILL_RESEND_S wall bound: seen 8 times
    at a follow start (0.25 s each, 2 s of a 3.5 s flight), in old and new code alike."""
    m, rt, s, link, said = _runtime(tmp_path)
    clock = s.tel.clock
    w = time.monotonic()
    for k in range(11):  # 0.2 vehicle s in the last wall second: rate 0.2
        clock.observe(5.0 + 0.02 * k, wall=w - 1.0 + 0.1 * k)
    seen = clock.t_last
    rt.tick_seen, rt._tick_restarts = seen, clock.restarts
    next_t = clock.now(wall=w + 0.5) + 2 * rt.period  # our clock, ahead of the vehicle
    clock.observe(seen + rt.period, wall=time.monotonic())  # the world's next tick
    assert clock.t_last > seen and clock.now() < next_t
    rt.pace(next_t, time.monotonic())
    assert rt.still_ticks == 0


def test_hold_stream_follows_the_vehicle_stamps_in_lockstep(tmp_path):
    """The hold stream between OFFBOARD and the follow start (and through any wait) in
    strict lockstep: our clock had run ahead of the vehicle (held, less than
    bridge.clock.OVERSHOOT_RESET_S) at a low rate estimate, so the next hold was due only
    on the one-period wall bound, though the world's next state (one period on in its
    own time) had come: the world ticked at about real time there (12 ticks of 23 ms at
    a follow start, 0.36 s of a 3.2 s strict flight). A hold goes once the vehicle's own
    stamps moved a period, as pace ticks."""
    m, rt, s, link, _ = _runtime(tmp_path)
    rt.o.rate = 5.0  # a 0.2 s period: the wall bound cannot come within the test
    clock = s.tel.clock
    w = time.monotonic()
    for k in range(11):  # 0.2 vehicle s in the last wall second: rate 0.2
        clock.observe(5.0 + 0.02 * k, wall=w - 1.0 + 0.1 * k)
    clock.now(wall=w + 2.0)  # our clock ran 0.4 s ahead of the vehicle's 5.2 s

    def holds() -> int:
        return sum(msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED" for msg in link.sent)

    s.streaming = True
    rt.spin(0.0)
    assert holds() == 1
    clock.observe(5.2 + rt.period, wall=time.monotonic())  # the world's next tick
    rt.spin(0.0)
    assert holds() == 2
    rt.spin(0.0)  # nothing moved: no second hold for the same state
    assert holds() == 2


@pytest.mark.parametrize("z_enu", [0.0125, 0.4567, 1.0, 3.21])
def test_home_from_global_position_is_the_simulators_home_to_the_millimetre(z_enu):
    """Without HOME_POSITION (lost, 0.5 Hz) the commander's home AMSL for PX4's takeoff
    param 7 is GLOBAL_POSITION_INT's alt - relative_alt: both in mm from one sample, so
    it is the simulator's home to within 1 mm (rounding), wherever the vehicle is."""
    from sim.sitl import telemetry as tm

    home_enu = np.array([-2.2, -0.3, 0.0125])
    state = SimpleNamespace(
        pos=np.array([-2.0, -0.1, z_enu]),
        vel=np.array([0.1, -0.2, 0.3]),
        quat_xyzw=np.array([0.0, 0.0, 0.0, 1.0]),
        omega_body=np.zeros(3),
        t=4.0,
    )
    snap = tm.snapshot(4.0, state, home_enu)
    home = tm.Home()
    link = RecordingLink()
    tel = Telemetry(link, 1, "px4")
    link.deliver(tm.global_position_int(snap, home))
    assert tel.home_amsl is None  # no HOME_POSITION: the estimate is used
    sim_home = home.alt + home_enu[2]  # where the simulator measures param 7 from
    assert abs(tel.home_altitude_amsl - sim_home) <= 1e-3 + 1e-9
    link.deliver(tm.home_position(snap, home))
    assert abs(tel.home_altitude_amsl - sim_home) <= 0.5e-3 + 1e-9
