"""Real-time factor of a lockstep flight: the simulator and the commander as two
processes (flightlab.flights.fly, lockstep at 25 Hz), a scenario's following phase.

    python bench/bench_lockstep.py [--scenario paper-3d-dynamic] [--duration 60]
                                   [--use poses|points|both] [--repeat 1] [--profile DIR]
                                   [--baseline REV] [--timeline]

Prints per flight: the real-time factor while the vehicle is in OFFBOARD (the
simulator's strict lockstep ticks: vehicle seconds / wall seconds, tick to tick), how
that wall time splits between the simulator's work and its wait for the commander's
setpoints, and CPU milliseconds per tick of each process (on a shared machine the CPU
figures say more than the wall clock). ``--profile DIR`` runs both under cProfile
(DIR/sim.prof, DIR/bridge.prof). ``--baseline REV`` flies the code of commit REV
(``git archive`` into a temporary tree, its own bench_lockstep.py run with that tree
on PYTHONPATH) alternately with this checkout, ``--repeat`` flights each, and prints
the medians, the ratio now / baseline of the real-time factor, the paired ratios (each
flight of this checkout against the baseline flight before it: real-time factor and CPU per
tick of each process) and the load average.

``--timeline`` records both processes' timelines (flightvf.timeline, FLIGHTVF_TIMELINE)
and prints the critical path of a strict tick, medians in microseconds: the
simulator's work from the setpoint's arrival to its last telemetry datagram handed to
sendto (``sim_path``), the send and wake-up to the commander's read of that state
(``wake_cmd``), the commander's work from that read to its setpoint handed to the
socket (``cmd_path``, of which ``cmd_pace`` in its pacing loop), the send and wake-up
to the simulator's read of the setpoint (``wake_sim``), and what each does after its
send while the other works (``sim_after``, ``cmd_after``; off the path unless longer
than the other's turn). On a busy machine a sendto that wakes the peer often returns
only after the peer ran (the sender is preempted): that time is in the wake-ups.
"""

from __future__ import annotations

import argparse
import bisect
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import flightlab.processes as processes  # noqa: E402
from flightlab.flights import SCENARIO_MISSION, fly  # noqa: E402
from flightvf.timeline import ENV  # noqa: E402


def _profiled(directory: Path):
    def python_module(module: str, *args: str) -> list[str]:
        out = directory / f"{module.split('.')[0]}.prof"
        return [sys.executable, "-m", "cProfile", "-o", str(out), "-m", module, *args]

    return python_module


def _median_us(values: list[int]) -> float | None:
    return round(statistics.median(values) / 1e3, 1) if values else None


def critical_path(sim: dict[str, list[int]], cmd: dict[str, list[int]]) -> dict:
    """Medians (us) of the parts of each strict lockstep cycle, from the two processes'
    timelines (module doc). A cycle is one commander tick: the state it read (the
    simulator's tick that began with the setpoint before it), its setpoint, and the
    simulator's read of that setpoint. Cycles longer than 20 ms (before OFFBOARD, a
    descheduled process) are left out and counted."""
    sp_rx, sent, s_idle = (sorted(sim.get(k, [])) for k in ("sp_rx", "sent", "idle"))
    st_rx, paced, sp_sent, done = (
        sorted(cmd.get(k, [])) for k in ("state_rx", "paced", "sp_sent", "tick_done")
    )
    parts: dict[str, list[int]] = {k: [] for k in (
        "cycle", "sim_path", "wake_cmd", "cmd_path", "cmd_pace", "wake_sim", "sim_after",
        "cmd_after")}  # fmt: skip
    long = 0

    def last_before(xs: list[int], x: int) -> int | None:
        k = bisect.bisect_right(xs, x) - 1
        return xs[k] if k >= 0 else None

    def first_after(xs: list[int], x: int) -> int | None:
        k = bisect.bisect_right(xs, x)
        return xs[k] if k < len(xs) else None

    for c in sp_sent:
        r = last_before(st_rx, c)
        p = last_before(paced, c)
        a = None if r is None else last_before(sp_rx, r)
        s = None if a is None else first_after(sent, a)
        a2 = first_after(sp_rx, c)
        d = first_after(done, c)
        if None in (r, p, a, s, a2, d) or s > r + 1_000_000:
            continue
        if a2 - a > 20_000_000:
            long += 1
            continue
        si = first_after(s_idle, s)
        parts["cycle"].append(a2 - a)
        parts["sim_path"].append(s - a)
        parts["wake_cmd"].append(r - s)
        parts["cmd_path"].append(c - r)
        parts["cmd_pace"].append(p - r)
        parts["wake_sim"].append(a2 - c)
        parts["cmd_after"].append(d - c)
        if si is not None:
            parts["sim_after"].append(si - s)
    out = {k: _median_us(v) for k, v in parts.items()}
    out["cycles"] = len(parts["cycle"])
    out["left_out"] = long
    return out


def _timeline(directory: Path) -> dict:
    def read(name: str) -> dict:
        files = sorted(directory.glob(f"{name}-*.json"))
        return json.loads(files[-1].read_text()) if files else {}

    return critical_path(read("sim"), read("commander"))


def flight(out: Path, scenario: str, duration: float, use: str, timeline: bool = False) -> dict:
    body = SCENARIO_MISSION.format(scenario=scenario, duration=duration, method="safe")
    body = body.replace('use = "poses"', f'use = "{use}"')
    load = os.getloadavg()[0]
    tl_dir = (Path(out) / "timeline").resolve()
    if timeline:
        os.environ[ENV] = str(tl_dir)
    w0 = time.monotonic()
    try:
        res = fly(out, scenario, body, lockstep=True, timeout=4 * duration + 120, name=scenario)
    finally:
        os.environ.pop(ENV, None)
    wall = time.monotonic() - w0
    ls, sm = res.lockstep, res.summary
    ticks = max(int(ls.get("strict_steps", 0)), 1)
    cmd_cpu = sm.get("follow_cpu_share", float("nan")) * sm.get("follow_wall_s", float("nan"))
    return {
        "rc": res.rc,
        "load": round(load, 2),
        "rtf": round(ls["strict_sim_s"] / ls["strict_wall_s"], 2),
        "ms_per_tick": round(ls["strict_wall_s"] / ticks * 1e3, 3),
        "sim_wait_ms_per_tick": round(ls.get("strict_wait_s", float("nan")) / ticks * 1e3, 3),
        "sim_cpu_ms_per_tick": round(ls.get("strict_cpu_s", float("nan")) / ticks * 1e3, 3),
        "cmd_cpu_ms_per_tick": round(cmd_cpu / max(int(sm.get("ticks", 1)), 1) * 1e3, 3),
        "ticks": ticks,
        "stalls": ls.get("stalls"),
        "collisions": res.truth.get("collisions"),
        "wall_s": round(wall, 1),
        **({"timeline_us": _timeline(tl_dir)} if timeline else {}),
    }


WARM_IMPORTS = (
    "import sim.sitl.cli, sim.world, bridge.cli, bridge.commander, bridge.obstacles; "
    "from sim.world import World; w = World(None, n_vehicles=1); w.step(10); w.close()"
)


def _export(rev: str, into: Path) -> str:
    """``git archive`` of ``rev`` into ``into``; returns the short commit id."""
    root = Path(__file__).resolve().parents[1]
    sha = subprocess.run(["git", "rev-parse", "--short", rev], cwd=root, check=True,
                         capture_output=True, text=True).stdout.strip()  # fmt: skip
    archive = subprocess.run(["git", "archive", sha], cwd=root, check=True, capture_output=True)
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive.stdout, check=True)
    return sha


def _tree_flight(tree: Path, out: Path, args) -> dict:
    """One flight of ``tree``'s own bench_lockstep.py, in a child with that tree first on
    the import path (so its simulator and commander processes are that tree's too)."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    script = str(tree / "bench" / "bench_lockstep.py")
    cmd = [sys.executable, script, "--scenario", args.scenario, "--duration",
           str(args.duration), "--use", args.use, "--out", str(out)]  # fmt: skip
    text = subprocess.run(cmd, cwd=tree, env=env, check=True, capture_output=True, text=True)
    return json.loads(text.stdout.strip().splitlines()[-1])


PAIRED_KEYS = ("rtf", "sim_cpu_ms_per_tick", "cmd_cpu_ms_per_tick")


def paired_ratios(base: list[dict], now: list[dict]) -> dict:
    """now / baseline of each flight pair (flown one after the other, so under about the
    same load), per key: the ratios and their median. On a shared machine the load moves
    more between pairs than within one: the paired ratios say more than the medians."""
    out: dict = {}
    pairs = [(a, b) for a, b in zip(base, now) if a["rc"] == 0 and b["rc"] == 0]
    for key in PAIRED_KEYS:
        ratios = [round(b[key] / a[key], 3) for a, b in pairs if a[key] and b[key]]
        out[key] = {
            "ratios": ratios,
            "median": round(statistics.median(ratios), 3) if ratios else None,
        }
    return out


def _ab(args) -> int:
    here = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory(prefix="bench-lockstep-base-") as tmp:
        base = Path(tmp)
        sha = _export(args.baseline, base)
        out = Path(args.out).resolve()
        runs: dict[str, list[dict]] = {sha: [], "now": []}
        warm = argparse.Namespace(**{**vars(args), "duration": 2.0})
        for name, tree in ((sha, base), ("now", here)):
            # Untimed: a fresh tree compiles its numba kernels into its caches at the
            # first start, longer than the simulator's 30 s start-up wait on a loaded box:
            # the imports first (no wait), then a short flight.
            env = dict(os.environ, PYTHONPATH=str(tree))
            subprocess.run([sys.executable, "-c", WARM_IMPORTS], cwd=tree, env=env, check=True)
            try:
                _tree_flight(tree, out / f"warm-{name}", warm)
            except subprocess.CalledProcessError:
                _tree_flight(tree, out / f"warm-{name}-again", warm)
        for k in range(args.repeat):
            for name, tree in ((sha, base), ("now", here)):
                f = _tree_flight(tree, out / f"{name}-{k}", args)
                f["code"] = name
                runs[name].append(f)
                print(json.dumps(f), flush=True)
    summary = {"use": args.use, "load_end": round(os.getloadavg()[0], 2)}
    for name, fs in runs.items():
        ok = [f for f in fs if f["rc"] == 0]
        summary[name] = {
            key: statistics.median(f[key] for f in ok) if ok else None
            for key in ("rtf", "ms_per_tick", "sim_cpu_ms_per_tick", "cmd_cpu_ms_per_tick", "load")
        }
    a, b = summary[sha]["rtf"], summary["now"]["rtf"]
    summary["rtf_ratio_now_over_baseline"] = round(b / a, 2) if a and b else None
    summary["paired"] = paired_ratios(runs[sha], runs["now"])
    print(json.dumps(summary), flush=True)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="paper-3d-dynamic")
    ap.add_argument("--duration", type=float, default=60.0, help="follow s")
    ap.add_argument("--use", default="poses", choices=("poses", "points", "both"))
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--out", default="runs/bench-lockstep")
    ap.add_argument("--profile", default=None, help="directory for sim.prof, bridge.prof")
    ap.add_argument("--baseline", default=None, help="also fly this commit, alternately")
    ap.add_argument("--timeline", action="store_true", help="the critical path of a tick")
    args = ap.parse_args(argv)
    if args.baseline:
        return _ab(args)
    if args.profile:
        Path(args.profile).mkdir(parents=True, exist_ok=True)
        processes.python_module = _profiled(Path(args.profile).resolve())
    for k in range(args.repeat):
        f = flight(Path(args.out) / f"{k}", args.scenario, args.duration, args.use, args.timeline)
        print(json.dumps(f), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
