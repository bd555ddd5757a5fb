"""Campaign throughput (runs/s): one process vs the local pool, kinematic and quadrotor modes.

    python bench/bench_campaign.py                       # paper-family + sitl-small
    python bench/bench_campaign.py --campaign paper-family --runs 40 --baseline d5df40b
    python bench/bench_campaign.py --history             # + the pools and sampling of issue 17
    python bench/bench_campaign.py --big 10000           # + the 10 000-run campaign (resumable)
    python bench/bench_campaign.py --ceiling             # what two processes reach here at all
    python bench/bench_campaign.py --startup --baseline a4134fd   # where the start-up goes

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

A trial's clock starts after ``load_campaign``. Since that no longer imports numba (a
kinematic campaign file is checked without the vehicle model's kernels), numba's import
and its first-compile set-up (~0.45 s CPU at load 2) fall inside a trial's window, in
the fork pool's serial part before it forks: trials of code before that change (e.g.
a4134fd) started their clock with it done, so compare their ``first row`` and ratios
with that in mind (``--startup`` shows where the time went).

``--bytecode`` lets the trials write and read ``__pycache__`` where the environment
forbids it (PYTHONDONTWRITEBYTECODE): without, every process compiles the project's
sources when it imports them, which an installed package does not.

``--startup`` measures, in fresh processes (CPU and wall, medians), what comes before
the runs: ``load_campaign``, the serial window a fork pool's parent spends before it
forks (the imports and numba cache loads a run needs), and the first run; per tree,
so with ``--baseline`` it says where the start-up moved. CPU time is what to compare on
a loaded machine, wall what a user waits.

``--ceiling`` measures what any pool of two can reach on this machine: the campaign's
run loop (``execute_run`` over the same indices, split in two by alternation) in two
independent processes released together, against one process flying them all; and
the same for fixed CPU-bound reference work (a compiled scalar loop, small-array numpy
calls, a memory-bound numpy pass). Each process imports and flies one untimed run
first, so only the loop is timed. "balanced" divides by the mean of the two loops'
times (what a pool that hands out one run at a time approaches), "split" by the longer.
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


def _per_stage_source(scenario, dt, buffers=None):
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
    if impl == "ray":  # a private local Ray instance on `workers` CPUs, started in the window
        rows_of = backends.run_ray(spec, range(runs), address="local", num_cpus=workers)
    else:
        rows_of = backends.run_local(spec, range(runs), workers=workers)
    t0 = time.perf_counter()
    c0 = time.process_time()
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    rows, arrivals = [], []
    for row in rows_of:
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
        "faults_per_run": (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0 + kids.ru_minflt)
        / runs,
        # the share of the wall time each side was on a CPU: the parent (which also flies
        # runs in the fork pool) and its reaped children together
        "parent_busy": (time.process_time() - c0) / wall,
        "children_busy": (kids.ru_utime + kids.ru_stime) / wall,
        "wall_per_run": statistics.median(r["wall_time"] for r in rows),
        "errors": bad,
    }


def _reference_work(kind: str):
    """One unit (~15 ms on this machine, quiet) of fixed CPU-bound reference work."""
    import numpy as np

    if kind == "numba":
        import numba

        @numba.njit(cache=False)
        def spin(n):
            x = 0.0
            for i in range(n):
                x = x * 0.999999 + (i & 7) * 1e-3
            return x

        spin(10)
        return lambda: spin(12_000_000)
    if kind == "numpy-small":
        a, b = np.linspace(0.0, 1.0, 48).reshape(16, 3), np.ones(3)

        def small():
            x = 0.0
            for _ in range(2_000):
                x += float(np.sqrt(((a - b) ** 2).sum(axis=1)).min())
            return x

        return small
    big = np.linspace(0.0, 1.0, 4_000_000)  # 32 MB: beyond the L2, through memory
    out = np.empty_like(big)
    return lambda: np.multiply(big, 1.0001, out=out).sum()


def _ceiling_process(campaign: str, indices: list[int], kind: str) -> None:
    """One process of a ceiling trial: prepare, say ready, wait for the word, time the loop."""
    if kind == "campaign":
        from flightlab.campaign.backends import _limit_threads
        from flightlab.campaign.execute import execute_run
        from flightlab.campaign.spec import load_campaign

        _limit_threads()
        spec = load_campaign(campaign)
        execute_run(spec, max(indices) + 1)  # imports and numba cache loads, untimed

        def work():
            for i in indices:
                execute_run(spec, i)
    else:
        unit = _reference_work(kind)
        unit()

        def work():
            for _ in indices:
                unit()

    print("ready", flush=True)
    sys.stdin.readline()
    t0, c0 = time.perf_counter(), time.process_time()
    work()
    t1, c1 = time.perf_counter(), time.process_time()
    print(json.dumps({"start": t0, "end": t1, "cpu": c1 - c0, "units": len(indices)}))


def _startup_process(campaign: str) -> dict:
    """The start-up phases of a kinematic campaign in this (fresh) process."""
    w0, c0 = time.perf_counter(), time.process_time()
    from flightlab.campaign.spec import load_campaign

    spec = load_campaign(campaign)
    w1, c1 = time.perf_counter(), time.process_time()
    from flightlab.campaign import backends

    # What the fork pool's parent does before it forks: everything here is serial.
    backends._pool_context(spec.mode, teams=spec.agents.high > 1)
    w2, c2 = time.perf_counter(), time.process_time()
    from flightlab.campaign.execute import execute_run

    execute_run(spec, 0, buffers=backends.worker_buffers(spec))
    w3, c3 = time.perf_counter(), time.process_time()
    return {
        "load_campaign": (c1 - c0, w1 - w0),
        "before_fork": (c2 - c1, w2 - w1),
        "first_run": (c3 - c2, w3 - w2),
        "total": (c3 - c0, w3 - w0),
    }


def startup(args, roots: dict) -> None:
    """Start-up phases per tree, fresh processes, the trees alternating in each repeat."""
    print(f"start: {load()}")
    for name in args.campaign or ["paper-family"]:
        for root in roots.values():  # numba caches of a fresh tree: untimed
            trial(name, 2, 1, "current", root)
        results: dict = {code: [] for code in roots}
        loads = []
        for _ in range(args.repeats):
            for code, root in roots.items():
                out = subprocess.run(
                    [sys.executable, __file__, "--_startup", name],
                    check=True,
                    capture_output=True,
                    text=True,
                    cwd=root,
                    env=dict(os.environ, PYTHONPATH=str(root)),
                )
                results[code].append(json.loads(out.stdout.strip().splitlines()[-1]))
                loads.append(os.getloadavg()[0])
        print(f"campaign {name}: start-up phases, medians of {args.repeats} fresh processes")
        for code, rs in results.items():
            parts = []
            for phase in rs[0]:
                cpu = statistics.median(r[phase][0] for r in rs) * 1e3
                wall = statistics.median(r[phase][1] for r in rs) * 1e3
                parts.append(f"{phase} {cpu:.0f} ms CPU / {wall:.0f} ms wall")
            print(f"  {code:9s} " + "; ".join(parts))
        if len(roots) > 1:
            base = list(roots)[1]
            for phase in results["current"][0]:
                pairs = [
                    a[phase][0] / b[phase][0]
                    for a, b in zip(results["current"], results[base])
                    if b[phase][0] > 0
                ]
                print(f"  {phase}, CPU current / {base} (paired): {_pairs(pairs)}")
        print(f"  load {', '.join(f'{x:.1f}' for x in loads)}; {load()}")


def ceiling_trial(campaign: str, runs: int, kind: str, processes: int) -> dict:
    """``runs`` units in ``processes`` independent processes released at once (CLOCK_MONOTONIC
    is one clock for all processes, so their start and end times compare)."""
    indices = list(range(runs))
    env = dict(os.environ, PYTHONPATH=str(ROOT), OPENBLAS_NUM_THREADS="1")
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                __file__,
                "--_ceiling",
                json.dumps([campaign, indices[j::processes], kind]),
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            cwd=ROOT,
            env=env,
        )
        for j in range(processes)
    ]
    for p in procs:
        assert p.stdout.readline().strip() == "ready"
    for p in procs:
        p.stdin.write("go\n")
        p.stdin.flush()
    res = [json.loads(p.communicate()[0].strip().splitlines()[-1]) for p in procs]
    span = max(r["end"] for r in res) - min(r["start"] for r in res)
    busy = statistics.mean(r["end"] - r["start"] for r in res)
    return {
        "split": runs / span,
        "balanced": runs / busy,
        "cpu_per_unit": sum(r["cpu"] for r in res) / runs,
        # each process's share of its loop's wall time on a CPU, the least of them
        "busy": min(r["cpu"] / (r["end"] - r["start"]) for r in res),
    }


def ceiling(args) -> None:
    """Two independent processes against one, for the campaign loop and the references."""
    print(f"ceiling: {load()}")
    kinds = ["campaign", "numba", "numpy-small", "numpy-large"]
    campaign = (args.campaign or ["paper-family"])[0]
    results: dict = {(k, p): [] for k in kinds for p in (1, 2)}
    for _ in range(args.repeats):
        for k in kinds:
            for p in (1, 2):
                r = ceiling_trial(campaign, args.runs, k, p)
                r["load"] = os.getloadavg()[0]
                results[k, p].append(r)
    for k in kinds:
        one, two = results[k, 1], results[k, 2]
        r1 = statistics.median(r["split"] for r in one)
        split = statistics.median(r["split"] for r in two)
        bal = statistics.median(r["balanced"] for r in two)
        pairs = [b["balanced"] / a["split"] for a, b in zip(one, two)]
        c1 = statistics.median(r["cpu_per_unit"] for r in one) * 1e3
        c2 = statistics.median(r["cpu_per_unit"] for r in two) * 1e3
        loads = ", ".join(f"{r['load']:.1f}" for r in one + two)
        what = f"{campaign} runs" if k == "campaign" else f"{k} units"
        print(
            f"  {what:22s} one {r1:6.1f}/s, two {split:6.1f}/s split, {bal:6.1f}/s balanced: "
            f"{split / r1:.2f}x / {bal / r1:.2f}x (paired balanced "
            f"{', '.join(f'{x:.2f}' for x in pairs)}); CPU a unit {c1:.1f} ms alone, "
            f"{c2:.1f} ms two at once; load {loads}"
        )
    print(f"  {load()}")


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
    ap.add_argument("--ceiling", action="store_true", help="only the machine's parallel ceiling")
    ap.add_argument("--ray", action="store_true", help="also a private local Ray instance")
    ap.add_argument(
        "--bytecode",
        action="store_true",
        help="let the trials write and read bytecode caches (unset PYTHONDONTWRITEBYTECODE)",
    )
    ap.add_argument(
        "--with-ceiling",
        action="store_true",
        help="also the ceiling's campaign loop (one vs two independent processes) as cases",
    )
    ap.add_argument(
        "--command",
        action="store_true",
        help="instead: the whole `campaign run` command (process start to exit, the report too)",
    )
    ap.add_argument(
        "--startup",
        action="store_true",
        help="instead: the start-up phases (load, the pool's serial window, first run)",
    )
    ap.add_argument("--_startup", help=argparse.SUPPRESS)
    ap.add_argument("--_trial", help=argparse.SUPPRESS)
    ap.add_argument("--_ceiling", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._trial:
        print(json.dumps(_trial(*json.loads(args._trial))))
        return
    if args._ceiling:
        _ceiling_process(*json.loads(args._ceiling))
        return
    if args._startup:
        print(json.dumps(_startup_process(args._startup)))
        return
    if args.bytecode:
        # As an installed package has them: the untimed first trial of each tree writes
        # the __pycache__ its timed trials then read (otherwise every process compiles
        # the project's sources on import, ~50 ms of the runner's import alone).
        os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
    print(f"bytecode caches: {'off' if os.environ.get('PYTHONDONTWRITEBYTECODE') else 'on'}")
    if args.ceiling:
        ceiling(args)
        return

    workers = os.cpu_count() or 1
    roots = {"current": ROOT}
    if args.baseline:
        tree, sha = baseline_tree(args.baseline)
        roots[sha] = tree
    try:
        if args.startup:
            startup(args, roots)
        else:
            (measure_command if args.command else measure)(args, roots, workers)
    finally:
        for code, root in roots.items():
            if code != "current":
                shutil.rmtree(root, ignore_errors=True)


def _pairs(ratios: list[float]) -> str:
    return ", ".join(f"{x:.2f}" for x in ratios) + f" (median {statistics.median(ratios):.2f})"


def command_trial(campaign: str, runs: int, backend: list[str], root: pathlib.Path) -> dict:
    """``campaign run`` as a user types it (progress bar on, report written), in a fresh
    process: wall time from starting it to its exit, and the CPU of it and its workers."""
    out = tempfile.mkdtemp(prefix="bench-campaign-command-")
    env = dict(os.environ, PYTHONPATH=str(root))
    argv = [sys.executable, "-m", "flightlab.campaign.cli", "run", campaign, "--runs", str(runs)]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(
        [*argv, "--out", out, *backend], check=True, capture_output=True, cwd=root, env=env
    )
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    shutil.rmtree(out, ignore_errors=True)
    cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    return {"rate": runs / wall, "wall": wall, "cpu_per_run": cpu / runs}


def measure_command(args, roots: dict, workers: int) -> None:
    """The whole command: Python's start, the imports, the store, the runs, the report."""
    from flightlab.campaign.spec import load_campaign

    print(f"start: {load()}")
    for name in args.campaign or ["paper-family", "sitl-small"]:
        spec = load_campaign(name)
        runs = args.runs_sitl if spec.mode == "sitl" else args.runs
        print(f"campaign run {spec.name} --runs {runs} ({spec.mode})")
        cases = []
        for code in roots:
            cases += [(f"--workers 1, {code}", ["--workers", "1"], code)]
            cases += [(f"default pool ({workers}), {code}", [], code)]
        if args.ray:
            cases += [("--ray-address local", ["--ray-address", "local"], "current")]
        for root in roots.values():  # numba caches of a fresh tree: untimed
            command_trial(name, 2, ["--workers", "1"], root)
        results: dict = {c[0]: [] for c in cases}
        ceiling_pairs = []
        for _ in range(args.repeats):
            for label, backend, code in cases:
                r = command_trial(name, runs, backend, roots[code])
                r["load"] = os.getloadavg()[0]
                results[label].append(r)
            if args.with_ceiling:  # what the machine gave two processes in this repeat
                one = ceiling_trial(name, runs, "campaign", 1)
                two = ceiling_trial(name, runs, "campaign", 2)
                ceiling_pairs.append(two["balanced"] / one["split"])
        med = {}
        for label, rs in results.items():
            med[label] = statistics.median(r["rate"] for r in rs)
            rates = ", ".join(f"{r['rate']:.2f}" for r in rs)
            loads = ", ".join(f"{r['load']:.1f}" for r in rs)
            wall = statistics.median(r["wall"] for r in rs)
            cpu = statistics.median(r["cpu_per_run"] for r in rs) * 1e3
            print(
                f"  {label:30s} median {med[label]:6.2f} runs/s (trials {rates}; wall "
                f"{wall:.2f} s), CPU {cpu:.1f} ms/run (all processes, start-up and report "
                f"included); load {loads}"
            )
        for code in roots:
            one = [r["rate"] for r in results[f"--workers 1, {code}"]]
            pool = [r["rate"] for r in results[f"default pool ({workers}), {code}"]]
            pairs = ", ".join(f"{b / a:.2f}" for a, b in zip(one, pool))
            ratio = med[f"default pool ({workers}), {code}"] / med[f"--workers 1, {code}"]
            print(f"  pool / one process, {code}: {ratio:.2f}x (paired {pairs})")
        if ceiling_pairs:
            print(f"  ceiling, two / one process (loop only), paired: {_pairs(ceiling_pairs)}")
        if len(roots) > 1:
            base = list(roots)[1]
            for kind in ("--workers 1", f"default pool ({workers})"):
                ratio = med[f"{kind}, current"] / med[f"{kind}, {base}"]
                print(f"  {kind}: current / {base} {ratio:.2f}x")
        print(f"  {load()}")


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
        if args.ray:
            cases.append((f"ray local, {workers} CPUs", workers, "ray", "current"))
        if args.with_ceiling:  # the machine's ceiling in the same window as the pools
            cases.append(("loop only, one process", 1, "ceiling", "current"))
            cases.append(("loop only, two processes", 2, "ceiling", "current"))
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
                if c[2] == "ceiling":
                    r = ceiling_trial(name, runs, "campaign", c[1])
                else:
                    r = trial(name, runs, c[1], c[2], roots[c[3]])
                r["load"] = os.getloadavg()[0]
                results[c].append(r)
        med = {}
        for (label, _w, impl, _code), rs in results.items():
            if impl == "ceiling":
                continue
            med[label] = statistics.median(r["rate"] for r in rs)
            cpu = statistics.median(r["cpu_all_per_run"] for r in rs) * 1e3
            served = impl in ("forkserver", "previous", "ray")  # workers not our children
            busy = (
                f" (busy: parent {statistics.median(r['parent_busy'] for r in rs):.2f}, "
                f"children {statistics.median(r['children_busy'] for r in rs):.2f})"
            )
            faults = statistics.median(r["faults_per_run"] for r in rs)
            extra = (
                ""
                if served
                else f", CPU {cpu:.1f} ms/run (all processes){busy}, {faults:.0f} page faults/run"
            )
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
        if args.with_ceiling:
            one = results[("loop only, one process", 1, "ceiling", "current")]
            two = results[("loop only, two processes", 2, "ceiling", "current")]
            for label, rs, key in (
                ("one process", one, "split"),
                ("two processes", two, "balanced"),
            ):
                rate = statistics.median(r[key] for r in rs)
                rates = ", ".join(f"{r[key]:.2f}" for r in rs)
                split = statistics.median(r["split"] for r in rs)
                cpu = statistics.median(r["cpu_per_unit"] for r in rs) * 1e3
                loads = ", ".join(f"{r['load']:.1f}" for r in rs)
                busy = statistics.median(r["busy"] for r in rs)
                print(
                    f"  loop only, {label:17s} median {rate:6.2f} runs/s (trials {rates}; "
                    f"split {split:.2f}), CPU {cpu:.1f} ms/run, busy {busy:.2f}; load {loads}"
                )
            ceil = [b["balanced"] / a["split"] for a, b in zip(one, two)]
            print(f"  ceiling, two / one process (loop only), paired: {_pairs(ceil)}")
        if workers > 1:
            for code in roots:
                one, pool = med[f"one process, {code}"], med[f"pool of {workers}, {code}"]
                rs1 = results[(f"one process, {code}", 1, "current", code)]
                rs2 = results[(f"pool of {workers}, {code}", workers, "current", code)]
                trials = _pairs([b["rate"] / a["rate"] for a, b in zip(rs1, rs2)])
                steady = _pairs([b["steady"] / a["steady"] for a, b in zip(rs1, rs2)])
                print(
                    f"  pool / one process, {code}: {pool / one:.2f}x (paired: trial {trials}; "
                    f"steady {steady})"
                )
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
