"""flightvf.busy_poll on real sockets and real processes: what it reports and when it
backs off (no wall durations are asserted, only which way each wait went)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import pytest

from flightvf import busy_poll as bp


@pytest.fixture
def pair():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield rx, tx
    rx.close()
    tx.close()


def test_a_waiting_datagram_is_a_hit(pair):
    rx, tx = pair
    busy = bp.BusyPoll([rx.fileno()], mode="on")
    tx.sendto(b"x", rx.getsockname())
    assert busy.wait(time.perf_counter() + 5.0)  # returns at once, long before the bound
    assert busy.stats.spins == 1 and busy.stats.hits == 1
    assert rx.recv(16) == b"x"


def test_nothing_comes_spins_to_the_deadline_then_says_so(pair):
    rx, _tx = pair
    busy = bp.BusyPoll([rx.fileno()], mode="on")
    until = time.perf_counter() + 0.002
    assert not busy.wait(until)
    assert time.perf_counter() >= until
    assert busy.stats.spins == 1 and busy.stats.hits == 0


def test_off_never_spins(pair):
    rx, tx = pair
    busy = bp.BusyPoll([rx.fileno()], mode="off")
    tx.sendto(b"x", rx.getsockname())
    assert not busy.enabled
    assert not busy.wait(time.perf_counter() + 5.0)
    assert busy.stats.spins == 0


def test_a_past_deadline_does_not_spin(pair):
    rx, _tx = pair
    busy = bp.BusyPoll([rx.fileno()], mode="on")
    assert not busy.wait(time.perf_counter() - 1.0)
    assert busy.stats.spins == 0


def test_auto_needs_two_cpus():
    before = os.sched_getaffinity(0)
    try:
        os.sched_setaffinity(0, {min(before)})
        assert not bp.BusyPoll(mode="auto").enabled
        assert bp.BusyPoll(mode="on").enabled  # forced: still backs off (below)
    finally:
        os.sched_setaffinity(0, before)
    assert bp.BusyPoll(mode="auto").enabled == (len(before) >= 2)


def test_bad_mode_and_bound_are_refused():
    with pytest.raises(ValueError, match="mode"):
        bp.BusyPoll(mode="always")
    with pytest.raises(ValueError, match="bound"):
        bp.BusyPoll(bound=float("nan"))
    assert not bp.BusyPoll(mode="on", bound=0.0).enabled


def test_spins_that_rarely_hit_back_off(pair):
    rx, _tx = pair
    busy = bp.BusyPoll([rx.fileno()], mode="on", bound=0.0002)
    results = [busy.wait(time.perf_counter() + 0.0002) for _ in range(200)]
    assert not any(results)
    # the moving hit rate fell below HIT_RATE_MIN: most waits then blocked at once
    assert busy.stats.skipped > busy.stats.spins
    assert busy.stats.spins + busy.stats.skipped == 200


def test_a_spin_that_shares_its_core_backs_off(pair):
    """Pinned to one CPU with a busy process on it: the spin is descheduled (sched_yield
    hands the core over), counted as preempted, and the next waits block at once."""
    rx, _tx = pair
    before = os.sched_getaffinity(0)
    cpu = min(before)
    hog = subprocess.Popen(
        [sys.executable, "-c", f"import os; os.sched_setaffinity(0, {{{cpu}}})\nwhile 1: pass"]
    )
    try:
        os.sched_setaffinity(0, {cpu})
        busy = bp.BusyPoll([rx.fileno()], mode="on", bound=0.2)
        assert not busy.wait(time.perf_counter() + 0.2)
        assert busy.stats.preempted == 1
        # inside the pause (MIN_BACKOFF_S of wall time: these waits take microseconds)
        skipped = [busy.wait(time.perf_counter() + 0.2) for _ in range(8)]
        assert not any(skipped) and busy.stats.skipped == 8
        assert busy.stats.spins == 1
    finally:
        os.sched_setaffinity(0, before)
        hog.kill()
        hog.wait()


def test_default_mode_from_the_environment(monkeypatch):
    monkeypatch.setenv(bp.ENV, "off")
    assert bp.default_mode() == "off"
    monkeypatch.setenv(bp.ENV, "nonsense")
    assert bp.default_mode() == "auto"
    monkeypatch.delenv(bp.ENV)
    assert bp.default_mode() == "auto"


@pytest.mark.sitl
@pytest.mark.timeout(240)
@pytest.mark.parametrize("mode", ["on", "off"])
def test_a_lockstep_flight_with_busy_poll_forced_on_or_off(tmp_path, mode):
    """The simulator and the commander as processes over 127.0.0.1, strict lockstep, the
    busy-poll forced by their flags: the flight is flown either way, each side reports
    the mode it ran, and off never spins (on spins at least at the first hand-over)."""
    from tests.flight_harness import fly

    sc = tmp_path / "open-circle.toml"
    sc.write_text(
        'name = "open-circle"\ndimension = 2\naltitude = 1.0\nduration = 30.0\n'
        'start = [0.2, -0.3]\n[curve]\nkind = "circle"\nradius = 1.0\n[params]\nv_r = 1.0\n'
    )
    mission = (
        f'scenario = "{sc}"\ntakeoff_altitude = 1.0\nduration = 3.0\n[obstacles]\nsource = "none"\n'
    )
    flags = ["--busy-poll", mode]
    res = fly(tmp_path, str(sc), mission, lockstep=True, sim_args=flags, cmd_args=flags)
    assert res.rc == 0, res.text
    sim, cmd = res.sim_stats["busy_poll"], res.summary["busy_poll"]
    for side in (sim, cmd):
        assert side["mode"] == mode and side["enabled"] == (mode == "on"), side
        assert side["hits"] <= side["spins"]
        if mode == "off":
            assert side["spins"] == side["skipped"] == 0, side
        else:
            assert side["spins"] >= 1, side
    assert res.lockstep["strict_steps"] > 0 and res.lockstep["fallbacks"] == 0


def test_a_wait_past_its_deadline_does_not_use_up_the_back_off(pair):
    """``skipped`` counts the waits that would have spun; the simulator's rounds far
    from a hand-over (deadline passed) are not among them."""
    rx, _tx = pair
    busy = bp.BusyPoll([rx.fileno()], mode="on", bound=0.0002)
    busy._bad_spin()
    for _ in range(100):
        assert not busy.wait(time.perf_counter() - 1.0)
    assert busy.stats.skipped == 0
    skipped = [busy.wait(time.perf_counter() + 0.0002) for _ in range(8)]
    assert not any(skipped) and busy.stats.skipped == 8 and busy.stats.spins == 0


def test_after_a_burst_of_contention_the_spin_comes_back_within_the_longest_back_off(pair):
    """The back-off is a wall-clock pause: contention at a flight's start (imports, the
    other helpers' work) made eight spins in a row descheduled, and a back-off counted
    in waits (512 at most, about one a tick) kept the spin off for the rest of the
    flight, the cores long free again."""
    rx, tx = pair
    busy = bp.BusyPoll([rx.fileno()], mode="on")
    for _ in range(12):
        busy._bad_spin()
    time.sleep(bp.MAX_BACKOFF_S * 1.05)
    tx.sendto(b"x", rx.getsockname())
    assert busy.wait(time.perf_counter() + 1.0)
    assert busy.stats.spins == 1
