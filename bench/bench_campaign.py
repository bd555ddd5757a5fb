"""Campaign throughput (runs/s): one process vs the local pool, kinematic and quadrotor modes.

    python bench/bench_campaign.py                       # paper-family + sitl-small
    python bench/bench_campaign.py --campaign paper-family --runs 40 --baseline d5df40b
    python bench/bench_campaign.py --history             # + the pools and sampling of issue 17
    python bench/bench_campaign.py --big 10000           # + the 10 000-run campaign (resumable)

Every trial runs in a fresh process (the pool, the imports and the fork server are
per process), and the cases alternate within each repeat, so that the machine's load
falls on all of them alike. ``--baseline REV`` adds the code of another commit
(``git archive`` into a temporary directory, its numba caches warmed by an untimed
trial first) as cases of the same run. ``--history`` adds the earlier comparisons:
the pool before issue 17 (fork server preloading only ``flightlab.campaign.execute``),
the runner's Python loop (safe_field four times a step instead of the compiled block
of steps, ``flightvf.run_kernel``), and that loop with per-stage obstacle sampling.
A trial's rate is its runs over the wall time from asking for them to the end of the
iteration (pool shut down);
``to last row`` stops at the last result instead. It also reports when the first row
arrived and the steady rate (runs after the first quarter), the CPU time of a run in
one process, and the load average with every figure. The big campaign is stored in
runs/bench-paper-family and resumes if interrupted.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load {one:.2f}/{five:.2f} (1/5 min) on {os.cpu_count()} cores"


def _previous_pool_context(mode: str, teams: bool = False):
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

    if impl in ("per-stage", "python-loop"):
        import flightvf.runner

        # The runner's Python loop (safe_field four times a step), not the compiled step;
        # "per-stage" also with the sampling before the block source.
        flightvf.runner._compiled_plan = lambda *args: None
        if impl == "per-stage":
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
    # Every process's CPU: this one and its reaped children (the forked workers; the
    # fork server's are not this process's children and not counted).
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_all = time.process_time() - c0 + kids.ru_utime + kids.ru_stime
    assert len(rows) == runs, (len(rows), runs)
    bad = sum(r["status"] != "ok" for r in rows)
    # Steady state: the runs after the first quarter, over the time they took.
    q = len(arrivals) // 4
    steady = (len(arrivals) - 1 - q) / max(arrivals[-1] - arrivals[q], 1e-9)
    return {
        "rate": runs / wall,
        "rate_last_row": runs / arrivals[-1],
        "first_row": arrivals[0],
        "steady": steady,
        "cpu_per_run": (time.process_time() - c0) / runs,
        "cpu_all_per_run": cpu_all / runs,
        "wall_per_run": statistics.median(r["wall_time"] for r in rows),
        "errors": bad,
    }


def trial(campaign: str, runs: int, workers: int, impl: str, root: pathlib.Path = ROOT) -> dict:
    """One trial in a fresh process with the code under ``root`` on its path."""
    env = dict(os.environ, PYTHONPATH=str(root))
    out = subprocess.run(
        [sys.executable, __file__, "--_trial", json.dumps([campaign, runs, workers, impl])],
        check=True,
        capture_output=True,
        text=True,
        cwd=root,
        env=env,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def baseline_tree(rev: str) -> tuple[pathlib.Path, str]:
    """The tree of commit ``rev`` in a temporary directory, and its short hash."""
    sha = subprocess.run(
        ["git", "rev-parse", "--short", rev], cwd=ROOT, check=True, capture_output=True, text=True
    ).stdout.strip()
    tree = pathlib.Path(tempfile.mkdtemp(prefix=f"bench-campaign-{sha}-"))
    archive = subprocess.run(["git", "archive", rev], cwd=ROOT, check=True, capture_output=True)
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive.stdout, check=True)
    return tree, sha


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--campaign", action="append", help="default: paper-family and sitl-small")
    ap.add_argument("--runs", type=int, default=60, help="runs per kinematic trial")
    ap.add_argument("--runs-sitl", type=int, default=16, help="runs per sitl-mode trial")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--baseline", help="also measure the code of this commit, same run")
    ap.add_argument("--history", action="store_true", help="also the issue-17 comparisons")
    ap.add_argument("--big", type=int, default=0, help="size of the large campaign (0: skip)")
    ap.add_argument("--out", default="runs/bench-paper-family")
    ap.add_argument("--_trial", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._trial:
        print(json.dumps(_trial(*json.loads(args._trial))))
        return

    workers = os.cpu_count() or 1
    roots = {"current": ROOT}
    if args.baseline:
        tree, sha = baseline_tree(args.baseline)
        roots[sha] = tree
    try:
        measure(args, roots, workers)
    finally:
        for code, root in roots.items():
            if code != "current":
                shutil.rmtree(root, ignore_errors=True)


def measure(args, roots: dict, workers: int) -> None:
    from flightlab.campaign.spec import load_campaign

    print(f"start: {load()}")
    for name in args.campaign or ["paper-family", "sitl-small"]:
        spec = load_campaign(name)
        runs = args.runs_sitl if spec.mode == "sitl" else args.runs
        print(f"campaign {spec.name} ({spec.mode}, duration {spec.duration.values}), {runs} runs")
        # (label, workers, impl, code): impl as in _trial, code a key of roots
        cases = []
        for code in roots:
            cases += [(f"one process, {code}", 1, "current", code)]
            cases += [(f"pool of {workers}, {code}", workers, "current", code)]
        cases.append((f"pool of {workers}, fork server", workers, "forkserver", "current"))
        if args.history:
            cases.append((f"pool of {workers}, before issue 17", workers, "previous", "current"))
            if spec.mode != "sitl":  # the sampling change is the kinematic runner's
                cases += [("one process, Python loop", 1, "python-loop", "current")]
                cases += [("one process, per-stage", 1, "per-stage", "current")]
                cases += [(f"pool of {workers}, per-stage", workers, "per-stage", "current")]
        for root in roots.values():  # numba caches of a fresh tree, imports: untimed
            trial(name, 2, 1, "current", root)
        results: dict = {c: [] for c in cases}
        for _ in range(args.repeats):
            for c in cases:
                r = trial(name, runs, c[1], c[2], roots[c[3]])
                r["load"] = os.getloadavg()[0]
                results[c].append(r)
        med = {}
        for (label, _w, impl, _code), rs in results.items():
            med[label] = statistics.median(r["rate"] for r in rs)
            cpu = statistics.median(r["cpu_all_per_run"] for r in rs) * 1e3
            served = impl in ("forkserver", "previous")  # workers not our children
            extra = "" if served else f", CPU {cpu:.0f} ms/run (all processes)"
            rates = ", ".join(f"{r['rate']:.2f}" for r in rs)
            loads = ", ".join(f"{r['load']:.1f}" for r in rs)
            print(
                f"  {label:30s} median {med[label]:6.2f} runs/s "
                f"(trials {rates}; to last row "
                f"{statistics.median(r['rate_last_row'] for r in rs):.2f}), first row after "
                f"{statistics.median(r['first_row'] for r in rs):.2f} s, steady "
                f"{statistics.median(r['steady'] for r in rs):.2f} runs/s{extra}; "
                f"errors {sum(r['errors'] for r in rs)}; load {loads}"
            )
        if workers > 1:
            for code in roots:
                one, pool = med[f"one process, {code}"], med[f"pool of {workers}, {code}"]
                print(f"  pool / one process, {code}: {pool / one:.2f}x")
            if args.baseline:
                base = list(roots)[1]
                for kind in ("one process", f"pool of {workers}"):
                    ratio = med[f"{kind}, current"] / med[f"{kind}, {base}"]
                    print(f"  {kind}: current / {base} {ratio:.2f}x")
            print(f"  {load()}")
    if args.big:
        from flightlab.campaign.cli import _print_summary, run_campaign

        big = load_campaign("paper-family").with_overrides(runs=args.big)
        print(f"big campaign: {args.big} runs into {args.out}; {load()}")
        s = run_campaign(big, args.out, progress=True)
        _print_summary(s)
        print(f"elapsed {s['elapsed']:.0f} s for {s['new_runs']} new runs; {load()}")


if __name__ == "__main__":
    main()
