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

BUSY_POLL_ENV = "FLIGHTVF_BUSY_POLL"  # flightvf.busy_poll.ENV (older trees lack the module)


def _profiled(directory: Path):
    def python_module(module: str, *args: str) -> list[str]:
        out = directory / f"{module.split('.')[0]}.prof"
        return [sys.executable, "-m", "cProfile", "-o", str(out), "-m", module, *args]

    return python_module


def _median_us(values: list[int]) -> float | None:
    return round(statistics.median(values) / 1e3, 1) if values else None


def _last_before(xs: list[int], x: int) -> int | None:
    k = bisect.bisect_right(xs, x) - 1
    return xs[k] if k >= 0 else None


def _first_after(xs: list[int], x: int) -> int | None:
    k = bisect.bisect_right(xs, x)
    return xs[k] if k < len(xs) else None


def strict_cycles(sim: dict[str, list[int]], cmd: dict[str, list[int]]) -> tuple[list[dict], int]:
    """The strict lockstep cycles of the two timelines, each the stamps (ns) of one
    commander tick: ``a`` the simulator's read of the setpoint before it, ``s`` that
    tick's state handed to sendto, ``i`` the simulator free again, ``r`` the commander's
    read of that state, ``p`` paced, ``c`` its setpoint sent, ``d`` its tick done, ``a2``
    the simulator's read of that setpoint, ``t`` and ``st`` the simulator's tick start and
    its physics stepped (None when its timeline lacks the marks); and how many cycles
    longer than 20 ms (before OFFBOARD, a descheduled process) were left out."""
    sp_rx, sent, s_idle = (sorted(sim.get(k, [])) for k in ("sp_rx", "sent", "idle"))
    s_tick, s_stepped = sorted(sim.get("tick", [])), sorted(sim.get("stepped", []))
    st_rx, paced, sp_sent, done = (
        sorted(cmd.get(k, [])) for k in ("state_rx", "paced", "sp_sent", "tick_done")
    )
    out: list[dict] = []
    long = 0
    for c in sp_sent:
        r = _last_before(st_rx, c)
        p = _last_before(paced, c)
        a = None if r is None else _last_before(sp_rx, r)
        s = None if a is None else _first_after(sent, a)
        a2 = _first_after(sp_rx, c)
        d = _first_after(done, c)
        if None in (r, p, a, s, a2, d) or s > r + 1_000_000:
            continue
        if a2 - a > 20_000_000:
            long += 1
            continue
        t0 = _first_after(s_tick, a - 1)
        st = None if t0 is None else _first_after(s_stepped, t0 - 1)
        if t0 is not None and (t0 > s or (st is not None and st > s)):
            t0 = st = None
        out.append({"a": a, "s": s, "i": _first_after(s_idle, s), "r": r, "p": p, "c": c,
                    "d": d, "a2": a2, "t": t0, "st": st})  # fmt: skip
    return out, long


def critical_path(sim: dict[str, list[int]], cmd: dict[str, list[int]]) -> dict:
    """Medians (us) of the parts of each strict lockstep cycle (:func:`strict_cycles`),
    from the two processes' timelines (module doc); ``sim_path`` split into ``sim_rx``
    (setpoint read to tick start), ``sim_step`` (the tick's physics steps) and
    ``sim_tx`` (telemetry built and sent) where the simulator marks them."""
    cycles, long = strict_cycles(sim, cmd)
    parts: dict[str, list[int]] = {k: [] for k in (
        "cycle", "sim_path", "sim_rx", "sim_step", "sim_tx", "wake_cmd", "cmd_path",
        "cmd_pace", "wake_sim", "sim_after", "cmd_after")}  # fmt: skip
    for y in cycles:
        parts["cycle"].append(y["a2"] - y["a"])
        parts["sim_path"].append(y["s"] - y["a"])
        parts["wake_cmd"].append(y["r"] - y["s"])
        parts["cmd_path"].append(y["c"] - y["r"])
        parts["cmd_pace"].append(y["p"] - y["r"])
        parts["wake_sim"].append(y["a2"] - y["c"])
        parts["cmd_after"].append(y["d"] - y["c"])
        if y["i"] is not None:
            parts["sim_after"].append(y["i"] - y["s"])
        if y["st"] is not None:
            parts["sim_rx"].append(y["t"] - y["a"])
            parts["sim_step"].append(y["st"] - y["t"])
            parts["sim_tx"].append(y["s"] - y["st"])
    out = {k: _median_us(v) for k, v in parts.items()}
    out["cycles"] = len(cycles)
    out["left_out"] = long
    return out


SEGMENTS = ("sim_path", "wake_cmd", "cmd_pace", "cmd_work", "wake_sim")
# Wall time in a segment that was not the process's CPU time, beyond this, is counted as
# preemption (the clocks' own granularity and a syscall's sleep are below it).
OFF_CPU_NS = 50_000


def _in(xs: list[int], lo: int, hi: int) -> bool:
    k = bisect.bisect_left(xs, lo)
    return k < len(xs) and xs[k] <= hi


def _gc_ns(starts: list[int], stops: list[int], lo: int, hi: int) -> int:
    """Collector time inside [lo, hi] (stamps of one process, starts and stops paired)."""
    total = 0
    k = bisect.bisect_left(stops, lo)
    while k < len(starts) and starts[k] <= hi:
        total += max(0, min(stops[k], hi) - max(starts[k], lo))
        k += 1
    return total


def _cpu_at(tl: dict[str, list[int]], event: str) -> dict[int, int]:
    return dict(zip(tl.get(event, []), tl.get("cpu:" + event, []), strict=False))


def tail_breakdown(sim: dict[str, list[int]], cmd: dict[str, list[int]]) -> dict:
    """Where the time of the ticks longer than the median goes (us per tick, over all
    strict cycles): the cycle's distribution, and its excess over the median split by
    segment and by cause. Each segment's excess over its own median is given to, in
    turn: preemption (wall that was not the process's CPU time), the cyclic collector
    (gc), the other side not free yet (``cmd_after``: the commander's after-send work
    of its last tick when the state came, ``sim_after`` the simulator's), a point scan
    sent (``sim_path``) or decoded and tracked (commander), a still resend, and the rest
    (``work`` in a process, ``wake`` in a hand-over). A cause's share is its excess over
    the sum of the segments' excesses."""
    cycles, long = strict_cycles(sim, cmd)
    if not cycles:
        return {"cycles": 0}
    gc = {}
    for who, tl in (("sim", sim), ("cmd", cmd)):
        starts = sorted(x for g in range(3) for x in tl.get(f"gc{g}_start", []))
        stops = sorted(x for g in range(3) for x in tl.get(f"gc{g}_stop", []))
        gc[who] = (starts[: len(stops)], stops)
    s_tick, s_scan = sorted(sim.get("tick", [])), sorted(sim.get("scan", []))
    c_idle, c_scan = sorted(cmd.get("idle", [])), sorted(cmd.get("scan", []))
    c_still = sorted(cmd.get("still", []))
    c_flush = sorted(cmd.get("log_flush", []))
    cpu_tick, cpu_sent = _cpu_at(sim, "tick"), _cpu_at(sim, "sent")
    cpu_paced, cpu_sp = _cpu_at(cmd, "paced"), _cpu_at(cmd, "sp_sent")
    seg = {k: [] for k in SEGMENTS}
    for y in cycles:
        seg["sim_path"].append(y["s"] - y["a"])
        seg["wake_cmd"].append(y["r"] - y["s"])
        seg["cmd_pace"].append(y["p"] - y["r"])
        seg["cmd_work"].append(y["c"] - y["p"])
        seg["wake_sim"].append(y["a2"] - y["c"])
    med = {k: statistics.median(v) for k, v in seg.items()}
    causes: dict[str, float] = {}
    by_seg = {k: 0.0 for k in SEGMENTS}

    def give(cause: str, ns: float, left: float) -> float:
        take = min(max(ns, 0.0), left)
        if take > 0:
            causes[cause] = causes.get(cause, 0.0) + take
        return left - take

    counts = {"sim_scan": 0, "cmd_scan": 0, "gc_sim": 0, "gc_cmd": 0, "still": 0, "log_flush": 0}
    for j, y in enumerate(cycles):
        a, s_, r, p, c, a2 = y["a"], y["s"], y["r"], y["p"], y["c"], y["a2"]
        # The simulator marks a scan once it is sent, after the tick's state stamp.
        scan_sim = _in(s_scan, a, y["i"] if y["i"] is not None else s_)
        scan_cmd = _in(c_scan, p, c)
        still = _in(c_still, r, c)
        counts["sim_scan"] += scan_sim
        counts["cmd_scan"] += scan_cmd
        counts["still"] += still
        counts["log_flush"] += _in(c_flush, a, a2)
        g_sim, g_cmd = _gc_ns(*gc["sim"], a, a2), _gc_ns(*gc["cmd"], a, a2)
        counts["gc_sim"] += g_sim > 0
        counts["gc_cmd"] += g_cmd > 0
        for name in SEGMENTS:
            left = seg[name][j] - med[name]
            if left <= 0:
                continue
            by_seg[name] += left
            if name == "sim_path":
                t0 = _first_after(s_tick, a - 1)
                if t0 is not None and t0 <= s_ and t0 in cpu_tick and s_ in cpu_sent:
                    off = (s_ - t0) - (cpu_sent[s_] - cpu_tick[t0])
                    left = give("sim_preempted", off - OFF_CPU_NS, left)
                left = give("sim_gc", _gc_ns(*gc["sim"], a, s_), left)
                left = give("sim_scan" if scan_sim else "sim_work", left, left)
            elif name == "wake_cmd":
                i0 = _last_before(c_idle, r)
                busy = 0 if i0 is None else i0 - s_
                left = give("cmd_gc", _gc_ns(*gc["cmd"], s_, r), left)
                left = give("cmd_after", busy, left)
                left = give("wake_cmd", left, left)
            elif name == "cmd_pace":
                left = give("cmd_gc", _gc_ns(*gc["cmd"], r, p), left)
                left = give("still_resend", left if still else 0, left)
                left = give("cmd_scan" if scan_cmd else "cmd_work", left, left)
            elif name == "cmd_work":
                if p in cpu_paced and c in cpu_sp:
                    off = (c - p) - (cpu_sp[c] - cpu_paced[p])
                    left = give("cmd_preempted", off - OFF_CPU_NS, left)
                left = give("cmd_gc", _gc_ns(*gc["cmd"], p, c), left)
                left = give("cmd_scan" if scan_cmd else "cmd_work", left, left)
            else:
                i = y["i"]
                busy = 0 if i is None else i - c
                left = give("sim_gc", _gc_ns(*gc["sim"], c, a2), left)
                left = give("sim_after", busy, left)
                left = give("wake_sim", left, left)
    n = len(cycles)
    cyc = sorted(y["a2"] - y["a"] for y in cycles)
    total = sum(by_seg.values()) or 1.0
    span = cycles[-1]["a2"] - cycles[0]["a"]

    def pct(q: float) -> float:
        return round(cyc[min(int(q * n), n - 1)] / 1e3, 1)

    gc_runs = {}
    for who, (starts, stops) in gc.items():
        inside = _gc_ns(starts, stops, cycles[0]["a"], cycles[-1]["a2"])
        k = sum(1 for x in starts if cycles[0]["a"] <= x <= cycles[-1]["a2"])
        gc_runs[who] = {"collections": k, "ms": round(inside / 1e6, 2)}
    return {
        "cycles": n,
        "left_out": long,
        "cycle_us": {
            "mean": round(sum(cyc) / n / 1e3, 1),
            "p50": pct(0.5),
            "p90": pct(0.9),
            "p99": pct(0.99),
            "max": round(cyc[-1] / 1e3, 1),
            "excess_over_median": round((sum(cyc) / n - statistics.median(cyc)) / 1e3, 1),
        },  # fmt: skip
        # Wall between the first and the last cycle that no cycle covers (left out, or a
        # tick the commander did not answer): ms per tick.
        "uncovered_us_per_tick": round((span - sum(cyc)) / n / 1e3, 1),
        "cycles_wall_s": round(sum(cyc) / 1e9, 3),
        "segment_median_us": {k: round(v / 1e3, 1) for k, v in med.items()},
        "segment_excess_us": {k: round(v / n / 1e3, 1) for k, v in by_seg.items()},
        "cause_excess_us": {
            k: round(v / n / 1e3, 1) for k, v in sorted(causes.items(), key=lambda kv: -kv[1])
        },
        "cause_share": {
            k: round(v / total, 3) for k, v in sorted(causes.items(), key=lambda kv: -kv[1])
        },
        "ticks_with": counts,
        "gc": gc_runs,
    }


def _timeline(directory: Path) -> dict:
    def read(name: str) -> dict:
        files = sorted(directory.glob(f"{name}-*.json"))
        return json.loads(files[-1].read_text()) if files else {}

    sim, cmd = read("sim"), read("commander")
    return {**critical_path(sim, cmd), "tail": tail_breakdown(sim, cmd)}


def flight(
    out: Path,
    scenario: str,
    duration: float,
    use: str,
    timeline: bool = False,
    point_rate: float | None = None,
) -> dict:
    body = SCENARIO_MISSION.format(scenario=scenario, duration=duration, method="safe")
    body = body.replace('use = "poses"', f'use = "{use}"')
    load = os.getloadavg()[0]
    tl_dir = (Path(out) / "timeline").resolve()
    if timeline:
        os.environ[ENV] = str(tl_dir)
    w0 = time.monotonic()
    try:
        sim_args = [] if point_rate is None else ["--point-rate", f"{point_rate:g}"]
        res = fly(
            out, scenario, body, lockstep=True, timeout=4 * duration + 120, name=scenario,
            sim_args=sim_args,
        )  # fmt: skip
    finally:
        os.environ.pop(ENV, None)
    wall = time.monotonic() - w0
    ls, sm = res.lockstep, res.summary
    ticks = max(int(ls.get("strict_steps", 0)), 1)
    cmd_cpu = sm.get("follow_cpu_share", float("nan")) * sm.get("follow_wall_s", float("nan"))
    out = {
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
    }
    # flightvf.busy_poll on each side (absent in trees before it)
    busy = {"sim": (res.sim_stats or {}).get("busy_poll"), "cmd": sm.get("busy_poll")}
    if any(busy.values()):
        out["busy_poll"] = busy
    if timeline:
        tl = _timeline(tl_dir)
        out["timeline_us"] = tl
        # The strict ticks outside the follow phase's cycles (OFFBOARD before the
        # follow starts, the safe landing): in the real-time factor, not in the tail.
        cyc = tl["tail"].get("cycles_wall_s")
        if cyc is not None:
            out["strict_wall_outside_cycles_s"] = round(ls["strict_wall_s"] - cyc, 3)
    return out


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


def _tree_flight(tree: Path, out: Path, args, busy_poll: str | None = None) -> dict:
    """One flight of ``tree``'s own bench_lockstep.py, in a child with that tree first on
    the import path (so its simulator and commander processes are that tree's too);
    ``busy_poll``: both processes' mode (FLIGHTVF_BUSY_POLL), else their default."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    if busy_poll is not None:
        env[BUSY_POLL_ENV] = busy_poll
    script = str(tree / "bench" / "bench_lockstep.py")
    cmd = [sys.executable, script, "--scenario", args.scenario, "--duration",
           str(args.duration), "--use", args.use, "--out", str(out)]  # fmt: skip
    if args.timeline:
        cmd.append("--timeline")
    if args.point_rate is not None and tree == Path(__file__).resolve().parents[1]:
        cmd += ["--point-rate", f"{args.point_rate:g}"]  # this checkout only
    text = subprocess.run(cmd, cwd=tree, env=env, check=True, capture_output=True, text=True)
    f = json.loads(text.stdout.strip().splitlines()[-1])
    if args.timeline:
        # Read here, by this checkout's analysis: the baseline's own bench may not have
        # it (its timeline lacks the newer marks; the cycle distribution needs none).
        f.pop("timeline_us", None)
        tl = _timeline(out / "0" / "timeline")
        tail = tl["tail"]
        f["sim_step_us"] = tl.get("sim_step")  # None before the simulator marked it
        f["cycle_us"] = tail.get("cycle_us")
        f["cause_excess_us"] = tail.get("cause_excess_us")
        f["segment_median_us"] = tail.get("segment_median_us")
        f["strict_wall_outside_cycles_s"] = round(
            f["ms_per_tick"] * f["ticks"] / 1e3 - tail.get("cycles_wall_s", 0.0), 3
        )
    return f


PAIRED_KEYS = ("rtf", "sim_cpu_ms_per_tick", "cmd_cpu_ms_per_tick", "sim_step_us")


def paired_ratios(base: list[dict], now: list[dict]) -> dict:
    """now / baseline of each flight pair (flown one after the other, so under about the
    same load), per key: the ratios and their median. On a shared machine the load moves
    more between pairs than within one: the paired ratios say more than the medians."""
    out: dict = {}
    pairs = [(a, b) for a, b in zip(base, now) if a["rc"] == 0 and b["rc"] == 0]
    for key in ("mean", "p50"):
        ratios = [
            round(b["cycle_us"][key] / a["cycle_us"][key], 3)
            for a, b in pairs
            if a.get("cycle_us") and b.get("cycle_us")
        ]
        if ratios:
            out[f"cycle_{key}"] = {"ratios": ratios, "median": round(statistics.median(ratios), 3)}
    for key in PAIRED_KEYS:
        ratios = [round(b[key] / a[key], 3) for a, b in pairs if a.get(key) and b.get(key)]
        out[key] = {
            "ratios": ratios,
            "median": round(statistics.median(ratios), 3) if ratios else None,
        }
    return out


def _ab(args) -> int:
    """Flights of the baseline (``--baseline REV``, or this checkout with busy-polling
    off for ``--compare-busy-poll``) and of this checkout, alternately."""
    here = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory(prefix="bench-lockstep-base-") as tmp:
        base = Path(tmp)
        if args.compare_busy_poll:
            sha, base = "busy-poll-off", here
            modes = {sha: "off", "now": args.busy_poll or "auto"}
        else:
            sha = _export(args.baseline, base)
            modes = {sha: None, "now": args.busy_poll}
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
                _tree_flight(tree, out / f"warm-{name}", warm, modes[name])
            except subprocess.CalledProcessError:
                _tree_flight(tree, out / f"warm-{name}-again", warm, modes[name])
        for k in range(args.repeat):
            for name, tree in ((sha, base), ("now", here)):
                f = _tree_flight(tree, out / f"{name}-{k}", args, modes[name])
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
        steps = [f["sim_step_us"] for f in ok if f.get("sim_step_us") is not None]
        if steps:
            summary[name]["sim_step_us"] = statistics.median(steps)
        cyc = [f["cycle_us"] for f in ok if f.get("cycle_us")]
        if cyc:
            summary[name]["cycle_us"] = {
                k: statistics.median(c[k] for c in cyc) for k in ("mean", "p50", "p90", "p99")
            }
        seg = [f["segment_median_us"] for f in ok if f.get("segment_median_us")]
        if seg:
            summary[name]["segment_median_us"] = {
                k: statistics.median(c[k] for c in seg) for k in seg[0]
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
    ap.add_argument(
        "--busy-poll", default=None, choices=("auto", "on", "off"),
        help="both processes' busy-poll mode (FLIGHTVF_BUSY_POLL; default: theirs)",
    )  # fmt: skip
    ap.add_argument(
        "--compare-busy-poll", action="store_true",
        help="the A/B of this checkout with busy-polling off against --busy-poll (auto)",
    )  # fmt: skip
    ap.add_argument(
        "--point-rate", type=float, default=None,
        help="the simulator's --point-rate (this checkout's flights only): 8 gives the scans "
        "per second that 10 gave before the rate fix (d94e818) at 25 Hz lockstep ticks",
    )  # fmt: skip
    args = ap.parse_args(argv)
    if args.baseline or args.compare_busy_poll:
        return _ab(args)
    if args.busy_poll is not None:
        os.environ[BUSY_POLL_ENV] = args.busy_poll
    if args.profile:
        Path(args.profile).mkdir(parents=True, exist_ok=True)
        processes.python_module = _profiled(Path(args.profile).resolve())
    for k in range(args.repeat):
        f = flight(
            Path(args.out) / f"{k}", args.scenario, args.duration, args.use, args.timeline,
            args.point_rate,
        )  # fmt: skip
        print(json.dumps(f), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
