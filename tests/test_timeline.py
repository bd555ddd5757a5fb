"""flightvf.timeline (off unless FLIGHTVF_TIMELINE is set) and the bench's merge of the
simulator's and the commander's timelines into the critical path of a lockstep tick."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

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


def test_critical_path_splits_each_cycle():
    us = 1000  # ns
    sim: dict[str, list[int]] = {"sp_rx": [], "sent": [], "idle": []}
    cmd: dict[str, list[int]] = {
        k: [] for k in ("idle", "state_rx", "paced", "sp_sent", "tick_done")
    }
    t = 0
    for _ in range(5):  # sim 800 us, wake 50, commander 400 (pace 100), wake 60
        sim["sp_rx"].append(t)
        sim["sent"].append(t + 800 * us)
        sim["idle"].append(t + 900 * us)
        cmd["state_rx"].append(t + 850 * us)
        cmd["paced"].append(t + 950 * us)
        cmd["sp_sent"].append(t + 1250 * us)
        cmd["tick_done"].append(t + 1300 * us)
        cmd["idle"].append(t + 1310 * us)
        t += 1310 * us
    sim["sp_rx"].append(t)
    cp = _bench().critical_path(sim, cmd)
    assert cp["cycles"] == 5 and cp["left_out"] == 0
    assert cp["sim_path"] == 800 and cp["wake_cmd"] == 50 and cp["cmd_path"] == 400
    assert cp["cmd_pace"] == 100 and cp["wake_sim"] == 60 and cp["cycle"] == 1310
    assert cp["sim_after"] == 100 and cp["cmd_after"] == 50
