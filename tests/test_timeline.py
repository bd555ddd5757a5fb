"""flightvf.timeline (off unless FLIGHTVF_TIMELINE is set) and the bench's merge of the
simulator's and the commander's timelines into the critical path of a lockstep tick."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from flightvf.timeline import ENV, Timeline

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    spec = importlib.util.spec_from_file_location(
        "bench_lockstep", ROOT / "bench/bench_lockstep.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_off_without_the_variable_and_written_with_it(tmp_path, monkeypatch):
    monkeypatch.delenv(ENV, raising=False)
    assert Timeline.from_env("sim") is None
    monkeypatch.setenv(ENV, str(tmp_path / "tl"))
    tl = Timeline.from_env("sim")
    tl.mark("sent", 5)
    tl.mark("sent")
    path = tl.write()
    data = json.loads(path.read_text())
    assert path.name.startswith("sim-") and data["sent"][0] == 5 and data["sent"][1] > 5


def test_marks_carry_cpu_time_and_collections_are_marked(tmp_path):
    import gc

    tl = Timeline(tmp_path, "cmd")
    try:
        tl.mark("a")
        sum(i * i for i in range(200_000))  # CPU work between the marks
        tl.mark("b")
        gc.collect()
    finally:
        tl.close()
    gc.collect()  # not marked any more
    data = json.loads(tl.write().read_text())
    assert data["cpu:b"][0] > data["cpu:a"][0]
    assert len(data["gc2_start"]) == len(data["gc2_stop"]) == 1
    assert data["gc2_start"][0] <= data["gc2_stop"][0]


def _five_cycles(split: bool) -> tuple[dict[str, list[int]], dict[str, list[int]]]:
    """Two timelines of five strict cycles: the simulator 800 us (with ``split``, the
    setpoint read 30 us before the tick, stepping 450, telemetry 320), the wake-up 50,
    the commander 400 (its pacing 100), the wake-up back 60."""
    us = 1000  # ns
    sim: dict[str, list[int]] = {k: [] for k in ("sp_rx", "tick", "stepped", "sent", "idle")}
    if not split:
        del sim["tick"], sim["stepped"]
    cmd: dict[str, list[int]] = {
        k: [] for k in ("idle", "state_rx", "paced", "sp_sent", "tick_done")
    }
    t = 0
    for _ in range(5):
        sim["sp_rx"].append(t)
        if split:
            sim["tick"].append(t + 30 * us)
            sim["stepped"].append(t + 480 * us)
        sim["sent"].append(t + 800 * us)
        sim["idle"].append(t + 900 * us)
        cmd["state_rx"].append(t + 850 * us)
        cmd["paced"].append(t + 950 * us)
        cmd["sp_sent"].append(t + 1250 * us)
        cmd["tick_done"].append(t + 1300 * us)
        cmd["idle"].append(t + 1310 * us)
        t += 1310 * us
    sim["sp_rx"].append(t)
    return sim, cmd


def test_critical_path_splits_each_cycle():
    cp = _bench().critical_path(*_five_cycles(split=False))
    assert cp["cycles"] == 5 and cp["left_out"] == 0
    assert cp["sim_path"] == 800 and cp["wake_cmd"] == 50 and cp["cmd_path"] == 400
    assert cp["cmd_pace"] == 100 and cp["wake_sim"] == 60 and cp["cycle"] == 1310
    assert cp["sim_after"] == 100 and cp["cmd_after"] == 50
    assert cp["sim_step"] is None  # a timeline without the tick's marks


def test_critical_path_splits_the_simulators_part_where_it_is_marked():
    cp = _bench().critical_path(*_five_cycles(split=True))
    assert cp["cycles"] == 5 and cp["sim_path"] == 800
    assert cp["sim_rx"] == 30 and cp["sim_step"] == 450 and cp["sim_tx"] == 320


def test_tail_breakdown_gives_each_long_tick_its_cause():
    """Synthetic cycles of 1000 us (sim 500, wake 100, pace 100, work 200, wake 100);
    every fourth has a scan (+400 us of simulator CPU, +300 of commander tracking), one
    a 200 us simulator collection, one 300 us of the simulator preempted, one the
    commander's last tick's work still running when the state came (+150 us)."""
    us = 1000
    sim: dict[str, list[int]] = {k: [] for k in ("sp_rx", "tick", "sent", "idle", "scan")}
    cmd: dict[str, list[int]] = {
        k: [] for k in ("idle", "state_rx", "paced", "sp_sent", "tick_done", "scan")
    }
    sim.update({"cpu:tick": [], "cpu:sent": [], "gc0_start": [], "gc0_stop": []})
    cmd.update({"cpu:paced": [], "cpu:sp_sent": []})
    t = cpu_s = cpu_c = 0
    for k in range(40):
        scan, gc, pre, busy = k % 4 == 1, k == 6, k == 10, k == 14
        sim_work = 500 + 400 * scan + 200 * gc
        sim_wall = sim_work + 300 * pre
        sim["sp_rx"].append(t)
        sim["tick"].append(t)
        sim["cpu:tick"].append(cpu_s)
        if gc:
            sim["gc0_start"].append(t + 100 * us)
            sim["gc0_stop"].append(t + 300 * us)
        s = t + sim_wall * us
        sim["sent"].append(s)
        cpu_s += sim_work * us
        sim["cpu:sent"].append(cpu_s)
        if scan:
            sim["scan"].append(s + 10 * us)
        sim["idle"].append(s + 50 * us)
        cmd["idle"].append(s + (150 * us if busy else -10 * us))
        r = s + (250 if busy else 100) * us
        p = r + 100 * us
        cmd["state_rx"].append(r)
        cmd["paced"].append(p)
        cmd["cpu:paced"].append(cpu_c)
        if scan:
            cmd["scan"].append(p + 1 * us)
        c = p + (200 + 300 * scan) * us
        cpu_c += c - p
        cmd["sp_sent"].append(c)
        cmd["cpu:sp_sent"].append(cpu_c)
        cmd["tick_done"].append(c + 50 * us)
        t = c + 100 * us
    sim["sp_rx"].append(t)
    tb = _bench().tail_breakdown(sim, cmd)
    assert tb["cycles"] == 40 and tb["cycle_us"]["p50"] == 1000.0
    ex = {k: pytest.approx(v, abs=0.06) for k, v in tb["cause_excess_us"].items()}
    assert ex["sim_scan"] == 10 * 400 / 40 and ex["cmd_scan"] == 10 * 300 / 40
    assert ex["sim_gc"] == 200 / 40 and ex["sim_preempted"] == (300 - 50) / 40
    assert ex["sim_work"] == 50 / 40  # preemption up to the allowance is not counted
    assert ex["cmd_after"] == 150 / 40
    assert tb["ticks_with"]["sim_scan"] == 10 and tb["ticks_with"]["cmd_scan"] == 10
    assert tb["ticks_with"]["gc_sim"] == 1 and tb["gc"]["sim"]["collections"] == 1
    assert abs(sum(tb["cause_share"].values()) - 1.0) < 0.01
