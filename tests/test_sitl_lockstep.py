"""The simulator's clock against real processes over 127.0.0.1 (sim/sitl/runtime.py):

- strict lockstep in OFFBOARD: a paused commander (SIGSTOP) finds the world where it
  left it, the stall is counted, and its clock does not fly on obstacles predicted
  over the pause (bridge/clock.py steps back to the vehicle's time);
- a dead commander (SIGKILL) in strict lockstep: the world waits, then runs free after
  the offboard timeout and PX4's offboard-loss failsafe holds and lands the vehicle;
- the free-running guard: a client that cannot keep the setpoint rate at 8x makes the
  simulator switch to lockstep and say so; at real time it does not.

Nothing here asserts a wall duration: the waits are bounded, the checks are on the
vehicle clock, the simulator's counters and its ground truth.
"""

from __future__ import annotations

import math
import select
import signal
import time

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from flightlab.flights import LOCKSTEP_OFFBOARD_TIMEOUT
from tests.flight_harness import fly
from tests.sitl_process import SitlProcess

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(180)]

RATE = 25.0
PERIOD = 1.0 / RATE
PAUSE_S = 0.8  # wall seconds the commander is stopped (16 x the old 50 ms fallback)
STATE_TIMEOUT = 0.5  # the mission's: the commander holds on a state older than this

MISSION = """
scenario = "{scenario}"
takeoff_altitude = 1.0
duration = {duration}
[obstacles]
source = "none"
[link]
state_timeout = {state_timeout}
"""


def _open_circle(tmp_path):
    """A unit circle at 1 m and nothing in the way (a scenario file)."""
    path = tmp_path / "open-circle.toml"
    path.write_text(
        'name = "open-circle"\ndimension = 2\naltitude = 1.0\nduration = 30.0\n'
        'start = [0.2, -0.3]\n[curve]\nkind = "circle"\nradius = 1.0\n[params]\nv_r = 1.0\n'
    )
    return str(path)


def test_strict_lockstep_waits_for_a_paused_commander(tmp_path):
    """SIGSTOP of the commander for 0.8 s wall while it follows. The lockstep of before
    ran the world on after 50 ms (the vehicle flew its held setpoint for up to 0.75 s);
    now the world waits, the wait is counted as a stall, and the commander's next tick
    sees fresh state: no hold, state never older than a few ticks."""
    seen = {}

    def pause(f):
        assert f.commander.wait_for("following the field", 60), f.commander.text
        time.sleep(0.2)  # 30 s of following take > 2 s wall even at 15x: still following
        f.commander.proc.send_signal(signal.SIGSTOP)
        time.sleep(PAUSE_S)
        f.commander.proc.send_signal(signal.SIGCONT)
        seen["paused"] = True

    sc = _open_circle(tmp_path)
    # 1 s, not the 0.5 s of the other flights: at ~15x a commander descheduled 35 ms
    # between a state and its tick extrapolates its clock 0.52 s past it (seen once at
    # load 2.5: a hold) while the lockstep world waits. That is the clock's estimate
    # under load, not the pause; the pause's old failure read 2.3 s and still fails.
    timeout_s = 2.0 * STATE_TIMEOUT
    mission = MISSION.format(scenario=sc, duration=30.0, state_timeout=timeout_s)
    res = fly(tmp_path, sc, mission, lockstep=True, during=pause, timeout=120)
    assert seen.get("paused") and res.rc == 0, res.text
    lock = res.lockstep
    print("lockstep", lock, "clock", res.summary["vehicles"][0])
    assert lock["stalls"] >= 1 and lock["max_wait_s"] >= 0.9 * PAUSE_S, lock
    assert lock["fallbacks"] == 0, lock
    assert res.summary["holds"] == 0, res.text  # a state older than timeout_s holds
    rows = res.follow_rows()
    ages = np.array([float(r["state_age"]) for r in rows])
    # The old clock, held at its extrapolation over the pause, gave ages of seconds
    # (rate x pause: 2.3 s measured); under load a tick's state is up to ~0.3 s old as
    # the clock's rate estimate settles after OFFBOARD (measured 0.31 s at load 7).
    assert ages.max() < timeout_s, ages.max()
    t = np.array([float(r["t"]) for r in rows])
    # The mission's 30 s were flown in vehicle time: the extrapolated pause (rate x
    # pause, 16.7 s seen) must not count as following.
    t0, t1 = res.follow_window()
    assert t1 - t0 >= 0.95 * 30.0, (t0, t1)
    gaps = np.diff(t)
    # The world stood still: no tick-to-tick jump in vehicle time over the pause like
    # the old clock's (rate x pause, 13 s seen); at most the 0.25 s the clock may run
    # ahead before it steps back (bridge.clock.OVERSHOOT_RESET_S) and a tick.
    assert np.abs(gaps).max() < 0.5, np.abs(gaps).max()
    assert res.truth["collisions"] == 0


HOLDS = 4  # times the telemetry is held back while the commander follows
HOLD_S = 0.35  # wall s each time: past the commander's resend bound (STILL_RESEND_S)


def test_a_resend_to_a_slow_world_does_not_step_it_twice(tmp_path):
    """The vehicle's telemetry held back 0.35 s wall (a proxy), four times while the
    commander follows: to the commander the world looks slow, and after STILL_RESEND_S
    it sends its setpoint again on the same state. The world had stepped on the first
    one; stepping on the resend too put it a tick ahead, and a later tick saw the
    vehicle's stamp move two periods (a missed tick; 1 each in two CI flights of the
    paper's dynamic scenarios, 0-3 in flights with the simulator SIGSTOPped). The resend
    names the state it was computed on, and the world steps once per state."""
    proxy_stats = {}

    def slow_world(f):
        assert f.commander.wait_for("following the field", 60), f.commander.text
        time.sleep(0.2)
        for _ in range(HOLDS):
            f.proxies[0].hold_down(HOLD_S)
            time.sleep(HOLD_S + 0.15)
        proxy_stats["held"] = HOLDS

    sc = _open_circle(tmp_path)
    mission = MISSION.format(scenario=sc, duration=30.0, state_timeout=2.0)
    res = fly(tmp_path, sc, mission, lockstep=True, during=slow_world, proxy={}, timeout=120)
    assert proxy_stats.get("held") == HOLDS and res.rc == 0, res.text
    sm = res.summary
    print("commander", {k: sm[k] for k in ("ticks", "missed_ticks", "still_ticks")})
    print("lockstep", res.lockstep, "vehicle", res.sim_stats["vehicles"][0])
    assert sm["outcome"] == "completed (duration)", sm
    assert sm["still_ticks"] >= HOLDS, sm  # the commander did resend on each hold
    # The vehicle time of the state each tick computed on (the row's time less the
    # state's age): one world tick (10 physics steps, 1.04 periods) from tick to tick,
    # or none for a resend; two (measured 2.07-2.08, five a flight) was a world that
    # had stepped on a resend, whether or not the late tick counted as missed.
    rows = [r for r in res.follow_rows() if r["mode"] == "follow"]
    state_t = np.array([float(r["t"]) - float(r["state_age"]) for r in rows])
    moved = np.diff(state_t) / PERIOD
    assert moved.max() < 1.5, np.sort(moved)[-8:]
    assert sm["missed_ticks"] == 0, sm
    # Each resend reached a world that had stepped on the first setpoint of its state.
    assert res.sim_stats["vehicles"][0]["repeated_setpoints"] >= HOLDS, res.sim_stats


def test_dead_commander_in_strict_lockstep_gets_the_offboard_failsafe(tmp_path):
    """SIGKILL while following: the world waits LOCKSTEP_OFFBOARD_TIMEOUT wall seconds
    for a setpoint (standing still), then runs free at real time; after COM_OF_LOSS_T
    (1 s vehicle) PX4 holds, after COM_FAIL_ACT_T (2 s) it lands and disarms."""
    state = {}

    def kill(f):
        assert f.commander.wait_for("following the field", 60), f.commander.text
        time.sleep(0.5)
        f.commander.proc.send_signal(signal.SIGKILL)
        f.commander.proc.wait(5)
        mon = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{f.cmd_ports[0]}", source_system=250, dialect="ardupilotmega"
        )
        try:
            # The vehicle clock while the world waits (SYSTEM_TIME every 20 ms wall):
            # how long it stood still, until it moves by more than 0.2 s.
            first = None
            end = time.monotonic() + LOCKSTEP_OFFBOARD_TIMEOUT + 20.0
            while time.monotonic() < end:
                m = mon.recv_match(type=["SYSTEM_TIME", "LOCAL_POSITION_NED"], blocking=True,
                                   timeout=1.0)  # fmt: skip
                if m is None or m.get_srcSystem() != 1:
                    continue
                if first is None:
                    first = (time.monotonic(), m.time_boot_ms / 1000.0)
                elif m.time_boot_ms / 1000.0 > first[1] + 0.2:
                    state["standstill"] = (time.monotonic() - first[0], first[1])
                    break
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

    sc = _open_circle(tmp_path)
    mission = MISSION.format(scenario=sc, duration=300.0, state_timeout=STATE_TIMEOUT)
    res = fly(tmp_path, sc, mission, lockstep=True, sim_args=["--param", "COM_FAIL_ACT_T=2"],
              during=kill, timeout=10)  # fmt: skip
    assert res.rc == -signal.SIGKILL
    assert state.get("disarmed"), "the vehicle never disarmed after the commander died"
    lock = res.lockstep
    print("lockstep", lock)
    assert lock["fallbacks"] == 1, lock
    # The world stood still after the kill (running free at real time it would have
    # flown on as many seconds as it waited) and ran free from there at the fallback.
    wall, t_still = state["standstill"]
    print("vehicle clock stood still for", wall, "s wall at t =", t_still)
    assert wall >= 1.0, state  # LOCKSTEP_OFFBOARD_TIMEOUT (3 s) less the monitor's start
    assert abs(lock["fallback_t"][0] - t_still) < 0.1, (lock, t_still)
    # ticks.csv loses its last buffered rows to the SIGKILL: the failsafe is timed from
    # the vehicle time the world stood at, which is where the setpoints stopped.
    t_last = t_still
    c = res.truth_cols
    mode = c["v0_mode"]
    after = c["t"] > t_last
    hold = np.flatnonzero(after & (mode == "hold"))
    land = np.flatnonzero(after & (mode == "land"))
    assert hold.size and land.size, list(zip(c["t"][after][::10], mode[after][::10]))
    t_hold, t_land = c["t"][hold[0]], c["t"][land[0]]
    assert 0.5 <= t_hold - t_last <= 1.6, (t_last, t_hold)  # COM_OF_LOSS_T = 1 s
    assert 1.5 <= t_land - t_hold <= 2.6, (t_hold, t_land)  # COM_FAIL_ACT_T = 2 s
    v = res.sim_stats["vehicles"][0]
    assert not v["armed"] and -v["pos_ned"][2] < 0.2, res.sim_stats
    assert res.truth["collisions"] == 0


def _take_off(sitl: SitlProcess) -> None:
    """Arm and take off (AUTO.TAKEOFF to the scenario's 1.5 m); returns above 1.3 m."""
    arm, takeoff = mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_NAV_TAKEOFF
    assert sitl.recv(0, "HEARTBEAT", timeout=10) is not None
    assert sitl.command_long(0, arm, 1).result == mavlink.MAV_RESULT_ACCEPTED
    nan = math.nan
    assert sitl.command_long(0, takeoff, 0, 0, 0, nan, nan, nan, nan).result == 0
    up = sitl.recv(0, "LOCAL_POSITION_NED", timeout=20, condition=lambda m: m.z < -1.3)
    assert up is not None, "takeoff altitude not reached"


def _offboard(sitl: SitlProcess, wall_period: float, seconds: float) -> None:
    """Arm, take off (AUTO.TAKEOFF to 1.5 m), switch to OFFBOARD, then stream a hover
    for ``seconds`` of wall time at ``wall_period`` (a commander of that speed)."""
    _take_off(sitl)
    # The proof-of-life stream at the client's own speed too: the guard judges from arming.
    ack = sitl.enter_offboard(0, rate=1.0 / wall_period)
    assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED, ack
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        sitl.send_velocity(0, 0.0, 0.0, 0.0)
        time.sleep(wall_period)


def test_free_running_guard_switches_to_lockstep_when_the_commander_falls_behind():
    """At 8x real time a client streaming every 20 ms wall gives 6 Hz of vehicle time
    against 25 Hz asked: the simulator switches to lockstep at 1/25 s per setpoint, says
    so on stderr and in its EXIT counters, and from then on advances one period per
    setpoint."""
    args = ["--setpoint-rate", f"{RATE:g}", "--param", "MIS_TAKEOFF_ALT=1.5"]
    with SitlProcess(speed=8.0, args=args) as sitl:
        _offboard(sitl, 0.02, 2.0)
        sitl.drain(0)
        times = []
        for _ in range(10):
            sitl.send_velocity(0, 0.0, 0.0, 0.0)
            m = sitl.recv(0, "SYSTEM_TIME", timeout=2.0,
                          condition=lambda m: not times or m.time_boot_ms > times[-1])  # fmt: skip
            assert m is not None
            times.append(m.time_boot_ms)
        sitl.stop()
        stats, err = sitl.exit_stats, sitl.log_text()
    guard = stats["pacing"]["guard"]
    print(guard, stats["lockstep"])
    assert guard is not None and guard["asked_hz"] == RATE, stats["pacing"]
    assert guard["achieved_hz"] < 0.8 * RATE, guard
    assert stats["pacing"]["lockstep"] and stats["lockstep"]["strict_steps"] >= 10
    assert "free-running guard" in err and "switching to lockstep" in err, err[-2000:]
    steps = np.diff(times)
    tick_ms = 1000 * round(PERIOD * 240) / 240  # whole physics steps (1/240 s) per tick
    assert np.all(np.abs(steps - tick_ms) <= 1), steps  # one tick per setpoint


def test_free_running_guard_judges_silence_after_arming():
    """At --speed max a commander that streamed before arming and then fell silent (the
    demo's flight once: descheduled after its ARM was accepted) never gave the guard the
    two armed setpoints it judged a rate from, and PX4's COM_DISARM_PRFLT (10 vehicle s,
    milliseconds at max speed) disarmed the vehicle under it. Silence after arming is
    judged too: the switch comes at once, the armed vehicle waits for its commander."""
    args = ["--setpoint-rate", f"{RATE:g}"]
    arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    with SitlProcess(speed="max", args=args) as sitl:
        assert sitl.recv(0, "HEARTBEAT", timeout=10) is not None
        for _ in range(5):  # a sparse proof-of-life stream, as a slow commander's
            sitl.send_velocity(0, 0.0, 0.0, 0.0)
            time.sleep(0.02)
        assert sitl.command_long(0, arm, 1).result == mavlink.MAV_RESULT_ACCEPTED
        time.sleep(0.5)  # silent: hundreds of vehicle seconds if the world ran on
        hb = sitl.recv(0, "HEARTBEAT", timeout=5.0)
        sitl.stop()
        stats, err = sitl.exit_stats, sitl.log_text()
    guard = stats["pacing"]["guard"]
    print(guard, stats["lockstep"])
    assert guard is not None and guard["achieved_hz"] < 0.8 * RATE, stats["pacing"]
    assert "Disarmed: no takeoff" not in err, err[-2000:]
    assert hb is not None and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, hb
    assert stats["vehicles"][0]["armed"], stats["vehicles"]


def test_free_running_guard_leaves_a_commander_that_keeps_up_alone():
    """At real time the guard is off (the commander is the speed of a real vehicle); at 2x
    a client that streams at 25 Hz of vehicle time keeps up: no switch."""
    args = ["--setpoint-rate", f"{RATE:g}", "--param", "MIS_TAKEOFF_ALT=1.5"]
    with SitlProcess(speed=2.0, args=args) as sitl:
        _offboard(sitl, 0.5 * PERIOD / 2.0, 2.5)  # 50 Hz of vehicle time, twice the rate
        sitl.stop()
        stats = sitl.exit_stats
    assert stats["pacing"]["guard"] is None and not stats["pacing"]["lockstep"], stats["pacing"]


@pytest.mark.timeout(300)
def test_commander_ticks_once_per_lockstep_tick_with_a_lidar(tmp_path):
    """Lockstep at 25 Hz with the 16-row lidar (hundreds of returns a scan, 10 Hz): the
    simulator moves one tick per setpoint, so every commander tick in OFFBOARD must be
    one tick of the world. Measured before the fix: 47 ticks per vehicle second, 485
    commander ticks against 298 world ticks: the commander ticked on its extrapolated
    clock and on its one-period wall bound while the world (slowed by the scans) had not
    moved, and two setpoints reached the world in one wait (one of them never flown)."""
    from flightlab.reproduce_sensing_flights import mission_for

    mission, sim_args = mission_for("paper-3d-dynamic", "lidar", 8.0)
    res = fly(tmp_path, "paper-3d-dynamic", mission, lockstep=True, sim_args=sim_args,
              timeout=240.0)  # fmt: skip
    assert res.rc == 0, res.text
    sm, lock = res.summary, res.lockstep
    keys = ("ticks", "missed_ticks", "achieved_rate_hz", "still_ticks")
    print("commander", {k: sm[k] for k in keys})
    print("lockstep", lock)
    # Every setpoint of the follow and the landing went out in OFFBOARD, where each one
    # is a world tick (the stream before OFFBOARD ticks the world too, hence <=).
    assert sm["ticks"] <= lock["strict_steps"], (sm["ticks"], lock)
    t = np.array([float(r["t"]) for r in res.ticks if r["mode"] in ("follow", "hold")])
    rate = (len(t) - 1) / (t[-1] - t[0])
    assert rate <= 1.02 * RATE, rate  # ticks per vehicle second, against 25 Hz asked
    assert res.truth["collisions"] == 0


def test_strict_tick_sends_its_observations_before_its_state():
    """In offboard control each strict tick's obstacle observations (poses at 50 Hz, the
    point scans) reach the client in the datagrams up to the one with that tick's state
    (SYSTEM_TIME), and none is newer than it or left for a later tick: a commander that
    ticks once it has read the state's datagram has read exactly the observations up to
    it. (The simulator may send them while it steps, before the state.)"""
    args = ["--lockstep", "--lockstep-dt", f"{PERIOD:g}", "--lockstep-timeout", "0.05",
            "--lockstep-offboard-timeout", "3", "--param", "MIS_TAKEOFF_ALT=1.5"]  # fmt: skip
    with SitlProcess("paper-3d-dynamic", speed=1.0, args=args, rates={}) as sitl:
        _take_off(sitl)
        ack = sitl.enter_offboard(0)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED, ack
        sock = sitl.conns[0].port
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        sitl.drain(0)
        tick_t = None  # vehicle ms of the last tick's state
        cycles, poses, scans = 0, 0, set()
        late = []
        for _ in range(60):
            sitl.send_velocity(0, 0.0, 0.0, 0.0)
            seen: list[float] = []
            t_new = None
            deadline = time.monotonic() + 5.0
            while t_new is None and time.monotonic() < deadline:
                if not select.select([sock], [], [], 1.0)[0]:
                    continue
                # whole datagrams: what a commander has read when the state's is in
                for m in parser.parse_buffer(sock.recv(65535)) or []:
                    kind, src = m.get_type(), m.get_srcSystem()
                    if src == 200 and kind == "ODOMETRY":
                        seen.append(m.time_usec * 1e-3)
                        poses += 1
                    elif src == 200 and kind == "OBSTACLE_DISTANCE_3D":
                        seen.append(float(m.time_boot_ms))
                        scans.add(m.time_boot_ms)
                    elif src == 1 and kind == "SYSTEM_TIME":
                        if tick_t is None or m.time_boot_ms > tick_t:
                            t_new = float(m.time_boot_ms)
            assert t_new is not None, "no state after a setpoint"
            if tick_t is not None:
                cycles += 1
                late += [s for s in seen if not tick_t - 1.0 < s <= t_new + 1.0]
                assert seen, f"no observation between {tick_t} and {t_new} ms"
            tick_t = t_new
    assert cycles >= 50 and not late, (cycles, late[:10])
    # 50 Hz poses over the ticks of 1/24 s; the 10 Hz scans as the publisher's rate limit
    # (judged at the ticks' times) lets them through: 100 and 150 ms apart, one a 3 ticks
    assert poses >= 0.9 * 50.0 * cycles / 24.0 and len(scans) >= 0.9 * cycles / 3.0, (poses, scans)
