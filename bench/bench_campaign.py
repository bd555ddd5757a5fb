"""Campaign throughput (runs/s): one process vs the local pool, kinematic and quadrotor modes.

    python bench/bench_campaign.py                       # paper-family + sitl-small
    python bench/bench_campaign.py --campaign tiny --runs 40
    python bench/bench_campaign.py --big 10000           # + the 10 000-run campaign (resumable)

Each pool figure is measured twice in the same run, alternating, in fresh
processes (the fork server is per process): with the current pool and with the
previous one (fork server preloading only ``flightlab.campaign.execute``, thread
variables set by the worker initializer); kinematic campaigns also with the runner's
previous obstacle sampling (one call per RK4 stage, ``per-stage``). Besides runs/s
over the whole trial (start-up included) it prints when the first row arrived and the steady rate
(runs after the first quarter). Prints medians, the CPU time of a run
in one process, and the load average with every figure. The big campaign is
stored in runs/bench-paper-family and resumes if interrupted.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load {one:.2f}/{five:.2f} (1/5 min) on {os.cpu_count()} cores"


def _previous_pool_context(mode: str):
    """The pool's context before issue 17 (for the side-by-side figure)."""
    import multiprocessing

    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["flightlab.campaign.execute"])
    return ctx


def _per_stage_source(scenario, dt):
    """The kinematic runner's obstacle source before the block sampling (issue 17): one
    sampling call per RK4 stage time, with a two-entry cache."""
    cache: dict = {}

    def source(t, p):
        hit = cache.get(t)
        if hit is None:
            if len(cache) >= 2:
                cache.pop(next(iter(cache)))
            hit = cache[t] = scenario.sample_obstacles(t)
        return hit

    return source


def _trial(campaign: str, runs: int, workers: int, impl: str) -> dict:
    """One throughput trial in this process (called in a fresh subprocess)."""
    from flightlab.campaign import backends
    from flightlab.campaign.spec import load_campaign

    if impl == "per-stage":
        import flightvf.runner

        flightvf.runner._exact_source = _per_stage_source
    elif impl == "previous":
        backends._pool_context = _previous_pool_context
    elif impl == "forkserver":  # the current pool's fallback when this process has threads
        import threading

        stop = threading.Event()
        threading.Thread(target=stop.wait, daemon=True).start()
    spec = load_campaign(campaign)
    t0 = time.perf_counter()
    c0 = time.process_time()
    rows, arrivals = [], []
    for row in backends.run_local(spec, range(runs), workers=workers):
        rows.append(row)
        arrivals.append(time.perf_counter() - t0)
    wall = time.perf_counter() - t0
    bad = sum(r["status"] != "ok" for r in rows)
    # Steady state: the runs after the first quarter, over the time they took.
    q = len(arrivals) // 4
    steady = (len(arrivals) - 1 - q) / max(arrivals[-1] - arrivals[q], 1e-9)
    return {
        "rate": runs / wall,
        "first_row": arrivals[0],
        "steady": steady,
        "cpu_per_run": (time.process_time() - c0) / runs,
        "wall_per_run": statistics.median(r["wall_time"] for r in rows),
        "errors": bad,
    }


def trial(campaign: str, runs: int, workers: int, impl: str) -> dict:
    out = subprocess.run(
        [sys.executable, __file__, "--_trial", json.dumps([campaign, runs, workers, impl])],
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--campaign", action="append", help="default: paper-family and sitl-small")
    ap.add_argument("--runs", type=int, default=60, help="runs per kinematic trial")
    ap.add_argument("--runs-sitl", type=int, default=16, help="runs per sitl-mode trial")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--big", type=int, default=0, help="size of the large campaign (0: skip)")
    ap.add_argument("--out", default="runs/bench-paper-family")
    ap.add_argument("--_trial", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._trial:
        print(json.dumps(_trial(*json.loads(args._trial))))
        return
    from flightlab.campaign.spec import load_campaign

    workers = os.cpu_count() or 1
    for name in args.campaign or ["paper-family", "sitl-small"]:
        spec = load_campaign(name)
        runs = args.runs_sitl if spec.mode == "sitl" else args.runs
        print(f"campaign {spec.name} ({spec.mode}, duration {spec.duration.values}), {runs} runs")
        cases = [(1, "current"), (workers, "current"), (workers, "forkserver")]
        cases.append((workers, "previous"))
        if spec.mode != "sitl":  # the sampling change is the kinematic runner's
            cases += [(1, "per-stage"), (workers, "per-stage")]
        results: dict = {c: [] for c in cases}
        for _ in range(args.repeats):
            for c in cases:
                results[c].append(trial(name, runs, c[0], c[1]))
        med = {}
        for (w, impl), rs in results.items():
            rates = [r["rate"] for r in rs]
            med[(w, impl)] = statistics.median(rates)
            label = f"one process, {impl}" if w == 1 else f"pool of {w}, {impl}"
            extra = ""
            if w == 1:
                extra = f", CPU {statistics.median(r['cpu_per_run'] for r in rs) * 1e3:.0f} ms/run"
            errors = sum(r["errors"] for r in rs)
            first = statistics.median(r["first_row"] for r in rs)
            steady = statistics.median(r["steady"] for r in rs)
            print(
                f"  {label:24s} median {med[(w, impl)]:6.2f} runs/s "
                f"(trials {', '.join(f'{x:.2f}' for x in rates)}), first row after {first:.2f} s,"
                f" steady {steady:.2f} runs/s{extra}; errors {errors}"
            )
        if workers > 1:
            one = med[(1, "current")]
            print(
                f"  pool / one process: current {med[(workers, 'current')] / one:.2f}x, "
                f"fork server {med[(workers, 'forkserver')] / one:.2f}x, "
                f"previous {med[(workers, 'previous')] / one:.2f}x; {load()}"
            )
            if (1, "per-stage") in med:
                print(
                    "  block sampling / per-stage sampling: one process "
                    f"{one / med[(1, 'per-stage')]:.2f}x, pool "
                    f"{med[(workers, 'current')] / med[(workers, 'per-stage')]:.2f}x"
                )
    if args.big:
        from flightlab.campaign.cli import _print_summary, run_campaign

        big = load_campaign("paper-family").with_overrides(runs=args.big)
        print(f"big campaign: {args.big} runs into {args.out}; {load()}")
        s = run_campaign(big, args.out, progress=True)
        _print_summary(s)
        print(f"elapsed {s['elapsed']:.0f} s for {s['new_runs']} new runs; {load()}")


if __name__ == "__main__":
    main()
